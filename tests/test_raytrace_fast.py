"""The fast paths of the reference tracer (issue 17) against its general path.

kernels.py fuses the camera rays, the frame transforms, the exact hit parameter and the
Lambert shading of opaque diffuse hits; embree_scene.py skips frames whose bounding box
cannot hold a nearer hit. Each must give what the general numpy path gives, to float
rounding, with the same primitives. (Speed is measured in `tbuffer bench`, not here.)
"""
from __future__ import annotations

import textwrap
from pathlib import Path

import numpy as np
import pytest

import tbuffer
from raytrace_ref import RayTracer
from raytrace_ref.embree_scene import FrameScenes

# Two moving frames and the camera frame; lights at rest in the camera and in the ship frame,
# so the fused loop's cross-frame retarded lighting is exercised.
MIXED = """
c = 1.0
[camera]
position = [0.0, 0.0, 0.0]
look_at = [0.0, 0.0, -1.0]
fov = 70.0
width = 96
height = 72
time = 0.0
[render]
shading = "lambert"
ambient = 0.05
[[frames]]
name = "ship"
beta = [0.7, 0.0, 0.0]
[[frames]]
name = "probe"
beta = [0.0, -0.5, 0.3]
[[objects]]
shape = "sphere"
frame = "ship"
center = [-2.0, 0.0, -7.0]
radius = 1.5
subdivisions = 3
color = [0.9, 0.5, 0.3]
[[objects]]
shape = "box"
frame = "probe"
center = [1.5, 0.5, -9.0]
size = [2.0, 1.0, 1.5]
color = [0.3, 0.8, 0.4]
[[objects]]
shape = "sphere"
center = [0.5, -1.0, -12.0]
radius = 2.5
subdivisions = 3
color = [0.6, 0.6, 0.9]
[[lights]]
position = [0.0, 8.0, 0.0]
intensity = [60.0, 60.0, 60.0]
[[lights]]
frame = "ship"
position = [3.0, 2.0, -3.0]
intensity = [30.0, 20.0, 10.0]
"""


def _mixed(tmp_path: Path):
    p = tmp_path / "mixed.toml"
    p.write_text(textwrap.dedent(MIXED))
    return tbuffer.load_scene(str(p))


def _same(a, b):
    assert np.allclose(a.rgb, b.rgb, rtol=1e-6, atol=1e-7)
    assert np.array_equal(np.isfinite(a.t), np.isfinite(b.t))
    fin = np.isfinite(a.t)
    assert np.allclose(a.t[fin], b.t[fin], rtol=1e-6, atol=1e-6)
    assert np.allclose(a.z[fin], b.z[fin], rtol=1e-6, atol=1e-6)
    assert np.array_equal(a.prim_id, b.prim_id)
    assert np.array_equal(a.obj_id, b.obj_id)


@pytest.mark.parametrize("name", ["teapot", "spheres", "bars_approach", "mixed"])
def test_fused_shading_matches_general_path(name, tmp_path, tracer):
    scene = (_mixed(tmp_path) if name == "mixed"
             else tbuffer.load_scene(name, width=80, height=60))
    assert tracer.fused
    fast = tracer.render(scene)                 # (the shared tracer: fused, the default)
    general = RayTracer(threads=2, fused=False).render(scene)
    assert (fast.prim_id != 2**32 - 1).any()
    _same(fast, general)


def test_box_culling_drops_no_hit(tmp_path, monkeypatch):
    """Boxes that cull nothing (infinite) give the same image, with more Embree queries."""
    scene = _mixed(tmp_path)
    culled = RayTracer(threads=1).render(scene)
    init = FrameScenes.__init__

    def unbounded(self, *a, **k):
        init(self, *a, **k)
        self.boxes = {f: (np.full(3, -np.inf), np.full(3, np.inf)) for f in self.boxes}

    monkeypatch.setattr(FrameScenes, "__init__", unbounded)
    full = RayTracer(threads=1).render(scene)
    _same(culled, full)
    assert culled.info["embree_queries"] < full.info["embree_queries"]


def test_bvh_reused_and_jit_reported_apart():
    rt = RayTracer(threads=2)
    scene = tbuffer.load_scene("teapot", width=32, height=32)
    first = rt.render(scene)
    again = rt.render(tbuffer.load_scene("teapot", width=32, height=32, beta=[0.0, 0.5, 0.0]))
    assert first.timings["bvh_build"] > 0.0
    assert again.timings["bvh_build"] == 0.0
    assert again.timings["jit_compile"] == 0.0
    assert "jit_compile" in first.timings


@pytest.mark.parametrize("first, n", [(0, 96 * 72), (37, 500), (95, 97)])
def test_camera_rays_match_the_camera_basis(first, n):
    """kernels.camera_rays steps row and column from any first pixel; its directions are
    CameraBasis.pixel_directions', at the centres and at given sub-pixel positions."""
    from raytrace_ref import kernels
    from tbuffer.camera import camera_basis
    b = camera_basis([1.0, 2.0, 3.0], [0.0, -1.0, -9.0], [0.0, 1.0, 0.0], 55.0, 96, 72)
    rng = np.random.default_rng(3)
    sub_x, sub_y = rng.uniform(0, 96, 96 * 72), rng.uniform(0, 72, 96 * 72)
    for centres, px, py in [(True, np.zeros(0), np.zeros(0)), (False, sub_x, sub_y)]:
        x, u, w = np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3))
        t, ut, pixel = np.empty(n), np.empty(n), np.empty(n, np.int64)
        kernels.camera_rays(px, py, first, centres, 96, 72, float(b.tan_half_fov),
                            float(b.aspect), b.forward, b.right, b.up, b.position, 4.0, -0.5,
                            0.25, x, t, u, ut, w, pixel)
        want_pix = np.arange(first, first + n)
        if centres:
            want = b.pixel_directions().reshape(-1, 3)[want_pix]
        else:
            want = b.pixel_directions(sub_x[want_pix], sub_y[want_pix])
        np.testing.assert_allclose(u, want, rtol=0, atol=1e-15)
        np.testing.assert_array_equal(pixel, want_pix)
        np.testing.assert_array_equal(x, np.broadcast_to(b.position, (n, 3)))
        assert np.all(t == 4.0) and np.all(ut == -0.5) and np.all(w == 0.25)


def test_freed_memory_is_kept_on_glibc():
    """The tracer fixes glibc's malloc thresholds (raytrace_ref/memory.py): on Linux with
    glibc mallopt must accept them; elsewhere the call is a no-op that says so."""
    import platform
    from raytrace_ref.memory import keep_freed_memory
    RayTracer(threads=1)
    glibc = platform.system() == "Linux" and platform.libc_ver()[0] == "glibc"
    assert keep_freed_memory() is glibc
