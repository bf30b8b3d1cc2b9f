"""The frame's per-frame host work: kernels that set only their changed arguments
(launcher.Launcher), resolve's output blocks reused while no Image uses them, and the
images that must not change for either (issue 27, goal 3)."""
import numpy as np
import pyopencl as cl
import pytest

from tbuffer.pipeline.kernel_args import KernelArgumentError
from tbuffer.pipeline.launcher import Launcher
from tbuffer.pipeline.renderer import Renderer
from tbuffer.scene import load_scene
from tbuffer.tools.bench.scenes import table_scene

SOURCE = """
__kernel void put(__global int *out, int value, float scale, __global const int *src) {
    size_t i = get_global_id(0);
    out[i] = value + (int)(scale * (float)src[i]);
}
"""


@pytest.fixture(scope="module")
def put(renderer):
    program = cl.Program(renderer.context, SOURCE).build()
    return renderer.queue, renderer.context, program


def buffer(context, values):
    return cl.Buffer(context, cl.mem_flags.READ_WRITE | cl.mem_flags.COPY_HOST_PTR,
                     hostbuf=np.asarray(values, np.int32))


def read(queue, buf, n=4):
    out = np.zeros(n, np.int32)
    cl.enqueue_copy(queue, out, buf)
    return out


def launcher(program):
    """A Launcher of `put` and the list of the argument indices it sets (memory objects and
    scalars, which it sets through separate calls)."""
    lk = Launcher(cl.Kernel(program, "put"))
    calls, set_arg, set_scalar = [], lk._set_arg, lk._set_scalar
    lk._set_arg = lambda i, value: (calls.append(i), set_arg(i, value))
    lk._set_scalar = lambda i, value: (calls.append(i), set_scalar(i, value))
    return lk, calls


def test_launcher_sets_only_changed_arguments_and_each_change_takes_effect(put):
    queue, context, program = put
    lk, counting = launcher(program)
    a, b = buffer(context, [0] * 4), buffer(context, [0] * 4)
    src = buffer(context, [1, 2, 3, 4])
    lk(queue, (4,), None, a, np.int32(10), np.float32(1.0), src)
    assert len(counting) == 4
    assert read(queue, a).tolist() == [11, 12, 13, 14]
    lk(queue, (4,), None, a, np.int32(10), np.float32(1.0), src)       # nothing changed
    assert len(counting) == 4
    lk(queue, (4,), None, b, np.int32(10), np.float32(2.0), src)       # buffer and scale
    assert len(counting) == 6
    assert read(queue, b).tolist() == [12, 14, 16, 18]
    assert read(queue, a).tolist() == [11, 12, 13, 14]                 # a left alone
    lk(queue, (4,), None, b, np.int32(-5), np.float32(2.0), src)       # the int alone
    assert len(counting) == 7
    assert read(queue, b).tolist() == [-3, -1, 1, 3]
    # a scalar of another type with the same value is set again (its bytes differ)
    lk(queue, (4,), None, b, np.int32(-5), np.float32(np.nan), src)
    lk(queue, (4,), None, b, np.int32(-5), np.float32(np.nan), src)    # NaN: same bytes
    assert len(counting) == 8
    lk(queue, (4,), None, b, np.int32(-5), np.float32(0.0), src)
    assert read(queue, b).tolist() == [-5] * 4


def test_launcher_with_a_freed_buffer_replaced_writes_the_new_one(put):
    """A buffer freed and a new one made (the runtime may hand out the same handle): the
    launch writes the new buffer."""
    queue, context, program = put
    lk, _ = launcher(program)
    src = buffer(context, [1, 1, 1, 1])
    for k in range(5):
        out = buffer(context, [0] * 4)
        lk(queue, (4,), None, out, np.int32(k), np.float32(1.0), src)
        assert read(queue, out).tolist() == [k + 1] * 4
        del out


def test_launcher_holds_its_arguments_so_no_sub_buffer_takes_a_freed_handle(put):
    """A buffer set, dropped by its caller, and a sub-buffer made next: were the handle
    freed, the sub-buffer could take it, the argument would be left unset, and PoCL (which
    resolves a sub-buffer to its parent when the argument is set) failed its assertion
    `buf->parent == NULL` at launch, aborting the process."""
    queue, context, program = put
    lk, _ = launcher(program)
    src = buffer(context, [1, 1, 1, 1])
    align = max(queue.device.mem_base_addr_align // 8, 16)
    parent = buffer(context, [0] * (2 * align))
    for k in range(40):
        out = buffer(context, [0] * 4)
        handle = out.int_ptr
        lk(queue, (4,), None, out, np.int32(k), np.float32(1.0), src)
        queue.finish()                                # (PoCL frees at once when idle)
        del out
        sub = parent.get_sub_region(align, 16)        # the next cl_mem made
        assert sub.int_ptr != handle                  # the first buffer is still held
        lk(queue, (4,), None, sub, np.int32(k), np.float32(2.0), src)
        assert read(queue, sub).tolist() == [k + 2] * 4


def test_launcher_refuses_a_wrong_argument_count(renderer, put):
    queue, context, program = put
    lk = Launcher(cl.Kernel(program, "put"))
    with pytest.raises(KernelArgumentError, match="3 arguments given, the kernel takes 4"):
        lk(queue, (4,), None, buffer(context, [0] * 4), np.int32(1), np.float32(1.0))
    # the renderer's kernels are Launchers
    assert isinstance(renderer.resolve.kernel, Launcher)


def channels(img):
    return {"rgb": img.rgb, "t": img.t, "z": img.z, "prim_id": img.prim_id,
            "obj_id": img.obj_id, **img.extra}


def copies(img):
    return {k: np.array(v) for k, v in channels(img).items()}


def same(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(
        a[k].dtype == b[k].dtype and a[k].tobytes() == b[k].tobytes() for k in a)


def test_an_image_is_never_overwritten_by_later_frames(renderer):
    scene = table_scene("teapot", 0.9, 64, False)
    p = renderer.scenes.prepare(scene)
    first = renderer.render_frame(p, p.time)
    kept = copies(first)
    part = first.t[10:20]                  # a view of the user's own onto the plane
    part_kept = part.copy()
    later = [renderer.render_frame(p, p.time + 0.5 * k) for k in range(1, 4)]
    assert same(copies(first), kept)
    assert not same(copies(later[0]), kept)            # the frames differ: a real test
    for img in later:
        assert not any(np.shares_memory(a, b) for a in channels(first).values()
                       for b in channels(img).values())
    del first, later
    for k in range(3):                     # only the view is left: its block stays taken
        img = renderer.render_frame(p, p.time + 0.25 * k)
        assert not np.shares_memory(part, img.t)
    assert np.array_equal(part, part_kept)


def test_dropped_images_give_their_blocks_back(renderer):
    scene = table_scene("teapot", 0.5, 48, False)
    p = renderer.scenes.prepare(scene)
    memory = set()
    for k in range(8):
        img = renderer.render_frame(p, p.time + 0.1 * k)
        memory.add(img.t.__array_interface__["data"][0])
        del img
    assert len(memory) == 1                # one block, reused every frame
    held = [renderer.render_frame(p, p.time + 0.1 * k) for k in range(3)]
    assert len({img.t.__array_interface__["data"][0] for img in held}) == 3


def test_frames_on_one_renderer_equal_a_fresh_renderers(renderer):
    """Frames at alternating times and scenes on one renderer (its kernels keep their
    arguments, its output blocks are reused) are bit-identical to a fresh renderer's."""
    scenes = [table_scene("teapot", 0.9, 64, True), load_scene("bars", width=48, height=32),
              table_scene("bars", 0.5, 64, False)]
    context = None
    for scene in scenes + scenes[:1]:
        fresh = Renderer(context=context)         # fresh kernels for each scene
        context = fresh.context
        p, q = renderer.scenes.prepare(scene), fresh.scenes.prepare(scene)
        for dt in (0.0, 0.3, 0.0):
            a = copies(renderer.render_frame(p, p.time + dt))
            b = copies(fresh.render_frame(q, q.time + dt))
            assert same(a, b), (scene.name, dt)


def test_a_dropped_image_changed_in_place_leaves_no_trace_in_later_frames(renderer):
    """Resolve compares a background run with what the recycled block holds and stores it
    only where it differs: a user's image overwritten in place (background pixels too) and
    dropped gives its block back, and the frames that reuse it are still exact."""
    scene = table_scene("teapot", 0.9, 64, False)
    p = renderer.scenes.prepare(scene)
    expected = [copies(renderer.render_frame(p, p.time + 0.1 * k)) for k in range(3)]
    for k in range(3):
        img = renderer.render_frame(p, p.time + 0.1 * k)
        assert same(copies(img), expected[k])
        covered = img.covered
        assert covered.any() and (~covered).any()          # background runs too
        for plane in channels(img).values():               # (the D plane's too)
            plane.view(np.uint8)[...] = 0x5a
        del img, plane
    for k in range(3):
        assert same(copies(renderer.render_frame(p, p.time + 0.1 * k)), expected[k])


def test_a_frames_maps_are_released_with_the_next_frames_commands(renderer):
    """The output block's and the list totals' maps outlive the frame's wait (no unmap
    command after it) and are released by the next pass, before its commands write those
    buffers: none pile up, and each frame is exact though the last one's block is mapped."""
    scene = table_scene("teapot", 0.9, 48, False)
    p = renderer.scenes.prepare(scene)
    expected = [copies(renderer.render_frame(p, p.time + 0.1 * k)) for k in range(3)]
    for k in range(6):
        img = copies(renderer.render_frame(p, p.time + 0.1 * (k % 3)))
        held = list(renderer._held_maps)
        assert len(held) == 2                          # this frame's output block and totals
        assert same(img, expected[k % 3])
    renderer.render_frame(p, p.time)
    assert not any(m is h for m in renderer._held_maps for h in held)
