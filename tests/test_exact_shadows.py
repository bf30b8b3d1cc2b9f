"""Exact moving-occluder shadows (issue 13): the T-Buffer's exact lists against the ray
tracer, against closed forms in numpy, and what stays on the device."""
import numpy as np
import pytest

import tbuffer

from conftest import scene_from_toml

raytrace_ref = pytest.importorskip("raytrace_ref")


@pytest.fixture(scope="module")
def tracer():
    return raytrace_ref.RayTracer()


def rgb_mismatch(a, b):
    """Per pixel: the largest channel difference relative to b's brightest channel."""
    return np.abs(a - b).max(-1) / np.maximum(b.max(-1), 1e-3)


def near(mask, radius):
    """Pixels within `radius` (Chebyshev) of a True pixel of mask."""
    out = mask.copy()
    for dy in range(-radius, radius + 1):
        for dx in range(-radius, radius + 1):
            out |= np.roll(np.roll(mask, dy, 0), dx, 1)
    return out


def shadow_edges(lit_fraction):
    """Pixels whose light class (the fraction of unshadowed light, in eighths) differs from a
    4-neighbour's: the shadow edges of an image."""
    level = np.round(np.nan_to_num(lit_fraction, nan=1.0) * 8).astype(int)
    edge = np.zeros(level.shape, bool)
    for axis in (0, 1):
        d = np.diff(level, axis=axis) != 0
        if axis == 0:
            edge[1:] |= d
            edge[:-1] |= d
        else:
            edge[:, 1:] |= d
            edge[:, :-1] |= d
    return edge


def compare_with_tracer(scene, renderer, tracer, save_on_failure):
    """The issue's goals: at most 0.5% of the covered pixels more than 5% off the tracer in
    RGB, and none of those more than 2 px from one of the tracer's shadow edges (pixels at
    object silhouettes, where the two renderers' coverage differs, aside)."""
    img = renderer.render(scene)
    ref = tracer.render(scene)
    scene.render.shadows = False
    ref_unshadowed = tracer.render(scene)
    scene.render.shadows = True
    save_on_failure(("tbuffer", img))
    save_on_failure(("raytrace", ref))
    covered = img.covered & ref.covered
    bad = covered & (rgb_mismatch(img.rgb, ref.rgb) > 0.05)
    assert bad.sum() <= 0.005 * covered.sum(), (bad.sum(), covered.sum())
    with np.errstate(invalid="ignore", divide="ignore"):
        lit = ref.rgb.sum(-1) / ref_unshadowed.rgb.sum(-1)
    obj = np.where(covered, ref.obj_id.astype(np.int64), -1)
    silhouette = near(shadow_edges(obj / (obj.max() + 1.0)) | (img.obj_id != ref.obj_id), 1)
    far_from_edge = bad & ~near(shadow_edges(lit), 2) & ~silhouette
    assert not far_from_edge.any(), np.argwhere(far_from_edge)[:10]
    # The scene must have shadows to test: a good share of covered pixels darkened.
    assert ((lit < 0.9) & covered).sum() > 0.01 * covered.sum()
    assert img.info["shadow_error_bound"] == 0.0
    return img, ref, lit


@pytest.mark.parametrize("name", ["shadow_box", "shadow_sphere"])
def test_issue13_scenes_match_the_ray_tracer(renderer, tracer, save_on_failure, name):
    scene = tbuffer.load_scene(name)
    img, _, _ = compare_with_tracer(scene, renderer, tracer, save_on_failure)
    assert img.info["shadow_exact"]["exact_pairs"] > 0


THREE_FRAMES = """
[camera]
position = [0.0, 5.0, 8.0]
look_at = [0.0, 0.0, -2.0]
fov = 60.0
width = 192
height = 128
time = 10.0
[render]
shading = "lambert"
ambient = 0.1
shadows = true
[[frames]]
name = "lamp"
beta = {lamp}
[[frames]]
name = "ship"
beta = [0.6, 0.0, 0.0]
[[frames]]
name = "ground"
beta = {ground}
[[objects]]
shape = "plane"
frame = "ground"
center = [0.0, 0.0, -2.0]
size = [40.0, 30.0]
divisions = 6
[[objects]]
shape = "sphere"
frame = "ship"
center = [0.0, 1.6, -2.0]
radius = 1.0
subdivisions = 3
color = [0.8, 0.4, 0.3]
[[objects]]
shape = "box"
frame = "ship"
center = [-3.0, 1.0, -3.0]
size = [0.6, 2.0, 0.6]
opacity = {opacity}
[[lights]]
frame = "lamp"
position = [-1.0, 6.0, 0.0]
intensity = [50.0, 50.0, 50.0]
"""


@pytest.mark.parametrize("lamp, ground, opacity", [
    ("[0.0, 0.0, -0.3]", "[-0.4, 0.0, 0.0]", 1.0),   # light, occluders, receivers: 3 frames
    ("[0.6, 0.0, 0.0]", "[0.0, 0.0, 0.0]", 0.5),     # lamp with the occluders, floor moving
    ("[0.0, 0.0, 0.0]", "[0.0, 0.0, 0.0]", 0.5),     # translucent moving occluder
])
def test_light_occluders_receivers_in_different_frames_match_the_tracer(
        renderer, tracer, tmp_path, save_on_failure, lamp, ground, opacity):
    scene = scene_from_toml(THREE_FRAMES.format(lamp=lamp, ground=ground, opacity=opacity),
                            tmp_path)
    compare_with_tracer(scene, renderer, tracer, save_on_failure)


TRANSLUCENT = """
[camera]
position = [0.0, 5.0, 8.0]
look_at = [0.0, 0.0, -2.0]
fov = 60.0
width = 192
height = 128
time = 10.0
[render]
shading = "lambert"
ambient = 0.1
shadows = true
[[frames]]
name = "ship"
beta = [0.7, 0.0, 0.0]
[[objects]]
shape = "plane"
center = [0.0, 0.0, -2.0]
size = [40.0, 30.0]
[[objects]]
shape = "box"
frame = "ship"
center = [0.5, 2.0, -2.0]
size = [2.0, 1.0, 2.0]
opacity = 0.4
[[objects]]
shape = "box"
center = [3.0, 1.5, -0.5]
size = [2.5, 0.4, 2.5]
opacity = 0.7
[[lights]]
position = [0.0, 7.0, -1.0]
intensity = [50.0, 50.0, 50.0]
"""


def test_translucent_occluders_pass_one_minus_opacity_per_surface(renderer, tracer, tmp_path,
                                                                 save_on_failure):
    """A closed translucent box (moving, or at rest with the lamp) is crossed twice: the floor
    behind it gets (1 - opacity)^2 of the light, as in the ray tracer."""
    scene = scene_from_toml(TRANSLUCENT, tmp_path)
    img, ref, lit = compare_with_tracer(scene, renderer, tracer, save_on_failure)
    floor = (img.obj_id == 0) & (ref.obj_id == 0)
    scene.render.shadows = False
    off = renderer.render(scene)
    ambient = 0.1 * 0.8
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = (img.rgb[..., 0] - ambient) / (off.rgb[..., 0] - ambient)
    inner = ~near(shadow_edges(lit), 2) & floor
    for alpha in (0.4, 0.7):
        assert (inner & (np.abs(ratio - (1 - alpha) ** 2) < 0.05)).sum() > 30, alpha
    assert np.isclose(np.median(ratio[inner & (np.abs(ratio - 0.36) < 0.05)]), 0.36, atol=2e-3)
    assert np.isclose(np.median(ratio[inner & (np.abs(ratio - 0.09) < 0.05)]), 0.09, atol=2e-3)


CLOSED_FORM = """
[camera]
position = [0.0, 6.0, 4.0]
look_at = [0.0, 0.0, -3.0]
fov = 70.0
width = 200
height = 150
time = 10.0
[render]
shading = "lambert"
ambient = 0.1
shadows = true
[[frames]]
name = "ship"
beta = [{beta}, 0.0, 0.0]
[[objects]]
shape = "plane"
center = [0.0, 0.0, -3.0]
size = [40.0, 40.0]
divisions = 4
[[objects]]
shape = "sphere"
frame = "ship"
center = [{cx}, 1.5, -3.0]
radius = 1.0
subdivisions = 4
[[lights]]
frame = "{lamp_frame}"
position = [{lx}, 6.0, -2.0]
intensity = [50.0, 50.0, 50.0]
"""


def closed_form_shadow(beta, lamp_in_ship, center_rest, lamp_rest, cam, basis_rows, c=1.0,
                       frozen=False):
    """Scaled distance (H, W) of each floor pixel's photon segment from the sphere (< 1:
    shadowed), all in the camera frame S with numpy alone: the sphere at rest in a frame
    moving at (beta, 0, 0) is, at S time t, the ellipsoid of centre (X'/gamma + beta t, Y', Z')
    contracted by gamma along x; a lamp at rest in that frame moves the same way, one at
    rest in S stays. The photon reaching the floor point P at t_P left the lamp at the
    retarded time t_E (light-cone equation) and runs straight in S. frozen: the sphere held
    where it is at t_P instead (what a renderer without retardation would show)."""
    g = 1.0 / np.sqrt(1.0 - beta * beta)
    v = np.array([beta * c, 0.0, 0.0])
    fwd, right, up, th, aspect, w, h = basis_rows
    xs = ((np.arange(w) + 0.5) / w * 2 - 1) * th * aspect
    ys = (1 - (np.arange(h) + 0.5) / h * 2) * th
    d = fwd + xs[None, :, None] * right + ys[:, None, None] * up
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    s = -cam[1] / d[..., 1]                                   # the floor: y = 0 in S
    p = cam + s[..., None] * d
    t_p = 10.0 - s / c

    def rest_to_s(x_rest):          # position at S time 0 of a point at rest in the ship
        return np.array([x_rest[0] / g, x_rest[1], x_rest[2]])
    c0 = rest_to_s(center_rest)
    if lamp_in_ship:
        d0 = p - rest_to_s(lamp_rest)                         # P - L(t) = d0 - v t
        qa = v @ v - c * c
        qb = 2 * (c * c * t_p - d0 @ v)
        qc = (d0 * d0).sum(-1) - c * c * t_p ** 2
        disc = np.sqrt(qb * qb - 4 * qa * qc)
        roots = np.stack([(-qb + disc) / (2 * qa), (-qb - disc) / (2 * qa)])
        t_e = np.where(roots[0] < t_p, roots[0], roots[1])
        x_e = rest_to_s(lamp_rest) + t_e[..., None] * v
    else:
        x_e = np.broadcast_to(np.asarray(lamp_rest, float), p.shape)
        t_e = t_p - np.linalg.norm(p - x_e, axis=-1) / c
    # photon x(t) = x_e + (p - x_e)(t - t_e)/(t_p - t_e); sphere centre c0 + v t
    rate = (p - x_e) / (t_p - t_e)[..., None]
    a = x_e - rate * t_e[..., None] - c0                      # x(t) - centre = a + b t
    b = rate - v
    if frozen:
        a, b = x_e - rate * t_e[..., None] - (c0 + t_p[..., None] * v), rate
    scale = np.array([g, 1.0, 1.0])
    sa, sb = a * scale, b * scale
    t = -(sa * sb).sum(-1) / (sb * sb).sum(-1)
    t = np.clip(t, t_e, t_p)
    return np.linalg.norm(sa + t[..., None] * sb, axis=-1)


def foot_distance(cam, basis_rows, lx, lamp_in_ship, beta):
    """Horizontal distance (H, W) of each pixel's floor point from the lamp's foot (the
    lamp's S position at S time -4 when it moves with the ship)."""
    fwd, right, up, th, aspect, w, h = basis_rows
    xs = ((np.arange(w) + 0.5) / w * 2 - 1) * th * aspect
    ys = (1 - (np.arange(h) + 0.5) / h * 2) * th
    d = fwd + xs[None, :, None] * right + ys[:, None, None] * up
    p = cam + (-cam[1] / d[..., 1])[..., None] * d
    x_lamp = lx * np.sqrt(1 - beta * beta) + beta * -4.0 if lamp_in_ship else lx
    return np.hypot(p[..., 0] - x_lamp, p[..., 2] + 2.0)


@pytest.mark.parametrize("beta", [0.0, 0.5, 0.9])
@pytest.mark.parametrize("lamp_in_ship", [False, True])
def test_sphere_shadow_on_a_plane_closed_form(renderer, tmp_path, save_on_failure, beta,
                                              lamp_in_ship):
    """The shadow is where the sphere was when the photon passed it (not where it is now):
    the T-Buffer's shadow mask equals the closed form away from a thin band (tessellation,
    and the static map's texels when the lamp is at rest with the sphere)."""
    g = 1.0 / np.sqrt(1.0 - beta * beta)
    # The sphere over the floor's middle at S time -1, the lamp over it at about t = -4.
    cx = g * beta * 1.0
    lx = g * (-1.0 + 4.0 * beta) if lamp_in_ship else -1.0
    scene = scene_from_toml(CLOSED_FORM.format(beta=beta, cx=cx, lx=lx,
                                               lamp_frame="ship" if lamp_in_ship else "camera"),
                            tmp_path)
    img = renderer.render(scene)
    save_on_failure(("shadow", img))
    cam = np.array([0.0, 6.0, 4.0])
    fwd = np.array([0.0, -6.0, -7.0]) / np.linalg.norm([0.0, -6.0, -7.0])
    right = np.cross(fwd, [0.0, 1.0, 0.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    th = np.tan(np.radians(35.0))
    dist = closed_form_shadow(beta, lamp_in_ship, (cx, 1.5, -3.0), (lx, 6.0, -2.0), cam,
                              (fwd, right, up, th, 200 / 150, 200, 150))
    # The floor within 10 units of the lamp's foot: farther out, at grazing incidence, the
    # static map's depth bias leaves acne (a limit of the static map, not of the lists).
    # Only where the lamp is above the floor's horizon as seen in its frame (lit at all).
    scene.render.shadows = False
    lit = renderer.render(scene).rgb[..., 0] > 0.08 + 1e-3   # ambient 0.1 x colour 0.8
    floor = lit & (img.obj_id == 0) & (foot_distance(
        cam, (fwd, right, up, th, 200 / 150, 200, 150), lx, lamp_in_ship, beta) < 10.0)
    shadowed = img.rgb[..., 0] < 0.08 + 1e-4
    margin = 0.03 if not lamp_in_ship else 0.06
    sure_in, sure_out = floor & (dist < 1 - margin), floor & (dist > 1 + margin)
    assert sure_in.sum() > 200 and sure_out.sum() > 5000
    assert shadowed[sure_in].all(), np.argwhere(sure_in & ~shadowed)[:5]
    assert not shadowed[sure_out].any(), np.argwhere(sure_out & shadowed)[:5]
    if beta >= 0.5:
        # The test can tell: the shadow of the sphere frozen where it is when each photon
        # arrives (no retardation) is far from the one rendered.
        frozen = closed_form_shadow(beta, lamp_in_ship, (cx, 1.5, -3.0), (lx, 6.0, -2.0), cam,
                                    (fwd, right, up, th, 200 / 150, 200, 150), frozen=True)
        assert (floor & (frozen < 1) & ~shadowed).sum() > 100


def render_seeing_windows(renderer, scene):
    """(the image, the exact lists' windows that ShadowStage.window found for it)"""
    seen = {}
    window = renderer.shadows.window
    def spy(*a, **k):
        seen["w"] = window(*a, **k)
        return seen["w"]
    renderer.shadows.window = spy
    try:
        return renderer.render(scene), seen["w"]
    finally:
        del renderer.shadows.window


def test_time_window_bounds_every_receiver(renderer):
    """The device reduction's window holds every visible receiver's light-frame emission
    and reception times (computed here from the image's Z in numpy)."""
    from tbuffer.camera import camera_basis
    from tbuffer.relativity import object_from_camera
    scene = tbuffer.load_scene("shadow_sphere", width=96, height=64)
    img, windows = render_seeing_windows(renderer, scene)
    lo, mid, hi = windows[0]
    cam = scene.camera
    basis = camera_basis(cam.position, cam.look_at, cam.up, cam.fov, cam.width, cam.height)
    z = img.z[img.covered]
    x = cam.position + z[:, None] * basis.pixel_directions()[img.covered]
    x_l, t_l = object_from_camera(x, cam.time - z, scene.frames[0].beta)
    t_emit = t_l - np.linalg.norm(x_l - scene.lights[0].position, axis=1)
    tol = 1e-4 * (1 + np.abs(t_emit).max())
    assert lo <= t_emit.min() + tol and t_emit.max() - tol <= mid <= t_emit.max() + tol
    assert hi >= t_l.max() - tol and hi <= t_l.max() + tol


def test_a_frame_without_visible_receivers_is_the_background(renderer, tracer):
    """The camera turned to the empty sky, as an animation's pan may: the window of a light
    that no receiver reached is empty (+inf, -inf, -inf), not an overflow (its ints as the
    device left them decoded as NaN, which was refused as one), and the frame is the
    background in both renderers."""
    scene = tbuffer.load_scene("shadow_box", width=48, height=32)
    cam = scene.camera
    cam.look_at = cam.position + 10.0 * (cam.position - np.asarray(cam.look_at))
    img, windows = render_seeing_windows(renderer, scene)
    ref = tracer.render(scene)
    assert not img.covered.any() and not ref.covered.any()
    assert np.array_equal(windows, [[np.inf, -np.inf, -np.inf]] * len(scene.lights))
    np.testing.assert_array_equal(img.rgb, ref.rgb)
    assert img.info["shadow_exact"]["exact_pairs"] == 0


def test_steady_frames_read_back_only_a_few_numbers(renderer, monkeypatch):
    """Shadow data stays on the device: after the first frame (static cube maps), a frame
    with exact lists copies only a few numbers to the host (window, list size)."""
    import pyopencl as cl
    scene = tbuffer.load_scene("shadow_box", width=96, height=64)
    renderer.render(scene)
    read = []
    real = cl.enqueue_copy

    def counting(queue, dest, src, **kw):
        if isinstance(dest, np.ndarray):
            read.append(dest.nbytes)
        return real(queue, dest, src, **kw)
    prepare = renderer.shadows.prepare
    def shadow_stage_only(*a, **k):       # the visibility stages are another module's
        monkeypatch.setattr(cl, "enqueue_copy", counting)
        try:
            return prepare(*a, **k)
        finally:
            monkeypatch.setattr(cl, "enqueue_copy", real)
    monkeypatch.setattr(renderer.shadows, "prepare", shadow_stage_only)
    img = renderer.render(scene)
    assert img.info["shadow_exact"]["exact_pairs"] > 0
    assert sum(read) <= 64, read


def test_float_precision_limit_is_reported_not_silent(renderer, tmp_path):
    """Far from t = 0 the float32 event coordinates round to more than the shadow epsilon:
    the renderer warns and says so in img.info instead of silently losing exactness."""
    text = THREE_FRAMES.format(lamp="[0.0, 0.0, 0.0]", ground="[0.0, 0.0, 0.0]", opacity=1.0)
    scene = scene_from_toml(text.replace("time = 10.0", "time = 1.0e6"), tmp_path)
    with pytest.warns(RuntimeWarning, match="exact shadows"):
        img = renderer.render(scene)
    assert "precision_warning" in img.info["shadow_exact"]
    scene = scene_from_toml(text, tmp_path)
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        img = renderer.render(scene)
    assert "precision_warning" not in img.info["shadow_exact"]


def test_two_lights_in_two_frames_match_the_tracer(renderer, tracer, save_on_failure):
    """Each light has its own lists (tile offsets, slices, window): a lamp at rest in the
    camera frame and one riding with the sphere, both casting the sphere's shadow."""
    from tbuffer.scene import Light
    scene = tbuffer.load_scene("shadow_sphere", width=192, height=128)
    first = scene.lights[0]
    # The riding lamp first: its lists (the floor only) come first, the other's after them.
    scene.lights.insert(0, Light(frame="ship", position=np.array([2.0, 5.0, -3.0]),
                                 intensity=first.intensity))
    img, _, _ = compare_with_tracer(scene, renderer, tracer, save_on_failure)
    frame_index = renderer.prepare(scene).frame_index
    assert img.info["shadow_exact"]["exact_triangles"] == sum(
        int((frame_index != scene.frame_index(light.frame)).sum()) for light in scene.lights)


def _binned(renderer, tris, vz, geometry, t_last=4.0):
    """Which of the triangles tris (T, 3, 3) (light frame, light at the origin, velocity
    (0, 0, vz[i])) shadow_bin_count gives any tile box over the window [0, t_last] (one
    slice, every tile occupied), through _Worldlines' device buffers and exit_culled()."""
    import pyopencl as cl

    from tbuffer.pipeline.shadows import _Worldlines
    m, g = len(tris), 8
    va = np.zeros((m, 3, 3))
    va[:, :, 2] = np.asarray(vz)[:, None]
    lines = _Worldlines(renderer, 99, np.asarray(tris, float), np.zeros((m, 3)), va,
                        np.arange(m), geometry)
    lines.rebase(renderer.queue, 0.0)
    q, b = renderer.queue, renderer.buffers
    n_tiles = 6 * g * g
    bits = b.upload(q, "test_bits", np.full((n_tiles + 31) // 32, 0xFFFFFFFF, np.uint32))
    counts = b.upload(q, "test_counts", np.zeros(n_tiles, np.int32))
    boxes = b.get("test_boxes", 8 * m * 6)             # (tile box, fine box) per face
    cull = b.upload(q, "test_cull", lines.exit_culled(0.0, t_last))
    kernel = renderer.programs.kernel("shadow_bin.cl", "shadow_bin_count")
    mask = b.get("test_slice_mask", 4 * m)
    kernel(q, (64,), (64,), lines.x0, lines.v, np.int32(m), np.int32(1), np.float32(0.0),
           np.float32(t_last), np.float32(t_last), np.float32(1.0), np.int32(g), np.int32(0),
           renderer._faces_buf, bits, counts, boxes, mask, lines.slot, cull)
    out, slices = np.empty((m, 6, 2), np.uint32), np.empty(m, np.uint32)
    cl.enqueue_copy(q, out, boxes)
    cl.enqueue_copy(q, slices, mask)
    written = (slices & 1).astype(bool)                # boxes of unwritten slices are stale
    return np.nonzero(written & out[:, :, 0].any(axis=1))[0].tolist()


def test_only_faces_a_photon_can_enter_stay_in_the_lists(renderer):
    """shadow_bin_count drops a closed opaque face with the light behind its plane for the
    whole window; one facing the light, one whose plane the light crosses during the
    window, and faces of open or translucent surfaces stay."""
    from types import SimpleNamespace

    def face(z, normal_sign, x=1.0):
        """A triangle in the plane z (light at the origin), normal +/- z, off the light's
        axis by x."""
        tri = np.array([[x, 0, z], [x + 1, 0, z], [x, 1, z]], float)
        return tri[[0, 2, 1]] if normal_sign < 0 else tri

    tris = [face(2.0, -1),          # normal towards the light: an entry
            face(2.0, +1),          # light behind the plane: exit only -> dropped
            face(2.0, +1),          # moving at -0.9c: the plane passes the light at t = 2.2
            face(2.0, +1),          # open surface: stays
            face(2.0, +1)]          # translucent: stays
    geometry = SimpleNamespace(closed=np.array([True, True, True, False, True]),
                               obj_index=np.array([0, 0, 2, 0, 1]),
                               opacity=np.array([1.0, 0.5, 1.0]))
    assert _binned(renderer, tris, [0, 0, -0.9, 0, 0], geometry) == [0, 2, 3, 4]
    # A closed object whose swept box holds the light keeps its exit-only faces: a photon
    # from inside crosses no entry.
    around = SimpleNamespace(closed=np.array([True, True]), obj_index=np.array([0, 0]),
                             opacity=np.array([1.0]))
    assert _binned(renderer, [face(2.0, +1, x=-0.5), face(-2.0, -1, x=-0.5)], [0, 0],
                   around) == [0, 1]


def test_the_slice_pretest_changes_no_list(renderer):
    """shadow_bin_count's capsule pretest only skips slices that would get no entry: with it
    and without it the lists hold as many entries and the images are the same, on the
    issue 13 scenes and with the lamp where the sphere's shadow crosses cube-face borders."""
    from tbuffer.pipeline.shadows import ShadowStage
    scenes = [tbuffer.load_scene("shadow_box", width=96, height=64),
              tbuffer.load_scene("shadow_sphere", width=96, height=64)]
    diagonal = tbuffer.load_scene("shadow_sphere", width=96, height=64)
    light = diagonal.lights[0]
    sphere = next(o for o in diagonal.objects if o.shape == "sphere")
    # the lamp on a cube diagonal from the sphere: its shadow crosses three faces' borders
    light.position = np.asarray(sphere.params["center"], float) + np.array([2.0, 2.0, 2.0])
    scenes.append(diagonal)
    full = tbuffer.Renderer()
    full.shadows = ShadowStage(full, pretest=False)
    for scene in scenes:
        a, b = renderer.render(scene), full.render(scene)
        assert a.info["shadow_exact"]["exact_pairs"] == b.info["shadow_exact"]["exact_pairs"] > 0
        np.testing.assert_array_equal(a.rgb, b.rgb)


def test_skipping_the_occupancy_pass_changes_no_image(renderer):
    """Without the occupancy pass (every tile's bit set; the default where the exact lists'
    triangles are few) the lists hold more entries (tiles no receiver reads) and the tiles
    the receivers read the same triangles: the images are those of the pass, bit for bit."""
    from tbuffer.pipeline.shadows import ShadowStage
    plan = lambda n: [(0, 1, np.arange(n), (0.0, 1.0, 12, 1.0), 0)]     # noqa: E731
    assert renderer.shadows._skip_occupancy(plan(12))           # a moving box: skipped
    assert not renderer.shadows._skip_occupancy(plan(2000))
    with_pass, without = tbuffer.Renderer(), tbuffer.Renderer()
    with_pass.shadows = ShadowStage(with_pass, max_unoccupied_entries=0)
    without.shadows = ShadowStage(without, max_unoccupied_entries=1 << 40)
    for name in ("shadow_box", "shadow_sphere"):
        scene = tbuffer.load_scene(name, width=96, height=64)
        for time in (scene.camera.time, scene.camera.time + 1.5):
            sc = scene.copy()
            sc.camera.time = time
            a, b = without.render(sc), with_pass.render(sc)
            assert a.info["shadow_exact"]["exact_pairs"] > b.info["shadow_exact"]["exact_pairs"] > 0
            for ch in ("rgb", "t", "z", "prim_id", "obj_id"):
                np.testing.assert_array_equal(getattr(a, ch), getattr(b, ch))


def test_worldlines_rebase_when_the_window_drifts(renderer):
    """_Worldlines keeps its float32 positions near the window's times: a small step keeps
    the reference time, a long one uploads positions at the new time (computed in float64)."""
    import pyopencl as cl
    from types import SimpleNamespace

    from tbuffer.pipeline.shadows import _Worldlines
    tri = np.array([[[1.0, 0, 2], [2, 0, 2], [1, 1, 2]]])
    va = np.zeros((1, 3, 3))
    va[:, :, 0] = 0.6
    geometry = SimpleNamespace(closed=np.array([True]), obj_index=np.array([0]),
                               opacity=np.array([1.0]))
    lines = _Worldlines(renderer, 98, tri, np.zeros((1, 3)), va, np.arange(1), geometry)
    lines.rebase(renderer.queue, 0.0)
    assert lines.t_ref == 0.0
    lines.rebase(renderer.queue, 0.01)                  # 0.006 units: kept
    assert lines.t_ref == 0.0
    lines.rebase(renderer.queue, 1000.0)                # 600 units: re-referenced
    assert lines.t_ref == 1000.0
    x0 = np.empty((3, 4), np.float32)
    cl.enqueue_copy(renderer.queue, x0, lines.x0)
    np.testing.assert_array_equal(x0[:, :3], (tri[0] + 1000.0 * va[0]).astype(np.float32))
    assert np.all(x0[:, 3] == 1000.0)


def test_a_planar_static_occluder_set_still_shadows_the_far_side(renderer, tracer, tmp_path):
    """With every static occluder in one plane (a quad at rest with the lamp), receivers on
    the light's side skip the static map (a plane cannot block a photon between two points
    on one side of it); a receiver behind the quad is still in its shadow, as in the ray
    tracer. The spheres drift slowly in a frame of their own, so the static set is the quad."""
    from tbuffer.pipeline.shadows import common_plane
    scene = scene_from_toml("""
[camera]
position = [0.0, 1.0, 6.0]
look_at = [0.0, 0.0, 0.0]
fov = 60.0
width = 96
height = 72
[render]
shading = "lambert"
ambient = 0.05
shadows = true
[[frames]]
name = "drift"
beta = [0.001, 0.0, 0.0]
[[objects]]
shape = "plane"
center = [0.0, 0.0, 0.0]
size = [3.0, 3.0]
normal = [0.0, 1.0, 0.0]
[[objects]]
shape = "sphere"
frame = "drift"
center = [0.0, -1.2, 0.0]
radius = 0.5
[[objects]]
shape = "sphere"
frame = "drift"
center = [2.6, 1.0, 0.0]
radius = 0.5
[[lights]]
position = [0.0, 4.0, 0.0]
intensity = [40.0, 40.0, 40.0]
""", tmp_path)
    geometry = renderer.prepare(scene)
    static = geometry.frame_index == scene.frame_index("camera")
    plane = common_plane(geometry, static)                                # the quad alone
    assert plane is not None and abs(abs(plane[0][1]) - 1.0) < 1e-6
    assert common_plane(geometry, geometry.obj_index >= 0) is None       # spheres too
    img, ref = renderer.render(scene), tracer.render(scene)
    below = img.obj_id == 1
    assert below.sum() > 50
    # the sphere under the quad gets no direct light: ambient only, in both renderers
    assert img.rgb[below].max() <= 0.05 + 1e-4 and ref.rgb[ref.obj_id == 1].max() <= 0.05 + 1e-4
    covered = (img.obj_id != 0xFFFFFFFF) | (ref.obj_id != 0xFFFFFFFF)
    off = np.abs(img.rgb - ref.rgb).max(-1) > 0.05 * np.maximum(np.abs(ref.rgb).max(-1), 1e-6)
    assert (off & covered).sum() <= 0.005 * covered.sum()
    lit_above = img.obj_id == 2
    assert img.rgb[lit_above].max() > 0.3                 # the side sphere is lit


PLAIN_RUNS = """
[camera]
position = [0.0, 4.0, 10.0]
look_at = [0.0, 0.5, 0.0]
fov = 55.0
width = 160
height = 120
time = {time}
[render]
shading = "lambert"
ambient = 0.1
shadows = true
[[frames]]
name = "cube"
beta = [0.8, 0.0, 0.0]
[[objects]]
shape = "plane"
size = [24.0, 16.0]
divisions = 4
[[objects]]
shape = "sphere"
center = [0.0, 1.0, 0.0]
radius = 1.0
[[objects]]
shape = "box"
frame = "cube"
center = [-8.0, 1.0, -2.5]
size = [1.5, 1.5, 1.5]
[[lights]]
position = [2.0, 8.0, 3.0]
intensity = [80.0, 80.0, 80.0]
[[lights]]
position = [-3.0, 5.0, 4.0]
intensity = [30.0, 30.0, 30.0]
"""


@pytest.fixture(scope="module")
def per_pixel_renderer(renderer):
    """A renderer whose resolve kernel is shade_hit's per-pixel path (TB_NO_PLAIN_RUNS=1),
    built once for the cases below."""
    import tbuffer
    reference = tbuffer.Renderer(context=renderer.context)
    key = (False, 0, False)
    reference.resolve.variants[key] = reference.programs.kernel("resolve.cl", "resolve_shade",
                                                                TB_NO_PLAIN_RUNS=1)
    return reference


@pytest.mark.parametrize("time", [12.0, 14.0, 15.5])
def test_plain_runs_shade_shadowed_lights_bit_for_bit_as_shade_hit(renderer, per_pixel_renderer,
                                                                   tmp_path, time):
    """resolve.cl's plain runs with shadowed lights (static map, plane test and exact lists
    on vectorised loops) give the very bits of shade_hit's per-pixel path (built with
    TB_NO_PLAIN_RUNS=1), a moving cube's exact shadow and a sphere's static one on the floor."""
    scene = scene_from_toml(PLAIN_RUNS.format(time=time), tmp_path)
    img = renderer.render(scene)
    assert img.info["shadow_exact"]["exact_pairs"] > 0
    ref = per_pixel_renderer.render(scene)
    for channel in ("rgb", "t", "z", "prim_id", "obj_id"):
        assert np.array_equal(getattr(img, channel), getattr(ref, channel)), channel
    assert np.array_equal(img.extra["D"], ref.extra["D"])
    # the shadows are there: lit floor pixels darker with shadows than without
    scene.render.shadows = False
    off = renderer.render(scene)
    floor = img.obj_id == 0
    assert (img.rgb[floor].sum(-1) < off.rgb[floor].sum(-1) - 1e-3).sum() > 100
