"""Every variant of the shared relativistic formulas (cl/tb_formulas.h and the host's
tbuffer/relativity.py) on random inputs against the independent textbook reference
(tbuffer/tools/reference.py). Each test names its variant, so a wrong sign in one copy says
which (issue 26)."""
from __future__ import annotations

import numpy as np
import pytest

from tbuffer import relativity
from tbuffer.pipeline.frame_setup import pack_frames
from tbuffer.tools import reference

N = 256                                       # a multiple of 16: the lanes variant
RNG = np.random.default_rng(26)
C = 1.7                                       # not 1, so that a lost or doubled c shows
BETAS = [np.array(b) for b in ([0.9, 0.0, 0.0], [0.3, -0.5, 0.6], [0.0, 0.0, -0.99],
                               [1e-4, 2e-4, 0.0], [0.0, 0.0, 0.0])]
IDS = ["x 0.9", "oblique 0.84", "-z 0.99", "slow", "rest"]


@pytest.fixture(autouse=True)
def _same_inputs():
    """Each test draws the same inputs however pytest-xdist shares the file's tests out."""
    global RNG
    RNG = np.random.default_rng(26)


def unit(n):
    v = RNG.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def frame_view(beta, origin=None, origin_time=0.0):
    origins = None if origin is None else [(np.asarray(origin), origin_time)]
    return pack_frames([beta], np.zeros(3), 0.0, C, origins=origins)


def run(renderer, name, arrays, outputs, scalars=(), items=N):
    """Kernel `name` of cl/formula_check.cl on `arrays` (numpy, uploaded in order), then
    `scalars`, then `outputs` (dtype, length) buffers; returns the outputs."""
    import pyopencl as cl
    ctx, q = renderer.context, renderer.queue
    mf = cl.mem_flags
    bufs = [cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=np.ascontiguousarray(a))
            for a in arrays]
    outs = [np.zeros(n, dt) for dt, n in outputs]
    out_bufs = [cl.Buffer(ctx, mf.WRITE_ONLY, o.nbytes) for o in outs]
    kernel = renderer.programs.kernel("formula_check.cl", name)
    kernel(q, (items,), None, *bufs, *scalars, *out_bufs)
    for o, b in zip(outs, out_bufs):
        cl.enqueue_copy(q, o, b)
    q.finish()
    return outs


def reference_directions(d, beta):
    _, _, dir_object = reference.backward_ray(np.zeros(3), 0.0, d, beta, 1.0)
    return dir_object


def d4(d):
    out = np.zeros((len(d), 4), np.float32)
    out[:, :3] = d
    return out


@pytest.mark.parametrize("beta", BETAS, ids=IDS)
def test_ray_direction_in_frame_float3_and_s3(renderer, beta):
    d = unit(N)
    f3, s3 = run(renderer, "ray_directions", [frame_view(beta), d4(d)],
                 [(np.float32, 4 * N), (np.float32, 4 * N)])
    want = reference_directions(d, beta)
    for name, got in (("ray_direction_in_frame (float3)", f3), ("s3_ray_direction", s3)):
        np.testing.assert_allclose(got.reshape(N, 4)[:, :3], want, rtol=2e-6, atol=2e-6,
                                   err_msg=name)
    np.testing.assert_array_equal(f3, s3)       # the same formula, the same arithmetic


@pytest.mark.parametrize("beta", BETAS, ids=IDS)
def test_precise_ray_direction_and_gamma(renderer, beta):
    d = unit(N).astype(np.float32).astype(np.float64)     # the kernel reads float inputs
    real = np.float64 if renderer.precision == "fp64" else np.float32
    (out,) = run(renderer, "precise_ray_directions", [frame_view(beta), d4(d)],
                 [(real, 4 * N)])
    out = out.reshape(N, 4)
    tol = 1e-12 if real is np.float64 else 2e-6
    np.testing.assert_allclose(out[:, :3], reference_directions(d, beta), rtol=tol, atol=tol,
                               err_msg="precise_ray_direction")
    np.testing.assert_allclose(out[:, 3], reference.gamma(beta), rtol=tol,
                               err_msg="precise_frame gamma")


@pytest.mark.parametrize("beta", BETAS, ids=IDS)
def test_camera_ray_lanes_inverse_aberration(renderer, beta):
    n = unit(N)
    planar = np.ascontiguousarray(n.T.astype(np.float32)).ravel()
    (out,) = run(renderer, "camera_rays", [frame_view(beta), planar],
                 [(np.float32, 3 * N)], scalars=(np.int32(N),), items=N // 16)
    got = out.reshape(3, N).T
    got /= np.linalg.norm(got, axis=1, keepdims=True)
    # float32 rounding, magnified by the aberration's largest stretch of directions,
    # gamma (1 + beta): 14 at 0.99c (Intel's runtime: 3.01e-6 there)
    b = float(np.linalg.norm(beta))
    stretch = (1.0 + b) / np.sqrt(1.0 - b * b)
    np.testing.assert_allclose(got, reference.camera_direction(n, beta), rtol=0,
                               atol=max(3e-6, 3e-7 * stretch), err_msg="camera_ray_lanes")


@pytest.mark.parametrize("beta", BETAS, ids=IDS)
def test_object_from_camera_and_back(renderer, beta):
    origin, origin_time = np.array([1.0, -2.0, 0.5]), 3.0
    e = np.zeros((N, 4), np.float32)
    e[:, :3] = RNG.uniform(-10, 10, (N, 3))
    e[:, 3] = RNG.uniform(-10, 10, N)
    obj, back = run(renderer, "events", [frame_view(beta, origin, origin_time), e],
                    [(np.float32, 4 * N), (np.float32, 4 * N)], scalars=(np.float32(C),))
    x_want, t_want = reference.boost(e[:, :3].astype(np.float64), e[:, 3].astype(np.float64),
                                     beta, C, origin, origin_time)
    obj = obj.reshape(N, 4)
    scale = 1e-5 * (1 + np.abs(e).max()) * reference.gamma(beta) ** 2
    np.testing.assert_allclose(obj[:, :3], x_want, atol=scale, err_msg="object_from_camera x")
    np.testing.assert_allclose(obj[:, 3], t_want, atol=scale, err_msg="object_from_camera t")
    np.testing.assert_allclose(back.reshape(N, 4), e, atol=scale, err_msg="camera_from_object")


@pytest.mark.parametrize("beta", BETAS, ids=IDS)
def test_host_relativity_against_the_reference(beta):
    """The host's own copies (tbuffer/relativity.py), which pack the kernels' frames: the
    boost rows A and gamma beta give the reference's D', and the event boost."""
    d = unit(N)
    a, g = relativity.boost_matrix(beta), relativity.gamma_of(beta)
    np.testing.assert_allclose(d @ a.T + g * np.asarray(beta), reference_directions(d, beta),
                               rtol=1e-12, atol=1e-12, err_msg="relativity.boost_matrix")
    assert g == pytest.approx(reference.gamma(beta), rel=1e-14)
    e, t = RNG.uniform(-5, 5, (N, 3)), RNG.uniform(-5, 5, N)
    x_obj, t_obj = relativity.object_from_camera(e, t, beta, C, np.array([1.0, 2, 3]), 0.5)
    x_ref, t_ref = reference.boost(e, t, beta, C, np.array([1.0, 2, 3]), 0.5)
    np.testing.assert_allclose(x_obj, x_ref, atol=1e-9, err_msg="relativity.object_from_camera")
    np.testing.assert_allclose(t_obj, t_ref, atol=1e-9, err_msg="relativity.object_from_camera")


def test_gamma_of_rows_is_each_rows_gamma():
    """relativity.gamma_of on (F, 3) (the tracer's per-frame gammas) against the reference."""
    betas = np.array(BETAS)
    np.testing.assert_allclose(relativity.gamma_of(betas), [reference.gamma(b) for b in BETAS],
                               rtol=1e-14)
