"""The 8-bit preview that the T-Buffer's resolve writes with a frame (cl/tb_preview.h,
tbuffer/pipeline/preview.py) for PNG outputs: preview_rgb8's bytes, bit for bit."""
from __future__ import annotations

import numpy as np
import pytest

import tbuffer
from tbuffer.image import preview_key, preview_rgb8, preview_table
from tbuffer.pipeline.preview import PreviewTables
from tbuffer.tools.batch import device_preview


def _floats() -> np.ndarray:
    """Floats over every decade a frame's RGB can hold, the special values, and for
    exposure 0 every float where the 8-bit value steps up and the float just below it."""
    rng = np.random.default_rng(11)
    x = rng.standard_normal(3 * 4096) * np.exp(rng.uniform(-30, 8, 3 * 4096))
    special = [np.nan, -np.nan, np.inf, -np.inf, -0.0, 0.0, 1e-45, -1e-45, 1.17e-38,
               3.4e38, -3.4e38, 1.0, 0.5, 0.0031308]
    _, step = preview_table(0.0, "clip")
    steps = step[np.isfinite(step)]
    edges = np.concatenate([steps, np.nextafter(steps, np.float32(0))])
    out = np.concatenate([x, special, edges]).astype(np.float32)
    return np.concatenate([out, np.zeros(-len(out) % 3, np.float32)])


@pytest.mark.parametrize("exposure", [0.0, -1.3, 2.7, 12.0])
def test_device_preview_of_any_floats_is_preview_rgb8(renderer, exposure):
    """cl/tb_preview.h's store_preview_run, as resolve calls it, through cl/preview_check.cl:
    runs of 16 pixels, the last one short."""
    import pyopencl as cl
    from tbuffer.pipeline.kernel_args import ordered_args
    rgb = _floats()
    pixels = rgb.size // 3
    q, b = renderer.queue, renderer.buffers
    table, arange = PreviewTables().arguments(q, b, preview_key(exposure, "clip"),
                                              preview_table(exposure, "clip"))
    out_buf = b.get("test_preview_out", rgb.size)
    kernel = renderer.programs.kernel("preview_check.cl", "preview_check")
    kernel(q, (-(-pixels // 16),), None, *ordered_args(
        "preview_check.cl", "preview_check", rgb=b.upload(q, "test_preview_rgb", rgb),
        preview_table=table, preview_range=arange, preview_out=out_buf,
        pixels=np.int32(pixels)))
    got = np.empty(rgb.size, np.uint8)
    cl.enqueue_copy(q, got, out_buf)
    q.finish()
    assert pixels % 16 != 0
    np.testing.assert_array_equal(got, preview_rgb8(rgb.reshape(-1, 1, 3), exposure).ravel())


@pytest.mark.parametrize("name", ["teapot", "doppler_lamps", "shadow_box"])
def test_rendered_frame_carries_the_device_preview(renderer, name):
    scene = tbuffer.load_scene(name, width=96, height=64)
    for exposure in (0.0, 1.5, -2.0):
        img = renderer.render(scene, preview=(exposure, "clip"))
        made = img.previews[(exposure, "clip")]
        np.testing.assert_array_equal(made, preview_rgb8(img.rgb, exposure))
        assert img.preview(exposure, "clip") is made        # what save() writes
        plain = renderer.render(scene)                     # no preview asked: none made
        assert plain.previews == {}
        np.testing.assert_array_equal(plain.preview(exposure), made)


def test_recycled_blocks_carry_each_frames_own_preview(renderer):
    """Background runs store their preview only where the recycled output block's differs
    (resolve.py keeps a few blocks): frames at new times, one setting then another, and a
    frame without a preview between, each hold their own."""
    scene = tbuffer.load_scene("bars", width=96, height=64)
    for i, exposure in enumerate([0.0] * 6 + [2.0] * 3 + [None] + [0.0] * 3):
        scene.camera.time = 10.0 + 0.25 * i
        if exposure is None:
            renderer.render(scene)
            continue
        img = renderer.render(scene, preview=(exposure, "clip"))
        np.testing.assert_array_equal(img.previews[(exposure, "clip")],
                                      preview_rgb8(img.rgb, exposure), err_msg=str(i))


def test_settings_without_a_table_or_several_passes_make_it_on_the_host(renderer):
    """Settings whose 8-bit values depend on the image ("auto"), other tone maps, and frames
    of several passes (a shutter, spp > 1) get no device preview; Image.preview makes the
    same bytes from RGB."""
    scene = tbuffer.load_scene("doppler_lamps", width=64, height=48)
    for settings in (("auto", "clip"), (0.0, "reinhard"), ("auto", "reinhard")):
        img = renderer.render(scene, preview=settings)
        assert img.previews == {}
        np.testing.assert_array_equal(img.preview(*settings), preview_rgb8(img.rgb, *settings))
    for name in ("bars_blur", "textured"):                 # shutter samples; spp 4
        img = renderer.render(tbuffer.load_scene(name, width=64, height=48),
                              preview=(0.0, "clip"))
        assert img.previews == {}
        np.testing.assert_array_equal(img.preview(0.0), preview_rgb8(img.rgb, 0.0))


def test_batch_asks_the_tbuffer_device_for_png_previews_only():
    task = {"renderer": "tbuffer", "output": "out/f_1.PNG", "exposure": 0.5, "tonemap": "clip"}
    assert device_preview(task) == (0.5, "clip")
    assert device_preview(task | {"output": "out/f_1.exr"}) is None
    assert device_preview(task | {"renderer": "raytrace"}) is None
    assert device_preview(task | {"renderer": "opengl"}) is None


def test_compact_table_refuses_tables_it_cannot_hold():
    from tbuffer.pipeline.preview import packed_table
    start, step = preview_table(0.0, "clip")
    table, first, last = packed_table(start, step)
    assert 1000 < len(table) < 2000 and table[0] == table[-1] - (255 << 17)
    for bucket in (0x7F90, 0x7F00):        # a NaN's bucket not 0; a bright one not 255
        bad = start.copy()
        bad[bucket] = 3
        with pytest.raises(ValueError, match="cannot hold"):
            packed_table(bad, step)


def test_pngs_whose_preview_the_device_makes_are_written_by_the_workers_themselves():
    """Their writes are short: no writer threads by default (an EXR's or the tracer's PNG
    keep one per core a worker has); --writers still wins."""
    from tbuffer.tools.batch import _cores, _local_pool
    share = max(1, _cores() // min(2, _cores()))
    pool = lambda renderer, output, writers=None: _local_pool(    # noqa: E731
        2, 10, renderer, None, None, writers, output)[0].writers
    assert pool("tbuffer", "f/{index}.png") == 0
    assert pool("tbuffer", "f/{index}.exr") == share
    assert pool("raytrace", "f/{index}.png") == share
    assert pool("tbuffer", "f/{index}.png", writers=2) == 2


def test_the_other_renderers_take_the_preview_argument_and_make_it_on_the_host(tmp_path):
    """The interface of Renderer.render: the tracer (and the OpenGL back end) accept
    preview=...; their Image.preview is preview_rgb8's, made from RGB."""
    from raytrace_ref import RayTracer
    scene = tbuffer.load_scene("teapot", width=48, height=32)
    img = RayTracer().render(scene, preview=(0.5, "clip"))
    assert img.previews == {}
    np.testing.assert_array_equal(img.preview(0.5), preview_rgb8(img.rgb, 0.5))
