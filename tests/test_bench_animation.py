"""The bench times animation frames through the prepared flow (measure.animation): the
scene prepared once, then one render_frame per new imaging time, with the images that
render(scene) gives at those times."""
from __future__ import annotations

import numpy as np

from tbuffer.scene import load_scene
from tbuffer.tools.bench.measure import ANIMATION_STEP, animation, measure_case


def _channels(img):
    return (img.rgb, img.t, img.z, img.prim_id, img.obj_id, img.extra["D"])


def test_animation_frames_equal_render_of_the_scene(renderer):
    scene = load_scene("spheres", width=24, height=18)
    prepares = []
    plain = renderer.scenes.prepare

    def counting(s, *a, **kw):
        prepares.append(s)
        return plain(s, *a, **kw)
    renderer.scenes.prepare = counting
    try:
        frame = animation(renderer)
        t0 = scene.camera.time
        images = []
        for i in range(3):
            scene.camera.time = t0 + 0.25 * i
            images.append(frame(scene))
        assert len(prepares) == 1                      # prepared once, not per frame
        other = scene.copy()                           # a new scene: prepared again
        frame(other)
        assert len(prepares) == 2
    finally:
        renderer.scenes.prepare = plain
    for i, img in enumerate(images):
        scene.camera.time = t0 + 0.25 * i
        for a, b in zip(_channels(img), _channels(renderer.render(scene))):
            assert np.array_equal(a, b)
    scene.camera.time = t0
    assert not np.array_equal(images[0].t, images[2].t)   # the frames did move


def test_measure_case_with_animation_times_new_imaging_times(renderer):
    scene = load_scene("spheres", width=16, height=12)
    t0 = scene.camera.time
    seen = []
    frame = animation(renderer)

    def recording(s):
        img = frame(s)
        seen.append(img.info["imaging_times"][-1])
        return img
    case = measure_case(recording, scene, "tbuffer", repeats=3, warmup=1)
    assert case["status"] == "ok" and len(case["frame_seconds"]) == 3
    assert np.allclose(np.diff(seen), ANIMATION_STEP) and scene.camera.time == t0
    assert case["seconds"]["host"] is not None
