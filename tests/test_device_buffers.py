"""Device buffers (tbuffer/pipeline/device_buffers.py): on a CPU device the large ones lie in
huge-page host memory that the kernels use in place, and a buffer a larger one replaced
outlives the commands already enqueued on it."""
import gc
import weakref

import numpy as np
import pyopencl as cl
import pytest

from tbuffer.pipeline.device_buffers import HUGE_PAGE, DeviceBuffers, huge_page_block

SOURCE = """
__kernel void count(__global uint *out) { size_t i = get_global_id(0); out[i] = 3u * (uint)i + 1u; }
"""


def test_huge_page_blocks_are_aligned_zeroed_and_writeable():
    for nbytes in (HUGE_PAGE, 3 * HUGE_PAGE + 12345):
        block = huge_page_block(nbytes)
        assert block.nbytes == nbytes and block.dtype == np.uint8
        assert block.ctypes.data % HUGE_PAGE == 0
        assert block.flags.writeable and not block.any()
        block[-1] = 7
        assert block[-1] == 7


@pytest.fixture(scope="module")
def device(renderer):
    if not renderer.device.type & cl.device_type.CPU:
        pytest.skip("the host-memory buffers are a CPU device's")
    program = cl.Program(renderer.context, SOURCE).build()
    return renderer.context, renderer.queue, cl.Kernel(program, "count")


def written(queue, count, buf, n):
    """What `count` leaves in the first n uints of buf, read back."""
    count(queue, (n,), None, buf)
    out = np.zeros(n, np.uint32)
    cl.enqueue_copy(queue, out, buf)
    return out


def test_large_buffers_are_host_memory_the_kernels_write_small_ones_are_not(device):
    context, queue, count = device
    buffers = DeviceBuffers(context)
    large = buffers.get("large", HUGE_PAGE + 64)
    small = buffers.get("small", 4096)
    assert large.flags & cl.mem_flags.USE_HOST_PTR
    assert not small.flags & cl.mem_flags.USE_HOST_PTR
    n = large.size // 4
    expected = 3 * np.arange(n, dtype=np.uint32) + 1
    assert np.array_equal(written(queue, count, large, n), expected)
    assert np.array_equal(written(queue, count, small, 1024), expected[:1024])
    # an upload (a blocking copy for a large array) lands in it too
    data = np.arange(n, dtype=np.uint32)[::-1].copy()
    assert buffers.upload(queue, "large", data) is large
    back = np.zeros(n, np.uint32)
    cl.enqueue_copy(queue, back, large)
    assert np.array_equal(back, data)


def test_a_replaced_buffer_is_kept_until_released_after_the_wait(device):
    context, queue, count = device
    buffers = DeviceBuffers(context)
    first = buffers.get("lists", HUGE_PAGE)
    count(queue, (first.size // 4,), None, first)              # a command on it, enqueued
    alive = weakref.ref(first.hostbuf)                         # (its host memory)
    second = buffers.get("lists", 2 * HUGE_PAGE)              # grown: a new buffer
    assert second is not first and buffers.get("lists", HUGE_PAGE) is second
    del first
    gc.collect()
    assert alive() is not None                                 # held while commands may run
    queue.finish()
    buffers.release_retired()
    gc.collect()
    assert alive() is None
    n = second.size // 4
    assert np.array_equal(written(queue, count, second, n), 3 * np.arange(n, dtype=np.uint32) + 1)


def test_host_memory_the_system_refuses_is_a_clear_device_error(device, monkeypatch):
    from tbuffer.errors import DeviceError
    from tbuffer.pipeline import device_buffers
    context, queue, _ = device
    buffers = DeviceBuffers(context)

    def refuse(*args, **kwargs):
        raise OSError(12, "Cannot allocate memory")
    monkeypatch.setattr(device_buffers.mmap, "mmap", refuse)
    with pytest.raises(DeviceError, match=r"buffer 'setup' needs 4\.0 MiB of host memory.*"
                                          r"Cannot allocate memory.*reduce the resolution"):
        buffers.get("setup", 2 * HUGE_PAGE)
    monkeypatch.undo()
    assert buffers.get("setup", 2 * HUGE_PAGE).size == 2 * HUGE_PAGE   # nothing half-made
