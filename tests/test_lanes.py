"""cl/tb_lanes.h's device-specific helpers (AVX-512 or AVX2 gathers and lane masks where the
device has them, the scalar loops with TBUFFER_PORTABLE_KERNELS=1) against numpy, in both
builds: the triangle stage and binning rest on them, and a wrong lane shows there only as a
triangle lost somewhere (tests/test_tbuffer.py compares the two builds' images too)."""
import numpy as np
import pytest

from tbuffer.pipeline.opencl import PORTABLE_ENV, ProgramCache

GROUPS = 64


@pytest.mark.parametrize("portable", [False, True])
def test_gathers_and_lane_masks(renderer, monkeypatch, portable):
    import pyopencl as cl
    if portable:
        monkeypatch.setenv(PORTABLE_ENV, "1")
    programs = ProgramCache(renderer.context)       # (reads the variable when made)
    kernel = programs.kernel("lanes_check.cl", "lanes")
    assert any("TB_PORTABLE=1" in k for k in programs.build_seconds) == portable
    rng = np.random.default_rng(7)
    table = rng.standard_normal(64).astype(np.float32)
    at = rng.integers(0, 32, 16 * GROUPS).astype(np.int32)
    flags = rng.choice(np.array([0, 1, -1, 2, 1 << 31, 0, 0], np.int64), 16 * GROUPS)
    flags = flags.astype(np.uint32).view(np.int32)
    ctx, q, mf = renderer.context, renderer.queue, cl.mem_flags
    ins = [cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=a) for a in (table, at, flags)]
    outs = [np.zeros(16 * GROUPS, np.float32) for _ in range(3)] + [np.zeros(GROUPS, np.uint32)]
    bufs = [cl.Buffer(ctx, mf.WRITE_ONLY, o.nbytes) for o in outs]
    kernel(q, (GROUPS,), None, *ins, *bufs)
    for o, b in zip(outs, bufs):
        cl.enqueue_copy(q, o, b)
    q.finish()
    gathered, pair_x, pair_y, masks = outs
    np.testing.assert_array_equal(gathered, table[at])
    np.testing.assert_array_equal(pair_x, table[2 * at])
    np.testing.assert_array_equal(pair_y, table[2 * at + 1])
    bits = (1 << np.arange(16)).astype(np.uint32)
    nonzero = ((flags.reshape(GROUPS, 16) != 0) * bits).sum(axis=1).astype(np.uint32)
    np.testing.assert_array_equal(masks & 0xFFFF, nonzero)
    # lane_mask of comparison results (0 or -1) is all lane_mask is given in the kernels;
    # of other ints it is lane by lane (flags & 1: the scalar loop's reading) or the sign
    # bit (AVX2) or non-zero (AVX-512): only the lanes where those agree are checked
    odd = (flags.reshape(GROUPS, 16) & 1) != 0
    sign = flags.reshape(GROUPS, 16) < 0
    nz = flags.reshape(GROUPS, 16) != 0
    sure = (odd == sign) & (odd == nz)
    got = ((masks >> 16)[:, None] & bits) != 0
    np.testing.assert_array_equal(got[sure], odd[sure])
