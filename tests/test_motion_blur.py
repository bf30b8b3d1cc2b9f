"""Stochastic T-Buffer motion blur: stratified imaging times over the shutter."""
import numpy as np

import tbuffer
from tbuffer.camera import imaging_times

from conftest import scene_from_toml
from oracle import brute_force

BOX = """
c = 2.0
[camera]
fov = 40.0
width = 64
height = 48
time = 4.0
shutter = {shutter}
samples = {samples}
seed = 7
[render]
shading = "flat"
[[frames]]
name = "ship"
beta = [0.9, 0.0, 0.0]
[[objects]]
shape = "box"
frame = "ship"
center = [0.0, 0.0, -8.0]
size = [1.0, 1.5, 1.0]
color = [1.0, 1.0, 1.0]
"""


def test_imaging_times_are_stratified_and_seeded(tmp_path):
    cam = scene_from_toml(BOX.format(shutter=0.5, samples=8), tmp_path).camera
    t = imaging_times(cam)
    assert len(t) == 8 and np.all(np.diff(t) > 0)
    strata = np.floor((t - (cam.time - cam.shutter)) / (cam.shutter / 8))
    np.testing.assert_array_equal(strata, np.arange(8))
    np.testing.assert_array_equal(t, imaging_times(cam))
    cam.seed = 8
    assert not np.array_equal(t, imaging_times(cam))
    cam.shutter = 0.0
    np.testing.assert_array_equal(imaging_times(cam), [cam.time])


def test_blur_streak_is_the_time_average_of_exact_masks(renderer, tmp_path, save_on_failure):
    scene = scene_from_toml(BOX.format(shutter=0.6, samples=6), tmp_path)
    img = renderer.render(scene)
    save_on_failure(("blur", img))
    expected = np.zeros(img.rgb.shape[:2])
    for t in imaging_times(scene.camera):
        one = scene.copy()
        one.camera.time, one.camera.shutter = float(t), 0.0
        _, tri, _ = brute_force(one)
        expected += tri >= 0
    expected /= scene.camera.samples
    # a streak: many partially covered pixels, and the average of the exact masks
    assert ((expected > 0) & (expected < 1)).sum() > 50
    close = np.abs(img.rgb[..., 0] - expected) < 1e-6
    assert close.mean() > 0.995
    # T, Z, ID, OBJ are those of the latest imaging time
    last = scene.copy()
    last.camera.time, last.camera.shutter = float(imaging_times(scene.camera)[-1]), 0.0
    np.testing.assert_array_equal(renderer.render(last).prim_id, img.prim_id)


def test_no_shutter_is_bit_identical_to_one_sample(renderer, tmp_path):
    a = renderer.render(scene_from_toml(BOX.format(shutter=0.0, samples=5), tmp_path))
    b = renderer.render(scene_from_toml(BOX.format(shutter=0.0, samples=1), tmp_path))
    np.testing.assert_array_equal(a.rgb, b.rgb)
    np.testing.assert_array_equal(a.t, b.t)


def test_paper_motion_blur_scene_is_built_in(renderer):
    scene = tbuffer.load_scene("bars_blur", width=96, height=96)
    assert scene.camera.shutter == 0.05 and scene.camera.samples > 1
    img = renderer.render(scene)
    assert img.covered.any() and img.info["samples"] == scene.camera.samples
