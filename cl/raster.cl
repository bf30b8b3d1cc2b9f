/* Stage 4+5: tiled rasterization and the Time-Buffer compare (host: tbuffer/pipeline/raster.py).
 *
 * One work-group per chunk of a tile's triangle list; one work-item per tile row, 16 pixels
 * wide as float16 (PoCL does not vectorise a kernel with its own triangle loop across
 * work-items, explicit vectors do it). Per pixel and triangle: three edge signs and the
 * hit distance s > 0. The key packs ~bits(s) high (smallest s = latest emission time wins)
 * and the triangle index low; a tile split into several chunks meets in the 64-bit atom_max.
 */
#pragma OPENCL FP_CONTRACT OFF   /* same arithmetic as the one-pixel path of triangles.cl */
#pragma OPENCL EXTENSION cl_khr_int64_base_atomics : enable
#pragma OPENCL EXTENSION cl_khr_int64_extended_atomics : enable
#include "tb_types.h"
#include "tb_fast.h"


#if TILE_W != 16
#error "raster.cl processes tiles 16 pixels wide (float16 rows)"
#endif

inline float16 form16(float4 f, float16 x, float y, float16 r)
{
    return f.x * x + (f.y * y + f.z) + f.w * r;
}

/* The pixel row of a work-item: x coordinates of its 16 lanes and r = |p| per lane. */
inline int row_of_tile(__constant const View* view, int tile, float16* x, float16* r, int* x0)
{
    int tiles_x = view->tiles_x;
    int y = (tile / tiles_x) * TILE_H + get_local_id(0);
    *x0 = (tile % tiles_x) * TILE_W;
    *x = (float16)(*x0) + (float16)(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15);
    float3 row = view->p00.xyz + (float)y * view->py.xyz;
    float16 dx = row.x + *x * view->px.x, dy = row.y + *x * view->px.y, dz = row.z + *x * view->px.z;
    /* lane by lane with the intrinsic, as the one-pixel path of triangles.cl does */
    float r_lane[16];
    vstore16(dx * dx + dy * dy + dz * dz, 0, r_lane);
    for (int j = 0; j < 16; ++j)
        r_lane[j] = sqrtf_(r_lane[j]);
    *r = vload16(0, r_lane);
    return y;
}

/* OR of the sign bits of 16 lanes, with swizzles only (PoCL's any() is a library call). */
inline bool any16(int16 m)
{
    int8 a = m.lo | m.hi;
    int4 b = a.lo | a.hi;
    int2 c = b.lo | b.hi;
    return (c.x | c.y) < 0;
}

/* Lanes (pixel centres) that triangle `ts` covers, with their hit distances in *s. */
inline int16 triangle_hits(__global const TriSetup* ts, float num, float16 x, float y,
                           float16 r, float16* s)
{
    float16 e0 = form16(ts->edge[0], x, y, r);
    float16 e1 = form16(ts->edge[1], x, y, r);
    float16 e2 = form16(ts->edge[2], x, y, r);
    int16 inside = (e0 >= 0.0f) & (e1 >= 0.0f) & (e2 >= 0.0f);     /* oriented edges */
    if (!any16(inside))
        return inside;
    *s = num * r / form16(ts->den, x, y, r);
    return inside & (*s > 0.0f);                /* s > 0: grazing rounding; NaN fails */
}

/* Opaque triangles: the nearest hit per pixel (translucent ones are skipped).
 * Kept as (s, triangle) per lane, compared like the key: smaller s, then larger index. */
/* One chunk (tile, list start, list end) of a tile's list: this work-item's pixel row. */
inline void raster_chunk(int4 chunk, __global const uint* tile_list,
                         __global const TriSetup* setup, __constant const View* view,
                         __global volatile ulong* tbuffer)
{
    int W = view->width, x0;
    float16 x, r;
    int y = row_of_tile(view, chunk.x, &x, &r, &x0);
    if (y >= view->height)
        return;
    float yf = (float)y;
    float16 best_s = (float16)(INFINITY);
    uint16 best_tri = (uint16)(0);
    for (int k = chunk.y; k < chunk.z; ++k) {
        uint tri = tile_list[k];
        __global const TriSetup* ts = &setup[tri];
        const TriRows rows = ts->rows;           /* one 16-byte load */
        if (rows.translucent != 0.0f || yf < rows.first_row || yf > rows.last_row)
            continue;
        float16 s;
        int16 inside = triangle_hits(ts, rows.num, x, yf, r, &s);
        if (!any16(inside))
            continue;
        uint16 t16 = (uint16)(tri);
        int16 better = inside & ((s < best_s) | ((s == best_s) & (t16 > best_tri)));
        best_s = better ? s : best_s;
        best_tri = better ? t16 : best_tri;
    }
    float s_out[16];
    uint t_out[16];
    vstore16(best_s, 0, s_out);
    vstore16(best_tri, 0, t_out);
    int lanes = min(TILE_W, W - x0);
    for (int j = 0; j < lanes; ++j)
        if (s_out[j] < INFINITY)
            atom_max(&tbuffer[y * W + x0 + j],
                     ((ulong)(~as_uint(s_out[j])) << 32) | (ulong)t_out[j]);
}

/* Translucent triangles (A-Buffer): every fragment nearer than the opaque surface goes into
 * the pixel's `slots` slots, kept sorted nearest first by a chain of atom_max: each slot
 * keeps the larger key and passes the smaller on. The result is the `slots` nearest
 * fragments whatever the schedule; farther ones are dropped and counted. */
inline void fragments_chunk(int4 chunk, __global const uint* tile_list,
                            __global const TriSetup* setup, __constant const View* view,
                            __global const ulong* tbuffer, __global volatile ulong* fragments,
                            int slots, __global volatile int* dropped)
{
    int W = view->width, x0;
    float16 x, r;
    int y = row_of_tile(view, chunk.x, &x, &r, &x0);
    if (y >= view->height)
        return;
    int lanes = min(TILE_W, W - x0);
    for (int k = chunk.y; k < chunk.z; ++k) {
        uint tri = tile_list[k];
        __global const TriSetup* ts = &setup[tri];
        const TriRows rows = ts->rows;           /* one 16-byte load */
        if (rows.translucent == 0.0f || y < rows.first_row || y > rows.last_row)
            continue;
        float16 s;
        int16 inside = triangle_hits(ts, rows.num, x, (float)y, r, &s);
        if (!any16(inside))
            continue;
        float s_lane[16];
        int in_lane[16];
        vstore16(s, 0, s_lane);
        vstore16(inside, 0, in_lane);
        for (int j = 0; j < lanes; ++j) {
            if (!in_lane[j])
                continue;
            int pix = y * W + x0 + j;
            ulong key = ((ulong)(~as_uint(s_lane[j])) << 32) | (ulong)tri;
            if (key <= tbuffer[pix])            /* behind the opaque surface */
                continue;
            for (int slot = 0; slot < slots && key != 0; ++slot) {
                ulong old = atom_max(&fragments[(size_t)pix * slots + slot], key);
                key = min(old, key);
            }
            if (key != 0)
                atomic_inc(dropped);
        }
    }
}

__kernel void raster_tiles(__global const int4* chunks, __global const long* totals,
                           int capacity, __global const uint* tile_list,
                           __global const TriSetup* setup, __constant const View* view,
                           __global volatile ulong* tbuffer)
{
    if (totals[0] > capacity)                   /* lists incomplete: the host runs it again */
        return;
    for (int c = get_group_id(0); c < (int)totals[1]; c += get_num_groups(0))
        raster_chunk(chunks[c], tile_list, setup, view, tbuffer);
}

__kernel void raster_fragments(__global const int4* chunks, __global const long* totals,
                               int capacity, __global const uint* tile_list,
                               __global const TriSetup* setup, __constant const View* view,
                               __global const ulong* tbuffer, __global volatile ulong* fragments,
                               int slots, __global volatile int* dropped)
{
    if (totals[0] > capacity)
        return;
    for (int c = get_group_id(0); c < (int)totals[1]; c += get_num_groups(0))
        fragments_chunk(chunks[c], tile_list, setup, view, tbuffer, fragments, slots, dropped);
}
