"""The camera-inside check tests every closed object's box in one numpy expression
(checks.closed_boxes): it must give the answer (and the message) of the per-object loop it
replaced, on random scenes with the camera inside, outside and on the boundary of boxes and
objects, in several moving frames and over a shutter's imaging times."""
from __future__ import annotations

import numpy as np
import pytest

import tbuffer
from tbuffer.camera import exposure_times
from tbuffer.checks import (_closed_objects, check_camera_outside, closed_boxes,
                            points_inside_closed)
from tbuffer.geometry import build_geometry
from tbuffer.relativity import object_from_camera
from tbuffer.scene import parse_scene


def loop_reference(scene, geometry, times):
    """The per-object loop the vectorised check replaced (its answer only): the index of
    the first closed object (ascending) holding a camera event, or None."""
    cam = scene.camera
    for i, (sel, bounds) in sorted(_closed_objects(geometry).items()):
        fr = scene.frames[scene.frame_index(scene.objects[i].frame)]
        x_object, _ = object_from_camera(np.broadcast_to(cam.position, (len(times), 3)),
                                         times, fr.beta, scene.c, fr.origin, fr.origin_time)
        lo, hi = bounds
        if not np.any(np.all((x_object > lo) & (x_object < hi), axis=1)):
            continue
        if points_inside_closed(x_object, geometry.v0[sel], geometry.v1[sel],
                                geometry.v2[sel], bounds).any():
            return i
    return None


def random_scene(rng, n_objects=12, shutter=0.0):
    frames = [{"name": "a", "beta": [0.0, 0.0, 0.0]},
              {"name": "b", "beta": [float(rng.uniform(-0.8, 0.8)), 0.0, 0.0]},
              {"name": "c", "beta": [0.0, float(rng.uniform(-0.6, 0.6)), 0.3],
               "origin": [0.5, 0.0, 0.0], "origin_time": 0.25}]
    objects = []
    for k in range(n_objects):
        kind = ["sphere", "box", "plane"][k % 3]
        centre = rng.uniform(-3, 3, 3).round(2).tolist()
        o = {"shape": kind, "frame": "abc"[int(rng.integers(3))], "center": centre}
        if kind == "sphere":
            o.update(radius=float(rng.uniform(0.3, 1.5)), subdivisions=1)
        elif kind == "box":
            o.update(size=rng.uniform(0.5, 2.5, 3).round(2).tolist())
        else:
            o.update(size=[2.0, 2.0])
        objects.append(o)
    data = {"camera": {"position": rng.uniform(-3, 3, 3).round(2).tolist(),
                       "look_at": [0.0, 0.0, -10.0], "width": 8, "height": 8,
                       "time": float(rng.uniform(-1, 1)), "shutter": shutter,
                       "samples": 3 if shutter else 1},
            "frames": frames, "objects": objects}
    return parse_scene(data, source="random scene")


def answer(scene, geometry, times):
    try:
        check_camera_outside(scene, geometry, times, float(times[-1]))
    except tbuffer.SceneError as e:
        return str(e)
    return None


def random_cases(seed, shutter, n=25):
    """n random scenes, each with its geometry and the exposure's imaging times."""
    rng = np.random.default_rng(seed)
    for _ in range(n):
        scene = random_scene(rng, shutter=shutter)
        cam = scene.camera
        yield scene, build_geometry(scene), exposure_times(cam.time, cam.shutter, cam.samples,
                                                           cam.seed)


@pytest.mark.parametrize("shutter", [0.0, 0.4])
def test_vectorised_check_equals_the_loop_on_random_scenes(shutter):
    inside_seen = outside_seen = 0
    for scene, geometry, times in random_cases(27, shutter):
        expected = loop_reference(scene, geometry, times)
        got = answer(scene, geometry, times)
        if expected is None:
            outside_seen += 1
            assert got is None
        else:
            inside_seen += 1
            assert got is not None and f"inside object {expected} " in got
        assert answer(scene, geometry, times) == got       # the memo keeps the answer
    assert inside_seen and outside_seen


def _box_scene(position, beta=0.0):
    return parse_scene({"camera": {"position": list(position), "look_at": [0.0, 0.0, -10.0],
                                   "width": 8, "height": 8},
                        "frames": [{"name": "m", "beta": [beta, 0.0, 0.0]}],
                        "objects": [{"shape": "box", "center": [5.0, 5.0, 5.0],
                                     "size": [1.0, 1.0, 1.0]},
                                    {"shape": "box", "frame": "m", "center": [0.0, 0.0, 0.0],
                                     "size": [2.0, 2.0, 2.0]}]}, source="boxes")


@pytest.mark.parametrize("position, inside", [
    ((0.0, 0.0, 0.0), 1), ((5.0, 5.0, 5.0), 0), ((5.3, 4.8, 5.1), 0),
    ((3.0, 0.0, 0.0), None), ((1.0, 0.0, 0.0), None),          # on the face: not inside
    ((0.999, 0.999, -0.999), 1), ((5.5, 5.0, 5.0), None), ((1.0001, 0.0, 0.0), None)])
def test_camera_inside_outside_and_on_the_boundary(position, inside):
    scene = _box_scene(position)
    geometry = build_geometry(scene)
    times = np.array([scene.camera.time])
    assert loop_reference(scene, geometry, times) == inside
    got = answer(scene, geometry, times)
    assert (got is None) if inside is None else (f"inside object {inside} " in got)


def test_moving_frame_carries_the_box_past_the_camera():
    """The box of frame m (0.6c along x) holds the camera at t = 0 only: the check uses the
    camera event in each object's own rest frame."""
    scene = _box_scene((0.0, 0.0, 0.0), beta=0.6)
    geometry = build_geometry(scene)
    assert "inside object 1 " in answer(scene, geometry, np.array([0.0]))
    assert answer(scene, geometry, np.array([5.0])) is None
    assert loop_reference(scene, geometry, np.array([5.0])) is None


def test_closed_boxes_stack_each_closed_objects_box_and_frame():
    rng = np.random.default_rng(3)
    scene = random_scene(rng)
    geometry = build_geometry(scene)
    boxes = closed_boxes(geometry)
    closed = _closed_objects(geometry)
    assert boxes.objects.tolist() == sorted(closed)
    for k, i in enumerate(boxes.objects.tolist()):
        assert boxes.frame[k] == scene.frame_index(scene.objects[i].frame)
        np.testing.assert_array_equal(boxes.lo[k], closed[i][1][0])
        np.testing.assert_array_equal(boxes.hi[k], closed[i][1][1])
    assert all(scene.objects[i].shape != "plane" for i in closed)   # planes are open
    assert closed_boxes(geometry) is boxes                           # kept on the geometry


@pytest.mark.parametrize("shutter", [0.0, 0.4])
def test_the_renderers_frame_events_give_the_checks_answers(shutter):
    """The T-Buffer hands the check the camera events it transformed for its FrameView rows
    (frame_setup.frame_events, one imaging time at a time): the same verdicts and messages
    as the check's own transforms, inside and outside, over a shutter's times."""
    from tbuffer.pipeline.frame_setup import frame_events
    inside_seen = outside_seen = 0
    for scene, geometry, times in random_cases(2027, shutter):
        cam = scene.camera
        betas = [f.beta for f in scene.frames]
        origins = [(f.origin, f.origin_time) for f in scene.frames]
        events = np.stack([frame_events(betas, cam.position, float(t), scene.c, origins)
                           for t in times], axis=1)[:, :, :3]
        expected = answer(scene, geometry, times)
        try:
            check_camera_outside(scene, geometry, times, float(times[-1]), events)
            got = None
        except tbuffer.SceneError as e:
            got = str(e)
        assert got == expected
        inside_seen += got is not None
        outside_seen += got is None
    assert inside_seen and outside_seen
