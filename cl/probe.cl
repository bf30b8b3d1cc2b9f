/* The device probe (tbuffer/pipeline/devices.py): a kernel as small as can be that still
 * needs what the T-Buffer's kernels need from a device and its compiler. A device is used
 * only if this builds and its results are right:
 *  - 64-bit atom_max on global memory (the Time-Buffer's compare, raster.cl);
 *  - float16 lanes, as_uint and 64-bit shifts (the lane kernels and the raster keys);
 *  - the compiler itself (a PoCL whose LLVM does not know the CPU fails here already).
 *
 * Work-item i of n offers key(i) = ((ulong)(~as_uint(s)) << 32) | i to keys[i % 4], with s
 * a float16 lane sum that grows with i, so each slot must end holding the smallest s of its
 * class, i.e. the key of the smallest i in it: keys[j] = (~as_uint(s(j)) << 32) | j. */
#pragma OPENCL EXTENSION cl_khr_int64_base_atomics : enable
#pragma OPENCL EXTENSION cl_khr_int64_extended_atomics : enable

__kernel void probe(__global ulong *keys, __global float *lane_sums)
{
    uint i = get_global_id(0);
    float16 lanes = (float16)(1.0f, 2.0f, 3.0f, 4.0f, 5.0f, 6.0f, 7.0f, 8.0f,
                              9.0f, 10.0f, 11.0f, 12.0f, 13.0f, 14.0f, 15.0f, 16.0f) * (float)(i + 1);
    float8 half_sum = lanes.lo + lanes.hi;
    float4 quarter_sum = half_sum.lo + half_sum.hi;
    float s = quarter_sum.x + quarter_sum.y + quarter_sum.z + quarter_sum.w;   /* 136 (i + 1) */
    lane_sums[i] = s;
    atom_max(&keys[i % 4], ((ulong)(~as_uint(s)) << 32) | (ulong)i);
}
