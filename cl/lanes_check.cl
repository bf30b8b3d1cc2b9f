/* cl/tb_lanes.h's device-specific helpers on the host's inputs, for tests/test_lanes.py,
 * which runs them in both builds (the device's own paths: AVX-512 or AVX2 where it has
 * them; -DTB_PORTABLE=1: the scalar loops) and holds each against numpy. A work-item per
 * 16 lanes. */
#include "tb_lanes.h"

/* gather16 and gather_pairs from a private copy of `table` (64 floats, 32 pairs), at the
 * indices `at` (0..31), and lane_mask of the lanes of `flags` (any int: non-zero is true) */
__kernel void lanes(__global const float* table, __global const int* at,
                    __global const int* flags, __global float* gathered,
                    __global float* pair_x, __global float* pair_y, __global uint* masks)
{
    int g = get_global_id(0);
    float copy[64];
    for (int k = 0; k < 64; ++k)
        copy[k] = table[k];
    IntLanes index, flag;
    for (int j = 0; j < LANES; ++j)
        index.s[j] = at[LANES * g + j], flag.s[j] = flags[LANES * g + j];
    FloatLanes out = {gather16(copy, index.v)}, x, y;
    gather_pairs(copy, index.v, &x.v, &y.v);
    for (int j = 0; j < LANES; ++j) {
        gathered[LANES * g + j] = out.s[j];
        pair_x[LANES * g + j] = x.s[j], pair_y[LANES * g + j] = y.s[j];
    }
    masks[g] = lane_mask(flag.v != 0) | (lane_mask(flag.v) << 16);
}
