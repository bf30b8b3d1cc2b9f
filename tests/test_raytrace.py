"""Tests of the Embree reference ray tracer (raytrace_ref).

Closed forms first (docs/conventions.md, "Physics": beta = 0, Penrose outline, T channel, mirror,
Snell offset, static shadow), then agreement with the T-Buffer, then sampling, threads and
bad input. The closed forms are written out here from docs/conventions.md, independently of the
tbuffer.relativity and tbuffer.camera code the tracer uses.
"""
from __future__ import annotations

import math
import textwrap
from pathlib import Path

import numpy as np
import pytest

import tbuffer
from tbuffer.errors import SceneError, TBufferError
from raytrace_ref import RayTracer
from tbuffer.image import BACKGROUND_ID

from conftest import boundary_mask, saved_on_failure
from scenes import build_scene, camera, plane, ship, sphere

# ----------------------------------------------------------------------------- helpers

def load(text: str, tmp_path: Path, **overrides):
    path = tmp_path / "scene.toml"
    path.write_text(textwrap.dedent(text))
    return tbuffer.load_scene(path, **overrides)


def pixel_dirs(camera) -> np.ndarray:
    """Unit pixel-centre directions (H, W, 3) from the formula of docs/conventions.md, "Camera"."""
    pos, look, up = (np.asarray(v, float) for v in (camera.position, camera.look_at, camera.up))
    fwd = (look - pos) / np.linalg.norm(look - pos)
    right = np.cross(fwd, up)
    right /= np.linalg.norm(right)
    up2 = np.cross(right, fwd)
    w, h = camera.width, camera.height
    th = math.tan(math.radians(camera.fov) / 2)
    y, x = np.mgrid[0:h, 0:w] + 0.5
    d = (fwd + ((x / w * 2 - 1) * th * (w / h))[..., None] * right
         + ((1 - y / h * 2) * th)[..., None] * up2)
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def lorentz(x, t, beta, c=1.0):
    """Paper eq. 1, S -> S': X' = X + [(g-1)/|V|^2 (X.V) - g t] V, t' = g (t - X.V/c^2)."""
    x = np.asarray(x, float)
    v = np.asarray(beta, float) * c
    g = 1 / math.sqrt(1 - float(np.dot(beta, beta)))
    v2 = float(v @ v)
    xv = x @ v
    k = (g - 1) / v2 * xv if v2 > 0 else 0 * xv
    return x + (k - g * t)[..., None] * v, g * (t - xv / c**2)


def backward_ray_in_frame(x_from, t_from, d, beta, c=1.0):
    """(x'_from (3,), D' (..., 3)) of the backward null rays (x_from + s d, t_from - s/c)."""
    x0, _ = lorentz(np.asarray(x_from, float), np.float64(t_from), beta, c)
    x1, _ = lorentz(np.asarray(x_from, float) + d, t_from - 1.0 / c, beta, c)
    return x0, x1 - x0


def ray_sphere(o, d, center, radius):
    """Nearest s > 0 with |o + s d - center| = radius (inf if none), and the miss margin
    (closest approach - radius) / radius, for rays o (...,3), d (...,3)."""
    oc = o - center
    a = np.einsum("...i,...i", d, d)
    b = np.einsum("...i,...i", oc, d)
    cc = np.einsum("...i,...i", oc, oc) - radius**2
    disc = b * b - a * cc
    with np.errstate(invalid="ignore"):
        s = (-b - np.sqrt(disc)) / a
    s = np.where((disc >= 0) & (s > 0), s, np.inf)
    closest = np.sqrt(np.maximum(cc + radius**2 - b * b / a, 0.0))
    return s, (closest - radius) / radius



def fit_circle_on_sphere(dirs: np.ndarray):
    """Plane through unit directions (N, 3): axis k (unit), angular radius rho, and the
    rms angular residual. Points on a circle of the unit sphere lie on a plane d.k = cos rho."""
    centre = dirs.mean(axis=0)
    _, _, vt = np.linalg.svd(dirs - centre)
    k = vt[-1] * np.sign(vt[-1] @ centre)
    cos_rho = float(np.mean(dirs @ k))
    ang = np.arccos(np.clip(dirs @ k, -1, 1))
    rho = math.acos(cos_rho)
    return k, rho, float(np.sqrt(np.mean((ang - rho) ** 2)))


# ----------------------------------------------------------------------------- closed forms

SPHERE_AT_REST = """
    [camera]
    position = [0.3, 0.2, 0.5]
    look_at = [0.0, 0.0, -6.0]
    fov = 40.0
    width = 96
    height = 80
    time = 3.0
    [render]
    shading = "flat"
    [[objects]]
    shape = "sphere"
    center = [0.4, -0.3, -6.0]
    radius = 1.3
    subdivisions = 6
    color = [1.0, 0.5, 0.25]
"""


def test_beta_zero_is_the_classical_perspective_image(tmp_path, tracer):
    scene = load(SPHERE_AT_REST, tmp_path)
    img = tracer.render(scene)
    d = pixel_dirs(scene.camera)
    center, radius = np.array([0.4, -0.3, -6.0]), 1.3
    s, margin = ray_sphere(np.asarray(scene.camera.position), d, center, radius)
    # The icosphere (level 6) lies inside the sphere by < 4e-5 R: skip pixels that close.
    sure_in, sure_out = margin < -1e-4, margin > 1e-4
    covered = img.prim_id != BACKGROUND_ID
    assert np.array_equal(covered[sure_in | sure_out], sure_in[sure_in | sure_out])
    assert (~(sure_in | sure_out)).sum() < 0.01 * covered.sum()
    assert sure_in.sum() > 500
    # Depth: the facets lie < 1e-4 R inside the sphere; away from grazing rays that
    # is < 1e-4 in s.
    face_on = margin < -0.1
    np.testing.assert_allclose(img.z[face_on], s[face_on], rtol=1e-4)
    np.testing.assert_allclose(img.t[face_on], 3.0 - s[face_on], rtol=1e-4)
    np.testing.assert_allclose(img.t[sure_in], 3.0 - img.z[sure_in], rtol=1e-6)
    np.testing.assert_array_equal(img.rgb[sure_in], np.broadcast_to([1.0, 0.5, 0.25], (sure_in.sum(), 3)))
    assert np.all(img.obj_id[sure_in] == 0)
    assert np.all(np.isinf(img.t[sure_out])) and np.all(np.isinf(img.z[sure_out]))
    assert np.all(img.rgb[sure_out] == 0)


def aberrate_to_camera(n_obj: np.ndarray, beta: np.ndarray) -> np.ndarray:
    """Unit S'-directions of backward rays -> S-directions, from cos(theta') =
    (cos(theta) + beta) / (1 + beta cos(theta)) (azimuth about beta unchanged)."""
    speed = float(np.linalg.norm(beta))
    b = beta / speed
    cos_p = n_obj @ b
    cos_s = (cos_p - speed) / (1 - speed * cos_p)
    perp = n_obj - cos_p[:, None] * b
    perp /= np.linalg.norm(perp, axis=1, keepdims=True)
    return cos_s[:, None] * b + np.sqrt(1 - cos_s**2)[:, None] * perp


PENROSE = """
    [camera]
    position = [0.0, 0.0, 0.0]
    look_at = [0.0, 0.0, -1.0]
    fov = 24.0
    width = 112
    height = 112
    time = 10.0
    [render]
    shading = "flat"
    [[frames]]
    name = "fast"
    beta = [0.9, 0.0, 0.0]
    [[objects]]
    shape = "sphere"
    frame = "fast"
    center = [0.0, 0.0, -10.0]
    radius = 1.0
    subdivisions = 6
"""


def test_penrose_sphere_at_0_9c_has_the_predicted_circular_outline(tmp_path, tracer):
    scene = load(PENROSE, tmp_path)
    img = tracer.render(scene)
    with saved_on_failure("test_penrose_sphere_at_0_9c_has_the_predicted_circular_outline", penrose=img):
        beta = np.array([0.9, 0.0, 0.0])
        # In the sphere's frame the sphere is static: seen from the imaging event x'_from, its
        # outline is the cone of half-angle asin(R / L') about the direction to the centre,
        # whatever the time. Aberration maps that circle of directions to a circle in S.
        x_from_obj, _ = lorentz(np.zeros(3), np.float64(10.0), beta)
        to_centre = np.array([0.0, 0.0, -10.0]) - x_from_obj
        dist = np.linalg.norm(to_centre)
        m = to_centre / dist
        half = math.asin(1.0 / dist)
        e1 = np.cross(m, [0.0, 1.0, 0.0]); e1 /= np.linalg.norm(e1)
        e2 = np.cross(m, e1)
        phi = np.linspace(0, 2 * np.pi, 720, endpoint=False)
        cone = (math.cos(half) * m + math.sin(half) * (np.cos(phi)[:, None] * e1
                                                       + np.sin(phi)[:, None] * e2))
        k, rho, resid = fit_circle_on_sphere(aberrate_to_camera(cone, beta))
        assert resid < 1e-9                                 # aberration keeps circles circles

        d = pixel_dirs(scene.camera)
        ang = np.arccos(np.clip(d @ k, -1, 1))
        pix = math.radians(scene.camera.fov) / scene.camera.height
        covered = img.covered
        sure = np.abs(ang - rho) > 0.02 * pix
        assert np.array_equal(covered[sure], (ang < rho)[sure])
        assert covered.sum() > 300 and not covered[0].any() and not covered[:, 0].any()

        # And the rendered outline, fitted on its own, is a circle to a fraction of a pixel.
        edge = boundary_mask(covered)
        _, rho_fit, resid_fit = fit_circle_on_sphere(d[edge])
        assert resid_fit < 0.5 * pix
        assert abs(rho_fit - rho) < pix
        # Not the naive answer: the outline is not the rest-frame angular size.
        assert abs(rho - half) > 5 * pix


T_CHANNEL = """
    c = 2.0
    [camera]
    position = [0.5, 1.5, 2.0]
    look_at = [0.0, -1.0, -8.0]
    fov = 50.0
    width = 64
    height = 64
    time = 7.0
    [render]
    shading = "flat"
    [[frames]]
    name = "floor"
    beta = [0.5, 0.1, -0.3]
    [[objects]]
    shape = "plane"
    frame = "floor"
    center = [0.0, -2.0, -10.0]
    normal = [0.0, 1.0, 0.0]
    size = [400.0, 400.0]
"""


def test_t_channel_is_t_from_minus_s_over_c_for_a_moving_plane(tmp_path, tracer):
    scene = load(T_CHANNEL, tmp_path)
    img = tracer.render(scene)
    beta, c = np.array([0.5, 0.1, -0.3]), 2.0
    d = pixel_dirs(scene.camera)
    x0, dprime = backward_ray_in_frame(scene.camera.position, 7.0, d, beta, c)
    # Plane y' = -2 at rest in S': x'_from.y + s D'.y = -2.
    with np.errstate(divide="ignore"):
        s = (-2.0 - x0[1]) / dprime[..., 1]
    hit_point = x0 + s[..., None] * dprime
    inside = (s > 0) & (np.abs(hit_point[..., 0]) < 190) & (np.abs(hit_point[..., 2] + 10) < 190)
    assert inside.sum() > 1000
    assert np.array_equal(img.covered[inside], np.ones(inside.sum(), bool))
    np.testing.assert_allclose(img.z[inside], s[inside], rtol=1e-5)
    np.testing.assert_allclose(img.t[inside], 7.0 - s[inside] / c, rtol=1e-5, atol=1e-5)


def optics_scene(tmp_path, time, frame, objects, max_depth, background=(0.0, 0.0, 1.0)):
    """The optics tests' view: flat shading, 96x96 px, 30 degrees down -z from the origin;
    frame: (name, beta) of the one moving frame."""
    return build_scene(tmp_path, camera=camera(fov=30.0, width=96, height=96, time=time),
                       render={"shading": "flat", "background": list(background),
                               "max_depth": max_depth},
                       frames=[ship(frame[1], frame[0])], objects=objects)


def mirror_scene(tmp_path):
    """A mirror and a sphere at rest together in a frame passing at 0.6c."""
    return optics_scene(tmp_path, 10.0, ("ship", [0.6, 0.0, 0.0]), [
        plane([0.0, 0.0, -12.0], [200.0, 200.0], frame="ship", normal=[0.0, 0.0, 1.0],
              reflectivity=1.0, color=[0.0, 1.0, 0.0]),
        sphere([6.0, 0.0, -6.0], radius=1.5, frame="ship", color=[1.0, 0.0, 0.0])], max_depth=2)


def test_moving_mirror_shows_the_sphere_as_seen_from_the_mirrored_camera(tmp_path, tracer):
    scene = mirror_scene(tmp_path)
    img = tracer.render(scene)
    with saved_on_failure("test_moving_mirror_shows_the_sphere_as_seen_from_the_mirrored_camera", mirror=img):
        beta = np.array([0.6, 0.0, 0.0])
        d = pixel_dirs(scene.camera)
        x0, dprime = backward_ray_in_frame(scene.camera.position, 10.0, d, beta)
        n_obj = dprime / np.linalg.norm(dprime, axis=-1, keepdims=True)
        # Everything is static in the ship frame: a ray from x'_from that meets the mirror
        # z' = -12 goes on as the ray from the mirrored camera x'_m = (x, y, -24 - z) along the
        # mirrored direction; it shows the sphere iff that unfolded ray meets the sphere.
        s_mirror = (-12.0 - x0[2]) / n_obj[..., 2]
        on_mirror = s_mirror > 0
        mirrored_camera = x0 * [1, 1, -1] + [0, 0, -24.0]
        mirrored_dir = n_obj * [1, 1, -1]
        s_sphere, margin = ray_sphere(mirrored_camera, mirrored_dir, np.array([6.0, 0.0, -6.0]), 1.5)
        # The first hit must be the mirror, not the sphere seen directly.
        s_direct, _ = ray_sphere(x0, n_obj, np.array([6.0, 0.0, -6.0]), 1.5)
        via_mirror = on_mirror & ~np.isfinite(s_direct) & (s_sphere > s_mirror)
        assert np.all(img.obj_id[via_mirror] == 0)
        sure_in, sure_out = via_mirror & (margin < -1e-3), via_mirror & (margin > 1e-3)
        assert sure_in.sum() > 200 and sure_out.sum() > 200
        assert np.all(img.rgb[sure_in] == [1.0, 0.0, 0.0])
        assert np.all(img.rgb[sure_out] == [0.0, 0.0, 1.0])
        # The motion matters: the same mirror and sphere at rest would show another image.
        x_rest = np.asarray(scene.camera.position, float)
        s_m0 = (-12.0 - x_rest[2]) / d[..., 2]
        _, margin_rest = ray_sphere(x_rest * [1, 1, -1] + [0, 0, -24.0], d * [1, 1, -1],
                                    np.array([6.0, 0.0, -6.0]), 1.5)
        assert ((margin_rest < 0) & (s_m0 > 0) != (margin < 0) & via_mirror).sum() > 50


def slab_scene(tmp_path, time=5.0, frame=("lab", [0.4, 0.0, 0.2]), slab_moves=True,
               color=(1.0, 0.0, 0.0), **render):
    """A glass slab (turned 35 degrees about y) before a sphere of `color`, both at rest in
    `frame`, or the slab at rest in S (slab_moves False); render: optics_scene's options."""
    slab = {"shape": "box", **({"frame": frame[0]} if slab_moves else {}),
            "transform": {"rotate": [0.0, 35.0, 0.0], "translate": [0.0, 0.0, -8.0]},
            "size": [12.0, 12.0, 1.5], "transmission": 1.0, "ior": 1.6}
    return optics_scene(tmp_path, time, frame, [
        slab, sphere([0.0, 0.0, -16.0], radius=1.2, frame=frame[0], color=list(color))],
        **{"max_depth": 3, **render})


def test_glass_slab_shifts_rays_by_the_snell_offset(tmp_path):
    scene = slab_scene(tmp_path)
    img = RayTracer(fresnel=False).render(scene)
    with saved_on_failure("test_glass_slab_shifts_rays_by_the_snell_offset", slab=img):
        beta = np.array([0.4, 0.0, 0.2])
        d = pixel_dirs(scene.camera)
        x0, dprime = backward_ray_in_frame(scene.camera.position, 5.0, d, beta)
        n_obj = (dprime / np.linalg.norm(dprime, axis=-1, keepdims=True)).reshape(-1, 3)
        # Slab at rest in 'lab': faces n.(x - c) = +-h, normal rotated 35 degrees about y.
        a = math.radians(35.0)
        normal = np.array([math.sin(a), 0.0, math.cos(a)])
        centre, half, eta = np.array([0.0, 0.0, -8.0]), 0.75, 1.6
        cos_i = -(n_obj @ normal)
        s_in = ((x0 - centre) @ normal - half) / cos_i          # front face n.(x-c) = +h
        entry = x0 + s_in[:, None] * n_obj
        sin_i = np.sqrt(1 - cos_i**2)
        sin_t = sin_i / eta
        cos_t = np.sqrt(1 - sin_t**2)
        # Closed form: the emerging ray is parallel to the incident one, displaced sideways
        # by thickness * sin(theta_i - theta_t) / cos(theta_t).
        offset = 2 * half * (sin_i * cos_t - cos_i * sin_t) / cos_t
        tangent = n_obj + cos_i[:, None] * normal               # in-plane, along the surface
        tn = np.linalg.norm(tangent, axis=1)
        tangent = np.where(tn[:, None] > 0, tangent / np.maximum(tn, 1e-300)[:, None], 0)
        inside = sin_t[:, None] * tangent - cos_t[:, None] * normal
        exit_ = entry + (2 * half / cos_t)[:, None] * inside
        shift = np.cross(exit_ - entry, n_obj)
        np.testing.assert_allclose(np.linalg.norm(shift, axis=1), offset, rtol=1e-9, atol=1e-12)
        assert offset.max() > 0.3                                # a visible shift
        s_sph, margin = ray_sphere(exit_, n_obj, np.array([0.0, 0.0, -16.0]), 1.2)
        _, margin_unshifted = ray_sphere(x0, n_obj, np.array([0.0, 0.0, -16.0]), 1.2)
        # Only rays that go through both big faces.
        e_u, e_v = np.array([math.cos(a), 0.0, -math.sin(a)]), np.array([0.0, 1.0, 0.0])
        through = cos_i > 0
        for q in (entry, exit_):
            through &= (np.abs((q - centre) @ e_u) < 5.0) & (np.abs((q - centre) @ e_v) < 5.0)
        margin, through = margin.reshape(d.shape[:2]), through.reshape(d.shape[:2])
        sure_in, sure_out = through & (margin < -1e-3), through & (margin > 1e-3)
        assert sure_in.sum() > 100 and sure_out.sum() > 1000
        assert np.all(img.obj_id[through] == 0)
        assert np.all(img.rgb[sure_in] == [1.0, 0.0, 0.0])
        assert np.all(img.rgb[sure_out] == [0.0, 0.0, 1.0])
        # The shift matters here: without it a good many pixels would change colour.
        changed = (margin_unshifted.reshape(d.shape[:2]) < 0) != (margin < 0)
        assert changed[through].sum() > 30


def test_light_is_slower_in_glass_at_rest_so_a_moving_target_is_seen_earlier(tmp_path):
    # Slab at rest in S; a sphere behind it passes at 0.8c. Inside the glass the light
    # travels at c / ior (in the glass's frame), so it left the sphere earlier than through
    # vacuum, when the sphere was elsewhere.
    scene = slab_scene(tmp_path, time=17.0, frame=("fast", [0.8, 0.0, 0.0]), slab_moves=False)
    img = RayTracer(fresnel=False).render(scene)
    with saved_on_failure("test_light_in_glass", slab=img):
        beta, eta = np.array([0.8, 0.0, 0.0]), 1.6
        d = pixel_dirs(scene.camera).reshape(-1, 3)
        a = math.radians(35.0)
        normal = np.array([math.sin(a), 0.0, math.cos(a)])
        centre, half = np.array([0.0, 0.0, -8.0]), 0.75
        cos_i = -(d @ normal)
        s_in = ((0 - centre) @ normal - half) / cos_i
        entry = s_in[:, None] * d
        sin_t = np.sqrt(1 - cos_i**2) / eta
        cos_t = np.sqrt(1 - sin_t**2)
        tangent = d + cos_i[:, None] * normal
        tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
        inside = sin_t[:, None] * tangent - cos_t[:, None] * normal
        path = 2 * half / cos_t
        exit_ = entry + path[:, None] * inside
        e_u, e_v = np.array([math.cos(a), 0.0, -math.sin(a)]), np.array([0.0, 1.0, 0.0])
        through = np.ones(len(d), bool)
        for q in (entry, exit_):
            through &= (np.abs((q - centre) @ e_u) < 5.0) & (np.abs((q - centre) @ e_v) < 5.0)
        margins = {}
        for speed_in_glass in (1.0 / eta, 1.0):
            t_exit = 17.0 - s_in - path / speed_in_glass
            x0, dprime = backward_ray_in_frame(exit_, t_exit, d, beta)
            _, margins[speed_in_glass] = ray_sphere(x0, dprime, np.array([0.0, 0.0, -16.0]), 1.2)
        margin = margins[1.0 / eta].reshape(img.covered.shape)
        through = through.reshape(img.covered.shape)
        sure_in, sure_out = through & (margin < -1e-3), through & (margin > 1e-3)
        assert sure_in.sum() > 100
        assert np.all(img.rgb[sure_in] == [1.0, 0.0, 0.0])
        assert np.all(img.rgb[sure_out] == [0.0, 0.0, 1.0])
        vacuum = (margins[1.0] < 0).reshape(img.covered.shape)
        assert (vacuum != (margin < 0))[through].sum() > 50     # the delay is visible


SHADOW = """
    [camera]
    position = [0.0, 3.0, 4.0]
    look_at = [0.0, 0.0, -6.0]
    fov = 50.0
    width = 96
    height = 96
    time = 10.0
    [render]
    shading = "lambert"
    ambient = 0.1
    shadows = true
    [[frames]]
    name = "ship"
    beta = [0.0, 0.0, 0.0]
    [[objects]]
    shape = "plane"
    frame = "ship"
    center = [0.0, 0.0, -6.0]
    normal = [0.0, 1.0, 0.0]
    size = [60.0, 60.0]
    color = [0.8, 0.8, 0.8]
    [[objects]]
    shape = "sphere"
    frame = "ship"
    center = [0.5, 1.5, -6.0]
    radius = 1.0
    subdivisions = 6
    color = [0.8, 0.3, 0.3]
    [[lights]]
    frame = "ship"
    position = [-2.0, 7.0, -4.0]
    intensity = [60.0, 60.0, 60.0]
"""


@pytest.mark.parametrize("beta, light_frame", [((0.0, 0.0, 0.0), "ship"),
                                               ((0.7, 0.0, 0.3), "ship"),
                                               ((0.5, 0.0, 0.0), "camera")])
def test_shadow_of_a_sphere_matches_the_static_shadow_in_its_frame(tmp_path, tracer, beta,
                                                                    light_frame):
    text = SHADOW
    if light_frame == "camera":
        text = text.replace('[[lights]]\n    frame = "ship"', '[[lights]]\n    frame = "camera"')
    scene = load(text, tmp_path, beta=beta)
    assert scene.lights[0].frame == light_frame
    img = tracer.render(scene)
    with saved_on_failure(f"test_shadow_{light_frame}_{beta[0]}", shadow=img):
        beta = np.asarray(beta)
        d = pixel_dirs(scene.camera)
        x0, dprime = backward_ray_in_frame(scene.camera.position, 10.0, d, beta)
        centre, light = np.array([0.5, 1.5, -6.0]), np.array([-2.0, 7.0, -4.0])
        s_sph, _ = ray_sphere(x0, dprime, centre, 1.0)
        with np.errstate(divide="ignore"):
            s = -x0[1] / dprime[..., 1]                         # the floor y' = 0
        p = x0 + s[..., None] * dprime
        floor = (s > 0) & (s < s_sph) & (np.abs(p[..., 0]) < 29.0) & (np.abs(p[..., 2] + 6.0) < 29.0)
        if light_frame == "ship":
            # Light, floor and sphere share a frame: the ordinary static shadow there.
            light_obj = np.broadcast_to(light, p.shape)
        else:
            # Light at rest in S: the photon left it at t_E = t_P - |x_P - L| / c (in S);
            # that emission event, seen in the ship frame, is where the shadow ray starts.
            _, t_from_obj = lorentz(np.asarray(scene.camera.position), np.float64(10.0), beta)
            t_p_obj = t_from_obj - s * np.linalg.norm(dprime, axis=-1)
            x_p, t_p = lorentz(p, t_p_obj, -beta)
            t_e = t_p - np.linalg.norm(x_p - light, axis=-1)
            light_obj, _ = lorentz(np.broadcast_to(light, p.shape), t_e, beta)
        # Shadow: the segment floor -> light passes within R of the sphere's centre.
        to_light = light_obj - p
        L = np.linalg.norm(to_light, axis=-1)
        u = to_light / L[..., None]
        along = np.einsum("...i,...i", centre - p, u)
        miss = np.linalg.norm(centre - p - along[..., None] * u, axis=-1)
        shadow = floor & (miss < 1.0 - 1e-3) & (along > 0) & (along < L)
        lit = floor & ((miss > 1.0 + 1e-3) | (along < -1.0)) & (to_light[..., 1] > 0)
        assert shadow.sum() > 30 and lit.sum() > 1000
        assert np.all(img.obj_id[floor] == 0)
        # Floor colour: 0.8 * (ambient + I cos / r^2) where lit, 0.8 * ambient in the shadow.
        cos = to_light[..., 1] / L
        expect = 0.8 * (0.1 + 60.0 * cos / L**2)
        np.testing.assert_allclose(img.rgb[shadow], 0.08, rtol=1e-5)
        np.testing.assert_allclose(img.rgb[lit][:, 0], expect[lit], rtol=1e-4)


# ----------------------------------------------------------------------------- vs T-Buffer

@pytest.mark.parametrize("name", ["spheres", "teapot", "bars"])
def test_ids_and_rgb_agree_with_the_tbuffer(name, tracer, renderer):
    scene = tbuffer.load_scene(name, width=96, height=96)
    ref = renderer.render(scene)
    img = tracer.render(scene)
    with saved_on_failure("test_ids_and_rgb_agree_with_the_tbuffer", raytrace=img, tbuffer=ref):
        covered = ref.covered | img.covered
        assert covered.sum() > 300
        assert (ref.prim_id == img.prim_id)[covered].mean() >= 0.99
        assert (ref.obj_id == img.obj_id)[covered].mean() >= 0.999
        same = (ref.prim_id == img.prim_id) & ref.covered
        np.testing.assert_allclose(img.rgb[same], ref.rgb[same], rtol=1e-3, atol=1e-6)
        np.testing.assert_allclose(img.t[same], ref.t[same], rtol=1e-5, atol=1e-4)
        np.testing.assert_allclose(img.z[same], ref.z[same], rtol=1e-5)
        bg = ~img.covered
        assert np.all(np.isneginf(img.t[bg])) and np.all(np.isposinf(img.z[bg]))
        assert np.all(img.rgb[bg] == scene.render.background.astype(np.float32))


def test_cross_frame_lights_and_motion_blur_agree_with_the_tbuffer(tracer, renderer):
    # Lights at rest in the camera frame shining on spheres in two moving frames, over a shutter.
    scene = tbuffer.load_scene("spheres", width=64, height=64)
    scene.camera.shutter, scene.camera.samples = 2.0, 3
    ref = renderer.render(scene)
    img = tracer.render(scene)
    assert img.info["imaging_times"] == ref.info["imaging_times"]
    same = (ref.prim_id == img.prim_id) & ref.covered
    assert same.sum() >= 0.99 * (ref.covered | img.covered).sum()
    # RGB of motion blur mixes several imaging times: compare where no pixel edge moved.
    stable = same & np.all(np.abs(img.rgb - ref.rgb) < 1e-2, axis=-1)
    assert stable.sum() > 0.9 * same.sum()
    np.testing.assert_allclose(img.rgb[stable], ref.rgb[stable], rtol=1e-3, atol=1e-6)


# ----------------------------------------------------------------------------- optics mix

OPACITY = """
    [camera]
    position = [0.0, 0.0, 0.0]
    look_at = [0.0, 0.0, -1.0]
    fov = 30.0
    width = 32
    height = 32
    [render]
    shading = "flat"
    background = [0.0, 0.0, 1.0]
    [[objects]]
    shape = "plane"
    center = [0.0, 0.0, -5.0]
    normal = [0.0, 0.0, 1.0]
    size = [100.0, 100.0]
    opacity = 0.25
    color = [1.0, 0.0, 0.0]
    [[objects]]
    shape = "plane"
    center = [0.0, 0.0, -7.0]
    normal = [0.0, 0.0, 1.0]
    size = [100.0, 100.0]
    opacity = 0.5
    reflectivity = 0.5
    color = [0.0, 1.0, 0.0]
"""


def test_opacity_and_reflectivity_mix_front_to_back(tmp_path, tracer):
    scene = load(OPACITY, tmp_path)
    img = tracer.render(scene)
    # Front sheet: 0.25 red + 0.75 behind. Back sheet: 0.25 green + 0.25 mirror + 0.5
    # straight on to the background; its mirror sees the front sheet from behind: 0.25 red
    # + 0.75 background through it.
    assert np.all(img.obj_id == 0)
    rgb = img.rgb.reshape(-1, 3).astype(np.float64)
    red, green, blue = np.eye(3)
    back = 0.25 * green + 0.25 * (0.25 * red + 0.75 * blue) + 0.5 * blue
    np.testing.assert_allclose(rgb, np.broadcast_to(0.25 * red + 0.75 * back, rgb.shape),
                               rtol=1e-6, atol=1e-7)
    scene.render.max_depth = 0                  # no mirror: its share is lost (black)
    img0 = tracer.render(scene)
    back0 = 0.25 * green + 0.5 * blue
    np.testing.assert_allclose(img0.rgb.reshape(-1, 3),
                               np.broadcast_to(0.25 * red + 0.75 * back0, rgb.shape), rtol=1e-6)


def test_glass_conserves_energy_and_depth_zero_stops_recursion(tmp_path, tracer):
    scene = slab_scene(tmp_path, color=(1.0, 1.0, 1.0), background=(1.0, 1.0, 1.0),
                       max_depth=8)
    img = tracer.render(scene)
    # A white world seen through clear glass (Fresnel on) is white, up to the paths cut
    # by the depth limit and the throughput threshold.
    assert np.all(img.rgb <= 1.0 + 1e-6) and np.all(img.rgb > 0.99)
    scene.render.max_depth = 0
    img0 = tracer.render(scene)
    through = img0.obj_id == 0
    assert through.sum() > 1000 and np.all(img0.rgb[through] == 0)


# ----------------------------------------------------------------------------- sampling, threads

def test_spp_jitter_is_deterministic_and_channels_stay_at_pixel_centres(tmp_path, tracer):
    scene = load(SPHERE_AT_REST, tmp_path, width=48, height=40)
    one = tracer.render(scene)
    scene.render.spp = 4
    a, b = tracer.render(scene), tracer.render(scene)
    np.testing.assert_array_equal(a.rgb, b.rgb)
    np.testing.assert_array_equal(a.prim_id, one.prim_id)
    np.testing.assert_array_equal(a.z, one.z)
    c = one.covered
    interior = np.zeros_like(c)                 # covered with all 8 neighbours covered
    interior[1:-1, 1:-1] = np.all([c[1 + i:c.shape[0] - 1 + i, 1 + j:c.shape[1] - 1 + j]
                                   for i in (-1, 0, 1) for j in (-1, 0, 1)], axis=0)
    assert interior.sum() > 100
    assert np.all(a.rgb[interior] == one.rgb[interior])
    partial = (a.rgb[..., 0] > 0) & (a.rgb[..., 0] < 1)
    assert partial.sum() > 20                               # antialiased outline
    scene.camera.seed = 7
    other = tracer.render(scene)
    assert not np.array_equal(other.rgb, a.rgb)
    assert a.info["camera_rays"] == 5 * 48 * 40             # 4 samples + the channel ray


def test_motion_blur_averages_the_imaging_times(tmp_path, tracer):
    scene = load(PENROSE.replace("subdivisions = 6", "subdivisions = 3"), tmp_path,
                 width=40, height=40)
    scene.camera.shutter, scene.camera.samples, scene.camera.seed = 3.0, 4, 3
    blurred = tracer.render(scene)
    times = blurred.info["imaging_times"]
    assert times == sorted(times) and len(times) == 4 and times[-1] <= 10.0
    singles = []
    for t in times:
        s = scene.copy()
        s.camera.shutter, s.camera.time = 0.0, t
        singles.append(tracer.render(s))
    np.testing.assert_allclose(blurred.rgb, np.mean([s.rgb for s in singles], axis=0), atol=1e-6)
    np.testing.assert_array_equal(blurred.prim_id, singles[-1].prim_id)
    np.testing.assert_array_equal(blurred.t, singles[-1].t)
    assert not np.array_equal(singles[0].prim_id, singles[-1].prim_id)


def test_threads_chunks_and_pixel_blocks_do_not_change_the_image(monkeypatch):
    import raytrace_ref.tracer
    scene = tbuffer.load_scene("spheres", width=48, height=48)
    scene.render.shadows = True
    a = RayTracer(threads=1).render(scene)
    monkeypatch.setattr(raytrace_ref.tracer, "PIXEL_BLOCK", 1000)
    b = RayTracer(threads=2, chunk_size=257).render(scene)
    for k in ("rgb", "t", "z", "prim_id", "obj_id"):
        np.testing.assert_array_equal(getattr(a, k), getattr(b, k))
    assert b.info["rays_per_second"] > 0 and b.timings["total"] > 0


def test_reused_tracer_follows_changed_velocities_and_materials():
    """(The spheres at subdivision 3: each fresh tracer builds its own BVHs.)"""
    def spheres(**kw):
        scene = tbuffer.load_scene("spheres", width=40, height=40, **kw)
        for o in scene.objects:
            o.params["subdivisions"] = 3
        return scene
    rt = RayTracer()
    first = rt.render(spheres())
    scene = spheres(beta=(0.0, 0.6, 0.0))
    again = rt.render(scene)
    fresh = RayTracer().render(scene)
    np.testing.assert_array_equal(again.prim_id, fresh.prim_id)
    np.testing.assert_array_equal(again.rgb, fresh.rgb)
    assert not np.array_equal(first.prim_id, again.prim_id)
    scene.objects[0].material.color = np.array([0.1, 0.2, 0.3])
    recoloured = rt.render(scene)
    np.testing.assert_array_equal(recoloured.rgb, RayTracer().render(scene).rgb)


# ----------------------------------------------------------------------------- bad input

def test_bad_materials_and_limits_are_rejected(tmp_path, tracer):
    base = SPHERE_AT_REST
    with pytest.raises(SceneError, match="reflectivity"):
        load(base + "    reflectivity = 1.5\n", tmp_path)
    with pytest.raises(SceneError, match="ior"):
        load(base + "    ior = 0.5\n", tmp_path)
    with pytest.raises(SceneError, match="max_depth"):
        load(base.replace('shading = "flat"', 'shading = "flat"\n    max_depth = 1000'), tmp_path)
    scene = load(base + "    reflectivity = 0.7\n    transmission = 0.6\n", tmp_path)
    with pytest.raises(SceneError, match="exceeds 1"):
        tracer.render(scene)
    scene = load(base, tmp_path)
    scene.render.max_depth = -1
    with pytest.raises(SceneError, match="max_depth"):
        tracer.render(scene)
    scene.render.max_depth = 2.5
    with pytest.raises(SceneError, match="max_depth"):
        tracer.render(scene)
    scene = load(base, tmp_path)
    scene.objects[0].material.opacity = float("nan")
    with pytest.raises(SceneError, match="opacity"):
        tracer.render(scene)
    with pytest.raises(TBufferError, match="threads"):
        RayTracer(threads=0)


def test_empty_scene_is_background(tmp_path, tracer):
    scene = load("""
        [camera]
        width = 8
        height = 6
        [render]
        background = [0.5, 0.25, 1.0]
        spp = 2
    """, tmp_path)
    from tbuffer.checks import EmptySceneWarning
    with pytest.warns(EmptySceneWarning):           # rendered, with a warning
        img = tracer.render(scene)
    assert not img.covered.any()
    np.testing.assert_allclose(img.rgb, np.broadcast_to([0.5, 0.25, 1.0], (6, 8, 3)))
    assert np.all(np.isneginf(img.t)) and np.all(np.isposinf(img.z))
    assert np.all(img.obj_id == BACKGROUND_ID)


def test_camera_inside_an_object_is_refused(tmp_path, tracer):
    scene = load(SPHERE_AT_REST.replace("[0.3, 0.2, 0.5]", "[0.4, -0.3, -6.0]"), tmp_path)
    with pytest.raises(SceneError, match="inside"):
        tracer.render(scene)


def test_cli_raytrace_writes_channels_and_reports_errors_in_one_line(tmp_path, capsys):
    from tbuffer.tools.cli import main
    out = tmp_path / "out.exr"
    main(["raytrace", "spheres", "-o", str(out), "--width", "32", "--height", "24",
          "--threads", "2"])
    back = tbuffer.read_exr(out)
    assert back.rgb.shape == (24, 32, 3) and back.covered.any()
    assert {"R", "G", "B", "T", "Z", "ID", "OBJ"} <= set(back.info["channels"])
    capsys.readouterr()
    bad = tmp_path / "bad.toml"
    bad.write_text(textwrap.dedent(SPHERE_AT_REST) + "reflectivity = 0.9\ntransmission = 0.9\n")
    target = tmp_path / "bad.exr"
    with pytest.raises(SystemExit) as e:
        main(["raytrace", str(bad), "-o", str(target)])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "exceeds 1" in err
    assert not target.exists() and not list(tmp_path.glob(".bad.exr*"))
