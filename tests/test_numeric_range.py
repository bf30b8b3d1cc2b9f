"""The documented numeric range (docs/conventions.md, "Numeric range"; issue 29, item 2):
both renderers against the closed form of the Penrose sphere (its outline is the circle
aberration maps the rest-frame cone to) near the range's edges, for large times, large
offsets of the whole scene, and small and large c; outside, a clear error (the float32
bound, and a T beyond float32).

The closed form is computed for the scene at the origin, at time 10 and c = 1; each case is
the same scene moved in space, time or units (a frame's `origin`, `origin_time`, the
camera with it, c with the time scaled), so its image must be the same circle."""
from __future__ import annotations

import numpy as np
import pytest

from tbuffer.errors import SceneError
from tbuffer.tools import reference

from conftest import boundary_mask
from scenes import build_scene, camera, ship, sphere

SIZE, FOV, DISTANCE = 64, 60.0, 10.0
PIXEL = 2 * np.tan(np.radians(FOV) / 2) / SIZE        # a pixel's angle at the centre
BETA = [0.9, 0.0, 0.0]
# The float32 bound (docs/conventions.md): exact to a pixel while M <= 2^21 * PIXEL * D,
# M the largest coordinate magnitude in play in float32.
M_LIMIT = 2.0**21 * PIXEL * DISTANCE                    # ~3.8e5 here


def penrose(tmp_path, offset=(0.0, 0.0, 0.0), origin_time=0.0, c=1.0, frame_origin=True):
    """The sphere at rest 10 units ahead in a frame at 0.9c, seen at time 10 (in units
    of 1/c), all moved by `offset` and `origin_time`: via the frame's origin event
    (frame_origin; rest coordinates stay small) or in S coordinates (the camera frame's
    objects are at rest there: a static sphere)."""
    o = np.asarray(offset, float)
    cam = camera(o.tolist(), (o + [0, 0, -1]).tolist(), fov=FOV, width=SIZE, height=SIZE,
                 time=origin_time + DISTANCE / c)
    if frame_origin:
        frames = [ship(BETA) | {"origin": o.tolist(), "origin_time": origin_time}]
        obj = sphere([0.0, 0.0, -DISTANCE], frame="ship", subdivisions=5)
    else:
        frames, obj = [], sphere((o + [0, 0, -DISTANCE]).tolist(), subdivisions=5)
    return build_scene(tmp_path, camera=cam, render={"shading": "flat"}, frames=frames,
                       objects=[obj], c=c)


def outline_error(img, scene0, moving: bool) -> float:
    """The largest distance, in pixels, of a wrongly covered pixel centre from the closed
    form's outline (0 when every pixel is as the closed form says)."""
    cam = scene0.camera
    if moving:
        beta = np.array(BETA)
        x_from, _ = reference.boost(cam.position, cam.time, beta, scene0.c)
        to_center = np.array([0.0, 0.0, -DISTANCE]) - x_from
        dist = np.linalg.norm(to_center)
        axis_obj, half = to_center / dist, np.arcsin(1.0 / dist)
        perp = np.cross(axis_obj, [0.0, 1.0, 0.0])      # ends of a diameter in the beta plane
        b = beta / np.linalg.norm(beta)
        perp = b - (b @ axis_obj) * axis_obj
        perp /= np.linalg.norm(perp)
        ends = [np.cos(half) * axis_obj + s * np.sin(half) * perp for s in (1, -1)]
        d1, d2 = reference.camera_direction(np.array(ends), beta, scene0.c)
        axis = (d1 + d2) / np.linalg.norm(d1 + d2)
        radius = np.arccos(np.clip(axis @ d1, -1, 1))
    else:
        axis, radius = np.array([0.0, 0.0, -1.0]), np.arcsin(1.0 / DISTANCE)
    ang = np.arccos(np.clip(reference.camera_rays(cam) @ axis, -1, 1))
    wrong = img.covered != (ang < radius)
    assert img.covered.sum() > 50 and boundary_mask(img.covered).any()
    return float(np.abs(ang[wrong] - radius).max() / PIXEL) if wrong.any() else 0.0


# Tessellation (subdivision 5) puts the outline up to ~0.3 pixel inside the sphere's; the
# tests of the Penrose circle allow 1.5 pixels.
TOL = 1.5

CASES = {   # name: (penrose keywords, which renderers are exact there)
    "base": ({}, ("tbuffer", "raytrace")),
    # re-referenced in float64 (frame_setup.py): the T-Buffer stays exact at any offset
    "time 1e12 (frame origin_time)": ({"origin_time": 1e12}, ("tbuffer",)),
    "offset 1e12 (frame origin)": ({"offset": (1e12, -1e12, 1e12)}, ("tbuffer",)),
    # the ray tracer moves a frame's rest geometry by k = M o (raytrace_ref/frames.py): its
    # range ends where |k| ~ gamma (|o| + beta c origin_time) reaches M_LIMIT
    "time at the ray tracer's edge": ({"origin_time": 0.5 * M_LIMIT / 2.06}, ("raytrace",)),
    "offset at the ray tracer's edge": ({"offset": (0.25 * M_LIMIT, 0.0, 0.0)}, ("raytrace",)),
    # objects in the camera frame are in S coordinates: both within M_LIMIT only
    "S offset at the edge": ({"offset": (0.3 * M_LIMIT, 0.2 * M_LIMIT, 0.0),
                              "frame_origin": False}, ("tbuffer", "raytrace")),
    "static, time 1e30": ({"origin_time": 1e30 - DISTANCE, "frame_origin": False},
                          ("tbuffer", "raytrace")),
    # c enters as ratios: scaled units give the same image
    "c = 1e-29": ({"c": 1e-29}, ("tbuffer", "raytrace")),
    "c = 1e30": ({"c": 1e30}, ("tbuffer", "raytrace")),
}


QUICK = ("time 1e12 (frame origin_time)", "c = 1e30")


@pytest.mark.parametrize("name", [n if n in QUICK else pytest.param(n, marks=pytest.mark.slow)
                                  for n in CASES])
def test_penrose_outline_near_the_edges_of_the_range(name, tmp_path, renderer, tracer):
    kw, exact = CASES[name]
    moving = kw.get("frame_origin", True)
    scene0 = penrose(tmp_path, frame_origin=moving)
    scene = penrose(tmp_path, **kw)
    for label in exact:
        img = (renderer if label == "tbuffer" else tracer).render(scene)
        assert outline_error(img, scene0, moving) < TOL, (name, label)
        if kw.get("c"):          # T scales with 1/c, to float32 rounding of t = 10 / c
            ref = (renderer if label == "tbuffer" else tracer).render(scene0)
            both = img.covered & ref.covered
            np.testing.assert_allclose(img.t[both] * kw["c"], ref.t[both],
                                       atol=8 * 2.0**-24 * DISTANCE)


@pytest.mark.parametrize("factor", [3.0, 30.0])
def test_beyond_the_float32_bound_a_clear_error(tmp_path, renderer, tracer, factor):
    """Outside the range, where the outline would be pixels off, each renderer refuses the
    scene (one line, naming the object and the remedy): S coordinates beyond the bound in
    both; a frame origin beyond it in the ray tracer only, since the T-Buffer re-references
    the frame and stays exact there."""
    far = penrose(tmp_path, offset=(factor * M_LIMIT, 0.0, 0.0), frame_origin=False)
    for r in (renderer, tracer):
        with pytest.raises(SceneError, match=r"outside the renderers' float32 range: object 0 "
                                             r"\(sphere\) works with coordinates up to .*"
                                             r"Numeric range\)$"):
            r.render(far)
    far_frame = penrose(tmp_path, offset=(factor * M_LIMIT, 0.0, 0.0))
    with pytest.raises(SceneError, match="the T-Buffer re-references them"):
        tracer.render(far_frame)
    assert outline_error(renderer.render(far_frame), penrose(tmp_path), True) < TOL


def test_a_light_travel_time_beyond_float32_is_a_clear_error(tmp_path, renderer, tracer):
    """T = t - Z/c must fit a float32 (-inf means nothing visible): Z = 1e10 with c = 1e-30
    is refused by both renderers, naming c."""
    scene = build_scene(tmp_path, camera=camera(fov=60.0, width=16, height=16),
                        objects=[sphere([0.0, 0.0, -1e10], radius=1e9, subdivisions=3)], c=1e-30)
    for r in (renderer, tracer):
        with pytest.raises(SceneError, match=r"emission time is beyond the float32 range .*"
                                             r"/ c = 1e-30"):
            r.render(scene)


def test_an_object_collapsed_by_float32_is_a_clear_error_not_an_infinite_channel(
        tmp_path, renderer):
    """A sphere of radius 1 seen from 8.85e8 units (float32 resolves 64 there): its
    triangles collapse in the T-Buffer's float32 setup, and the covered pixel's Z and T
    came out -inf and +inf (found by the seeded fuzz run); now a SceneError naming the
    object. The ray tracer, in float64, gives the right T."""
    scene = build_scene(tmp_path, camera=camera((0.0, 0.0, 885107424.0), (0.0, 0.0, -2.0),
                                                width=1, height=3),
                        objects=[sphere([0.0, 0.0, -2.0], subdivisions=3)])
    with pytest.raises(SceneError, match=r"float32 range: object 0 \(sphere\) is seen from "
                                         r"coordinates up to 8.85e\+08, where float32 "
                                         r"resolves 64 units"):
        renderer.render(scene)


@pytest.mark.parametrize("backend", ["opencl", "opengl"])
def test_the_screened_frames_refuse_the_same_scenes(tmp_path, monkeypatch, request, backend):
    """The T-Buffer reads the channels for its range checks only where its resolve kernel
    (the OpenGL back end: its resolve pass, on desktop GL) flagged a pixel or the Z bound
    grew past the kernel's (checks.check_frame_range, screened): after frames of a scene in
    range, which skip the channels, the same renderer still refuses each scene out of
    range, with the message the full checks give; and with the kernel's Z bound already
    the scene's own (as after a frame of it), the flags of non-finite T and Z alone refuse
    the scenes that need them."""
    import tbuffer
    from tbuffer import checks
    from tbuffer.camera import imaging_times
    if backend == "opencl":
        r = tbuffer.Renderer()
    else:
        r = tbuffer.GLRenderer(context=request.getfixturevalue("gl").ctx)
    (tmp_path / "near").mkdir()
    near = penrose(tmp_path / "near")
    scans = []
    full = checks.check_covered_finite
    monkeypatch.setattr(checks, "check_covered_finite",
                        lambda *a, **k: (scans.append(1), full(*a, **k))[1])
    r.render(near)
    r.render(near)
    assert len(scans) == 1 and np.isfinite(r._range_z)      # the second frame was screened
    far = penrose(tmp_path, offset=(3.0 * M_LIMIT, 0.0, 0.0), frame_origin=False)
    with pytest.raises(SceneError, match=r"float32 range: object 0 \(sphere\) works with"):
        r.render(far)

    def primed(scene):
        """The renderer as after an accepted frame of `scene`: the kernel's Z bound its."""
        p = r.scenes.prepare(scene)
        in_play = checks.coordinates_in_play(scene, p.vertex_extents,
                                             imaging_times(scene.camera))
        bound = checks.FLOAT32_PLACEMENT * in_play.max() / checks.pixel_angle(scene.camera)
        r._range_z = np.float32(2 * bound)
        return scene
    slow = build_scene(tmp_path, "slow.toml", camera=camera(fov=60.0, width=16, height=16),
                       objects=[sphere([0.0, 0.0, -1e10], radius=1e9, subdivisions=3)], c=1e-30)
    collapsed = build_scene(tmp_path, "collapsed.toml",
                            camera=camera((0.0, 0.0, 885107424.0), (0.0, 0.0, -2.0),
                                          width=1, height=3),
                            objects=[sphere([0.0, 0.0, -2.0], subdivisions=3)])
    cases = [(slow, r"emission time is beyond the float32 range"),
             (collapsed, r"float32 range: object 0 \(sphere\) is seen from")]
    if backend == "opengl":     # (its Z is computed in double there: finite, nothing to refuse)
        cases = cases[:1]
    for scene, message in cases:
        r.render(near)
        with pytest.raises(SceneError, match=message):
            r.render(scene)
        with pytest.raises(SceneError, match=message):
            r.render(primed(scene))


def test_the_opengl_backend_refuses_the_same_scenes(tmp_path, gl):
    """The OpenGL T-Buffer runs the same per-frame range check (checks.check_frame_range)
    with the same messages: S coordinates beyond the float32 bound and a light travel time
    beyond float32 are refused; a far frame origin is re-referenced and renders exactly
    (the frame setup is the OpenCL path's)."""
    far = penrose(tmp_path, offset=(3.0 * M_LIMIT, 0.0, 0.0), frame_origin=False)
    with pytest.raises(SceneError, match=r"outside the renderers' float32 range: object 0 "
                                         r"\(sphere\) works with coordinates up to .*"
                                         r"Numeric range\)$"):
        gl.render(far)
    far_frame = penrose(tmp_path, offset=(3.0 * M_LIMIT, 0.0, 0.0))
    assert outline_error(gl.render(far_frame), penrose(tmp_path), True) < TOL
    scene = build_scene(tmp_path, camera=camera(fov=60.0, width=16, height=16),
                        objects=[sphere([0.0, 0.0, -1e10], radius=1e9, subdivisions=3)], c=1e-30)
    with pytest.raises(SceneError, match=r"emission time is beyond the float32 range .*"
                                         r"/ c = 1e-30"):
        gl.render(scene)
