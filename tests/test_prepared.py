"""The prepared scene (tbuffer/prepared.py): the model's work is done once per scene change,
and a frame at a new imaging time calls back into the model only for what depends on the
time (issue 26: "at most 4 climbs back up"). The calls are seen by a profiler, so a stage
that starts asking the model for something per frame fails here, naming the call. The three
back ends are held to it: the OpenCL T-Buffer, the ray tracer and the OpenGL T-Buffer (its
tests skip where moderngl or EGL is missing: the `gl` fixture)."""
import sys

import numpy as np
import pytest

import tbuffer
from raytrace_ref import RayTracer
from tbuffer import prepared as prepared_module
from tbuffer.prepared import SceneCache, prepare

MODEL = {f"tbuffer.{m}" for m in ("scene", "geometry", "shapes", "textures", "checks", "camera",
                                   "relativity", "spectral", "lights", "prepared")}
# What a frame may ask the model, each depending on the imaging time (prepared.py docstring)
# (checks.frame_range: check_frame_range's part that needs no pixel, which the T-Buffer
# computes while the device renders)
PER_FRAME = {"tbuffer.camera.exposure_times", "tbuffer.checks.check_camera_outside",
             "tbuffer.checks.check_frame_range", "tbuffer.checks.frame_range",
             "tbuffer.relativity.object_from_camera", "tbuffer.spectral.doppler_rgb_direct"}
CHANNELS = ("rgb", "t", "z", "prim_id", "obj_id")
BACK_ENDS = ("tbuffer.pipeline", "tbuffer.opengl", "raytrace_ref")


def model_calls(fn) -> set[str]:
    """The model functions (module.function) that back-end code (BACK_ENDS) calls directly
    while fn() runs on this thread."""
    seen = set()

    def profile(frame, event, arg):
        if event != "call" or frame.f_globals.get("__name__") not in MODEL:
            return
        caller = frame.f_back
        module = caller.f_globals.get("__name__", "") if caller else ""
        if module.startswith(BACK_ENDS):
            seen.add(f"{frame.f_globals['__name__']}.{frame.f_code.co_name}")
    sys.setprofile(profile)
    try:
        fn()
    finally:
        sys.setprofile(None)
    return seen


def scene_of(name, width=32, height=24, **render):
    scene = tbuffer.load_scene(name, width=width, height=height)
    for k, v in render.items():
        setattr(scene.render, k, v)
    return scene


# shadows with exact lists (moving occluders), Doppler with textures, spp and a shutter
CASES = [("shadow_box", {"spp": 2}), ("textured", {"doppler": True}), ("bars_blur", {}),
         ("doppler_lattice_05", {"shadows": True})]


# The OpenGL back end's cases: what it renders (no shadows, no Doppler of textures)
GL_CASES = [("spheres", {"spp": 2}), ("textured", {}), ("bars_blur", {}),
            ("doppler_lattice_05", {})]


@pytest.fixture(scope="module")
def one_thread_tracer():
    """The tracer on this thread alone (the profiler sees only its own thread)."""
    tracer = RayTracer(threads=1)
    yield tracer
    tracer.close()


@pytest.mark.parametrize("name,render", CASES, ids=[c[0] for c in CASES])
@pytest.mark.parametrize("which", ["tbuffer", "raytrace"])
def test_a_frame_asks_the_model_only_what_depends_on_the_time(which, name, render, renderer,
                                                              one_thread_tracer):
    r = renderer if which == "tbuffer" else one_thread_tracer
    p = prepare(scene_of(name, **render), doppler_tables=which == "tbuffer")
    r.render_frame(p, p.time)                          # uploads, builds the BVHs, JIT
    calls = model_calls(lambda: r.render_frame(p, p.time + 0.25))
    assert calls <= PER_FRAME, sorted(calls - PER_FRAME)
    assert len(calls) <= 5
    assert "tbuffer.camera.exposure_times" in calls    # (the profiler sees the calls)
    if which == "tbuffer":
        assert "tbuffer.relativity.object_from_camera" in calls


@pytest.mark.parametrize("name,render", GL_CASES, ids=[c[0] for c in GL_CASES])
def test_an_opengl_frame_asks_the_model_only_what_depends_on_the_time(name, render, gl):
    """The OpenGL back end reads the PreparedScene as Renderer.render_frame does: per frame
    the exposure, the camera-inside check, the numeric range and the imaging events."""
    p = prepare(scene_of(name, **render))
    gl.render_frame(p, p.time)                         # uploads, builds the programs
    calls = model_calls(lambda: gl.render_frame(p, p.time + 0.25))
    assert calls <= PER_FRAME, sorted(calls - PER_FRAME)
    assert len(calls) <= 5
    assert {"tbuffer.camera.exposure_times", "tbuffer.checks.check_camera_outside",
            "tbuffer.checks.check_frame_range",
            "tbuffer.relativity.object_from_camera"} <= calls


def renderer_of(which, request):
    """The back end `which` names, through its fixture (the OpenGL one skips without EGL)."""
    return request.getfixturevalue({"tbuffer": "renderer", "raytrace": "one_thread_tracer",
                                    "opengl": "gl"}[which])


@pytest.mark.parametrize("which", ["tbuffer", "raytrace", "opengl"])
def test_render_of_a_scene_prepares_then_renders_one_frame(which, request):
    """Renderer.render(scene) in steady state: one descent into the model (prepare), the
    per-frame calls (the upload's device-memory check is the pipeline's own)."""
    r = renderer_of(which, request)
    scene = scene_of("shadow_box", spp=2, shadows=which != "opengl")
    r.render(scene)
    later = scene.copy()
    later.camera.time += 0.25
    calls = model_calls(lambda: r.render(later))
    allowed = PER_FRAME | {"tbuffer.prepared.prepare"}
    assert calls <= allowed, sorted(calls - allowed)
    assert len(calls - {"tbuffer.prepared.prepare"}) <= 5


@pytest.mark.parametrize("which", ["tbuffer", "raytrace", "opengl"])
def test_frames_at_new_imaging_times_prepare_nothing(which, monkeypatch, request):
    """A prepared scene renders at other imaging times without the model preparing anything
    again, and each frame is the image of the scene with its camera at that time. (At 24 x 18:
    seven frames, each compared bit for bit; the ray tracer's on one thread.)"""
    r = renderer_of(which, request)
    scene = scene_of("textured", 24, 18, doppler=which != "opengl", spp=2)
    p = prepare(scene, doppler_tables=which == "tbuffer")

    def again(*args, **kwargs):
        raise AssertionError("prepared again")
    for fn in ("prepare", "build_geometry"):
        monkeypatch.setattr(prepared_module, fn, again)
    frames = {t: r.render_frame(p, t) for t in (0.0, 0.5, 1.5)}
    again_via_render = r.render(p, 1.5)                  # render(prepared, imaging_time)
    monkeypatch.undo()
    for k in CHANNELS:
        np.testing.assert_array_equal(getattr(again_via_render, k), getattr(frames[1.5], k))
    for t, img in frames.items():
        at_t = scene.copy()
        at_t.camera.time = t
        ref = r.render(at_t)
        for k in CHANNELS:
            np.testing.assert_array_equal(getattr(img, k), getattr(ref, k), err_msg=f"{t} {k}")
    assert not np.array_equal(frames[0.0].t, frames[1.5].t)     # the times were used
    with pytest.raises(TypeError, match="prepared scene"):
        r.render(scene, 1.5)                             # a Scene carries its own time


def test_the_cache_rebuilds_only_what_a_change_touches():
    """Under one SceneCache: new imaging times build nothing; a velocity change keeps the
    geometry and rebuilds the Doppler tables only when their velocity range grows; a colour
    change rebuilds both."""
    from tbuffer import prepared
    prepared._LIVE_GEOMETRY.clear()                # (a cache alone in its process)
    prepared._LIVE_TABLES.clear()
    cache = SceneCache()
    scene = scene_of("doppler_lattice_05")
    p0 = cache.prepare(scene)
    for t in (0.5, 1.0):
        s = scene.copy()
        s.camera.time = t
        assert cache.prepare(s).doppler.tables is p0.doppler.tables
    assert cache.builds == {"geometry": 1, "doppler_tables": 1}
    faster = scene.copy()
    for f in faster.frames[1:]:
        f.beta = np.asarray(f.beta) * 1.8                # 0.5c -> 0.9c
    p1 = cache.prepare(faster)
    assert cache.builds == {"geometry": 1, "doppler_tables": 2}
    assert p1.geometry is p0.geometry
    assert p1.doppler.tables.u_max > p0.doppler.tables.u_max
    np.testing.assert_allclose(p1.frame_gamma[1:], 1 / np.sqrt(1 - 0.9 ** 2))
    assert cache.prepare(scene).doppler.tables is p0.doppler.tables    # kept, not rebuilt
    red = scene.copy()
    red.objects[0].material.color = np.array([0.9, 0.1, 0.1])
    cache.prepare(red)
    assert cache.builds == {"geometry": 2, "doppler_tables": 3}


def test_caches_share_what_another_still_holds():
    """A second SceneCache takes the geometry and Doppler tables a first one holds under the
    same keys (built once a process); once no cache holds them, the process lets them go."""
    import gc
    from tbuffer import prepared
    from tbuffer.spectral import doppler_tables_key
    scene = scene_of("doppler_lattice_05")
    scene.objects[0].material.color = np.array([0.25, 0.5, 0.75])     # a key no test holds
    first, second = SceneCache(), SceneCache()
    p0 = first.prepare(scene)
    assert first.builds == {"geometry": 1, "doppler_tables": 1}
    p1 = second.prepare(scene.copy())
    assert second.builds == {"geometry": 0, "doppler_tables": 0}
    assert p1.geometry is p0.geometry and p1.doppler.tables is p0.doppler.tables
    del first, second, p0, p1
    gc.collect()
    assert prepared.geometry_key(scene) not in prepared._LIVE_GEOMETRY
    assert doppler_tables_key(scene) not in prepared._LIVE_TABLES


def test_a_velocity_change_renders_as_a_fresh_renderer_would(renderer):
    """The shared renderer, after frames of one velocity, renders another velocity (re-
    prepared: Doppler tables, frame boosts, shadow worldlines) exactly as a new Renderer."""
    scene = scene_of("doppler_lattice_05", shadows=True)
    renderer.render(scene)
    faster = scene.copy()
    for f in faster.frames[1:]:
        f.beta = np.asarray(f.beta) * 1.8
    img = renderer.render(faster)
    fresh = tbuffer.Renderer().render(faster)
    for k in CHANNELS:
        np.testing.assert_array_equal(getattr(img, k), getattr(fresh, k), err_msg=k)
    np.testing.assert_array_equal(img.extra["D"], fresh.extra["D"])


@pytest.mark.parametrize("which", ["tbuffer", "raytrace", "opengl"])
def test_a_camera_inside_an_object_at_a_frames_time_is_refused(which, request, tmp_path):
    """The one check that depends on the imaging time runs per frame: a sphere at rest in a
    frame at 0.5c along z, its centre 10 units ahead at t = 0 (8.66 in S), reaches the camera
    at t = 17.3 and has passed it by t = 40."""
    from scenes import build_scene, camera, ship, sphere
    scene = build_scene(tmp_path, camera=camera(width=16, height=12), frames=[ship((0, 0, 0.5))],
                        objects=[sphere([0.0, 0.0, -10.0], frame="ship", subdivisions=3)])
    r = renderer_of(which, request)
    p = prepare(scene, doppler_tables=which != "raytrace")
    r.render_frame(p, 0.0)
    with pytest.raises(tbuffer.SceneError, match=r"inside object 0 .* imaging time 17\.3"):
        r.render_frame(p, 17.3)
    r.render_frame(p, 40.0)
