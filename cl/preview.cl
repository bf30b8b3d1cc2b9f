/* Stage 7 (on request): the 8-bit preview of resolve's RGB, for PNG outputs (the batch's).
 *
 * The tone map itself is written once, in Python (tbuffer/image.py preview_rgb8). Where a
 * channel's 8-bit value is a non-decreasing function of its float32 alone (clipping at a
 * fixed exposure), image.py's preview_table gives, per bucket of the float's top 16 bits,
 * the value at the bucket's start and the one float of the bucket, if any, where the value
 * steps up by one (NaN: none). This kernel only looks the two up, as preview_rgb8_fast does
 * on the host: the same bytes, without a pass of the host's numpy over the image.
 *
 * One float per work-item: rgb8[i] for rgb[i], i < count. */
__kernel void preview_rgb8(__global const float *rgb, __global const uchar *start,
                           __global const float *step, __global uchar *rgb8, const uint count)
{
    uint i = get_global_id(0);
    if (i >= count)
        return;
    float x = rgb[i];
    uint bucket = as_uint(x) >> 16;
    /* (x >= NaN is false: a bucket without a step, and NaN itself, keep start's value) */
    rgb8[i] = start[bucket] + (x >= step[bucket] ? 1 : 0);
}
