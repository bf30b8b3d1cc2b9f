"""The per-frame setup records come from templates packed once per prepared scene
(frame_setup.view_template / view_at, frames_template / pack_frames(template=)): the bytes
must be those of the records packed from scratch, member by member, at any imaging time."""
from __future__ import annotations

import numpy as np
import pytest

from tbuffer.pipeline.frame_setup import (frames_template, pack_frames, pack_view, view_at,
                                          view_template)
from tbuffer.pipeline.layouts import FRAME_VIEW, VIEW, records
from tbuffer.prepared import prepare
from tbuffer.relativity import object_from_camera
from tbuffer.scene import builtin_names, load_scene


def event_rows(x, t):
    """The imaging event as the float32 pair (value, residual) a record holds."""
    full = np.array([*x, t], np.float64)
    hi = full.astype(np.float32)
    return hi, (full - hi.astype(np.float64)).astype(np.float32)


@pytest.fixture(scope="module")
def prepared():
    """name -> the prepared built-in scene at 37 x 23 with a shutter of 4 imaging times,
    each prepared once for this file's two tests of every built-in scene (the lattice's
    152,000 triangles: ~0.5 CPU-seconds)."""
    kept = {}

    def of(name):
        if name not in kept:
            scene = load_scene(name, width=37, height=23)
            scene.camera.shutter, scene.camera.samples = 0.3, 4
            kept[name] = prepare(scene)
        return kept[name]
    return of


@pytest.mark.parametrize("name", builtin_names())
def test_templates_give_the_records_packed_from_scratch(name, prepared):
    p = prepared(name)
    rng = np.random.default_rng(len(name))
    view_fixed = view_template(p.basis, p.triangle_count, 16, p.c, p.ambient, p.background,
                               p.lights.count, len(p.frames), p.lambert, (0.25, 0.75))
    frames_fixed = frames_template(p.frame_beta, p.c, p.frame_origins)
    for t in [0.0, 1e-4, 12.0001, *rng.uniform(-50, 50, 5)]:
        view = view_at(view_fixed, p.basis, t)
        assert view.tobytes() == pack_view(
            p.basis, t, p.triangle_count, 16, p.c, p.ambient, p.background, p.lights.count,
            len(p.frames), p.lambert, (0.25, 0.75)).tobytes()
        hi, lo = event_rows(p.basis.position, t)
        assert view["x_from"][0].tobytes() == hi.tobytes()
        assert view["x_from_lo"][0].tobytes() == lo.tobytes()
        rest = records(VIEW)
        rest[0] = view[0]
        rest["x_from"], rest["x_from_lo"] = 0, 0
        assert rest.tobytes() == view_fixed.tobytes()         # nothing else moved

        frames = pack_frames(p.frame_beta, p.basis.position, t, p.c, origins=p.frame_origins,
                             template=frames_fixed)
        assert frames.tobytes() == pack_frames(p.frame_beta, p.basis.position, t, p.c,
                                               origins=p.frame_origins).tobytes()
        assert frames.dtype == FRAME_VIEW and len(frames) == len(p.frames)
        for f, (beta, (origin, origin_time)) in enumerate(zip(p.frame_beta, p.frame_origins)):
            x, t_object = object_from_camera(p.basis.position, t, beta, p.c, origin,
                                             origin_time)
            hi, lo = event_rows(x, t_object)
            assert frames["x_from"][f].tobytes() == hi.tobytes()
            assert frames["x_from_lo"][f].tobytes() == lo.tobytes()
    assert frames_fixed["x_from"].tobytes() == np.zeros((len(p.frames), 4), np.float32).tobytes()


def test_disabled_frames_are_marked_on_the_copy_not_the_template():
    p = prepare(load_scene("bars", width=16, height=16))
    fixed = frames_template(p.frame_beta, p.c, p.frame_origins)
    before = fixed.tobytes()
    enabled = np.zeros(len(p.frames), bool)
    out = pack_frames(p.frame_beta, p.basis.position, 1.0, p.c, enabled,
                      p.frame_origins, template=fixed)
    assert np.all(out["bhat"][:, 3] == -1.0) and fixed.tobytes() == before


def test_templates_follow_the_prepared_scene(renderer):
    """A renderer keeps its templates for one prepared scene: another prepared scene (here
    another field of view, ambient and image size) renders as a fresh renderer renders it."""
    from tbuffer.pipeline.renderer import Renderer
    a = load_scene("spheres", width=20, height=14)
    b = load_scene("spheres", width=22, height=12)
    b.camera.fov = a.camera.fov * 0.8
    b.render.ambient = 0.3
    first = renderer.render(renderer.scenes.prepare(a), a.camera.time + 0.1)
    second = renderer.render(renderer.scenes.prepare(b), b.camera.time + 0.1)
    fresh = Renderer(context=renderer.context)
    for img, scene in ((second, b), (first, a)):
        ref = fresh.render(fresh.scenes.prepare(scene), scene.camera.time + 0.1)
        for x, y in ((img.rgb, ref.rgb), (img.t, ref.t), (img.prim_id, ref.prim_id)):
            assert np.array_equal(x, y)
    assert not np.array_equal(first.rgb.shape, second.rgb.shape)


@pytest.mark.parametrize("name", builtin_names())
def test_frame_events_are_the_rows_events_and_the_range_checks_coordinates(name, prepared):
    """frame_setup.frame_events, computed once a frame by the renderer, give pack_frames the
    bytes it packs from scratch, and the range check (checks.coordinates_in_play) the
    camera's coordinates it would transform itself, over a shutter's imaging times."""
    from tbuffer.camera import exposure_times
    from tbuffer.checks import coordinates_in_play
    from tbuffer.pipeline.frame_setup import frame_events
    p = prepared(name)                      # (a shutter of 0.3, 4 imaging times)
    assert (p.shutter, p.samples) == (0.3, 4)
    times = exposure_times(p.time, p.shutter, p.samples, p.seed)
    events = [frame_events(p.frame_beta, p.basis.position, float(t), p.c, p.frame_origins)
              for t in times]
    # the renderer's form: the prepared scene's motions and camera_boost kept, the time's part
    kept = [frame_events(p.frame_motions, p.basis.position, float(t), p.c,
                         terms=p.camera_boost) for t in times]
    assert [e.tobytes() for e in kept] == [e.tobytes() for e in events]
    for t, e in zip(times, events):       # (all frames in one call: each frame's own bits)
        for (origin, origin_time), beta, row in zip(p.frame_origins, p.frame_beta, e):
            x, t_frame = object_from_camera(p.basis.position, float(t), beta, p.c, origin,
                                            origin_time)
            assert row.tobytes() == np.array([*x, t_frame]).tobytes()
    for t, e in zip(times, events):
        assert pack_frames(p.frame_beta, p.basis.position, float(t), p.c,
                           origins=p.frame_origins, events=e).tobytes() == pack_frames(
            p.frame_beta, p.basis.position, float(t), p.c, origins=p.frame_origins).tobytes()
    camera = np.abs(np.stack(events, axis=1)[:, :, :3]).max(axis=(1, 2))
    own = coordinates_in_play(p.scene, p.vertex_extents, times)
    assert own.tobytes() == coordinates_in_play(p.scene, p.vertex_extents, times,
                                                camera_extents=camera).tobytes()
    assert own.max() > 0
