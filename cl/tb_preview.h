/* The 8-bit preview of a PNG output (the batch's), which resolve writes beside RGB where
 * the host asks for it (tbuffer/pipeline/preview.py).
 *
 * The tone map itself is written once, in Python (tbuffer/image.py preview_rgb8). Where a
 * channel's 8-bit value is a non-decreasing function of its float32 alone (clipping at a
 * fixed exposure), image.py's preview_table gives, per bucket of the float's top 16 bits,
 * the value at the bucket's start and the one float of the bucket, if any, where the value
 * steps up by one. This only looks them up, as preview_rgb8_fast does on the host: the
 * same bytes, without a pass of the host's numpy over the image.
 *
 * The lookup is in the compact table of preview.py packed_table, ~1,630 uint32 entries
 * (6.5 kB, in L1): entry k holds bucket first + k's value at its start (bits 17..24) and
 * its step's low 16 bits (bits 0..16; 0x10000, which no low half reaches: no step). Entry
 * 0 stands for every bucket below (0, no step), entry last for every finite one above
 * (255, no step); infinities, NaN and negative floats (buckets from 0x7F80 on) are 0. */
#ifndef TB_PREVIEW_H
#define TB_PREVIEW_H

/* A run of 16 pixels of one colour as its three 16-lane lines of interleaved RGB (floats,
 * or their 8-bit values): the second (g, b, r, ...) and third (b, r, g, ...) from the first
 * (r, g, b, ...); resolve.cl's store_background_run and store_preview_background_run. */
#define TB_RGB_LINE2(v) __builtin_shufflevector(v, v, 1, 2, 0, 1, 2, 0, 1, 2, 0, 1, 2, 0, 1, 2, 0, 1)
#define TB_RGB_LINE3(v) __builtin_shufflevector(v, v, 2, 0, 1, 2, 0, 1, 2, 0, 1, 2, 0, 1, 2, 0, 1, 2)

/* table[at.s[j]] in lane j (LLVM vectorises the loop; an explicit AVX-512 gather measured
 * the same: +0.43 against +0.44 ms of CPU a 512x512 teapot frame with the preview) */
inline uint16 preview_entries(__global const uint* table, int16 at)
{
    union { int16 v; int s[16]; } index = {at};
    union { uint16 v; uint s[16]; } out;
    for (int j = 0; j < 16; ++j)
        out.s[j] = table[index.s[j]];
    return out.v;
}

/* The preview's 8-bit values of 16 floats (int lanes 0..255) */
inline int16 preview_values(float16 x, __global const uint* table, int4 table_range)
{
    uint16 bits = as_uint16(x);
    int16 bucket = as_int16(bits >> 16);
    uint16 entry = preview_entries(table, clamp(bucket - table_range.y, 0, table_range.z));
    /* within one bucket a positive float's order is its low 16 bits' (a true lane: -1) */
    int16 value = as_int16(entry >> 17) - ((bits & 0xFFFFu) >= (entry & 0x1FFFFu));
    return bucket >= 0x7F80 ? (int16)(0) : value;
}

/* The preview of a run's pixels first .. first + count - 1 from their RGB as just stored
 * (in the cache), where table_range.x is 1; .y, .z: the table's first and last. A whole
 * run (first a multiple of 16: the planes start 64-byte aligned) in three 16-float steps,
 * the image's last run, if shorter, lane by lane (a lane past count reads 0, unwritten). */
inline void store_preview_run(__global const float* rgb, int first, int count,
                              __global const uint* table, int4 table_range,
                              __global uchar* preview_out)
{
    if (!table_range.x)
        return;
    __global const float* in = rgb + 3 * first;
    __global uchar* out = preview_out + 3 * first;
    if (count == 16) {
        for (int k = 0; k < 3; ++k)
            vstore16(convert_uchar16(preview_values(vload16(k, in), table, table_range)), k, out);
        return;
    }
    for (int k = 0; k < 3 * count; ++k) {
        union { int16 v; int s[16]; } value = {preview_values((float16)(in[k]), table, table_range)};
        out[k] = (uchar)value.s[0];
    }
}

/* The same for a whole background run of resolve (store_background_run), from the
 * background's RGB in the lane pattern of its first 16 floats (r, g, b, r, ...): its three
 * values looked up once, and stored only where the recycled block's preview differs (so
 * that the lines stay clean, as the other planes' do). */
inline void store_preview_background_run(float16 rgb0, int first, __global const uint* table,
                                         int4 table_range, __global uchar* preview_out)
{
    if (!table_range.x)
        return;
    int16 v = preview_values(rgb0, table, table_range);
    uchar16 p0 = convert_uchar16(v);
    uchar16 p1 = convert_uchar16(TB_RGB_LINE2(v)), p2 = convert_uchar16(TB_RGB_LINE3(v));
    __global uchar* out = preview_out + 3 * first;
    uchar16 diff = (vload16(0, out) ^ p0) | (vload16(1, out) ^ p1) | (vload16(2, out) ^ p2);
    if (as_ulong2(diff).x == 0 && as_ulong2(diff).y == 0)
        return;
    vstore16(p0, 0, out);
    vstore16(p1, 1, out);
    vstore16(p2, 2, out);
}

#endif
