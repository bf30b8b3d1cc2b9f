/* Stages 4-5: tiled rasterization and the Time-Buffer compare (host: tbuffer/pipeline/raster.py).
 *
 * A work-item takes a contiguous share of the chunks of the tiles' triangle lists, a tile's
 * chunks in it at a time (raster_tile), a tile row at a time, 16 pixels wide as float16
 * (PoCL does not vectorise a kernel with its own triangle loop across work-items, explicit
 * vectors do it); the A-Buffer pass keeps a work-item per row. Per pixel and triangle:
 * three edge signs and the hit distance s > 0. The key packs ~bits(s) high (smallest s =
 * latest emission time wins) and the triangle index low; a tile whose chunks two shares
 * hold meets in the 64-bit atom_max.
 */
#pragma OPENCL FP_CONTRACT OFF   /* same arithmetic as the one-pixel path of triangles.cl */
#pragma OPENCL EXTENSION cl_khr_int64_base_atomics : enable
#pragma OPENCL EXTENSION cl_khr_int64_extended_atomics : enable
#include "tb_types.h"
#include "tb_fast.h"
#include "tb_lanes.h"
#include "tb_keys.h"


#if TILE_W != 16
#error "raster.cl processes tiles 16 pixels wide (float16 rows)"
#endif

/* A triangle's rows in a tile are narrowed by its edge functions (narrow_rows) where its box
 * holds more than this many of them: at 2 or 4 the teapot's raster took 25% or 10% longer,
 * at 7 as long as without (measured interleaved in one process); long triangles (the bars
 * at 0.9c: raster -25%) span whole tiles. */
#define ROW_BOUND_MIN 7
#define COLUMN_MASK ((1u << TB_COLUMN_BITS) - 1u)   /* TriRows.columns */

inline float8 form8(float4 f, float8 x, float y, float8 r)
{
    return f.x * x + (f.y * y + f.z) + f.w * r;
}

/* r = |p| of the 16 pixel centres of row y starting at column x (the same arithmetic as
 * the one-pixel path of triangles.cl: both sides of a shared edge see the same r). */
inline float16 row_r(__constant const View* view, int y, float16 x)
{
    float3 row = view->p00.xyz + (float)y * view->py.xyz;
    float16 dx = row.x + x * view->px.x, dy = row.y + x * view->px.y, dz = row.z + x * view->px.z;
    return sqrt(dx * dx + dy * dy + dz * dz);
}

/* The pixel row of a work-item (the A-Buffer pass): x coordinates of its 16 lanes and r. */
inline int row_of_tile(__constant const View* view, int tile, float16* x, float16* r, int* x0)
{
    int tiles_x = view->tiles_x;
    int y = (tile / tiles_x) * TILE_H + get_local_id(0);
    *x0 = (tile % tiles_x) * TILE_W;
    *x = (float16)(*x0) + (float16)(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15);
    *r = row_r(view, y, *x);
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

/* Lanes (pixel centres) that triangle `ts` covers, with their hit distances in *s, for
 * half a row (8 lanes): on AVX2 a 16-lane comparison's mask is packed into bytes and
 * unpacked again for every select, an 8-lane one stays a register (raster -17% at the
 * teapot, -26% at the bars at 0.9c, measured in one process). Without branches: a
 * mispredicted "no lane inside" costs more than the division. */
inline int8 triangle_hits(const TriSetup* ts, float num, float8 x, float y, float8 r,
                          float8* s)
{
    float8 e0 = form8(ts->edge[0], x, y, r);
    float8 e1 = form8(ts->edge[1], x, y, r);
    float8 e2 = form8(ts->edge[2], x, y, r);
    *s = num * r / form8(ts->den, x, y, r);
    /* oriented edges; s > 0: grazing rounding (NaN fails) */
    return (e0 >= 0.0f) & (e1 >= 0.0f) & (e2 >= 0.0f) & (*s > 0.0f);
}

/* The nearest hits so far of the 8 lanes of half a row (best_s, best_tri) against triangle
 * `tri`'s: smaller s, then the larger index, like the key. */
inline void nearer_hits(const TriSetup* ts, float num, uint tri, float8 x, float y, float8 r,
                        float8* best_s, uint8* best_tri)
{
    float8 s;
    int8 inside = triangle_hits(ts, num, x, y, r, &s);
    uint8 t8 = (uint8)(tri);
    int8 better = inside & ((s < *best_s) | ((s == *best_s) & (t8 > *best_tri)));
    *best_s = better ? s : *best_s;
    *best_tri = better ? t8 : *best_tri;
}

/* For halves_may_cover: the tile's rows in groups of 16 (a row per lane), their y and, per
 * half row h (nearer_hits' 8 lanes), the least and largest r of that half (r_lo[g][h],
 * r_hi[g][h]: the very r of raster's test), and the largest y and r of the tile. */
typedef struct {
    FloatLanes r_lo[(TILE_H + 15) / 16][2], r_hi[(TILE_H + 15) / 16][2];
    float16 y[(TILE_H + 15) / 16];
    float y_max, r_max;
} RowBounds;

/* The least and largest of 8 lanes, with swizzles only (PoCL's vector min is a call). */
inline float min_lane(float8 v)
{
    float4 b = v.lo < v.hi ? v.lo : v.hi;
    float2 c = b.lo < b.hi ? b.lo : b.hi;
    return c.x < c.y ? c.x : c.y;
}

inline float max_lane(float8 v)
{
    float4 b = v.lo > v.hi ? v.lo : v.hi;
    float2 c = b.lo > b.hi ? b.lo : b.hi;
    return c.x > c.y ? c.x : c.y;
}

/* The tile's RowBounds from its rows' r (at the 16 centres). Returns true (made). */
inline bool tile_row_bounds(const float16* r, int rows, int y0, RowBounds* b)
{
    for (int g = 0; g < (TILE_H + 15) / 16; ++g) {
        b->y[g] = (float16)(y0 + 16 * g) + (float16)(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15);
        for (int h = 0; h < 2; ++h)
            b->r_lo[g][h].v = b->r_hi[g][h].v = (float16)(1.0f);   /* (rows past the tile) */
    }
    float r_max = 0.0f;
    for (int j = 0; j < rows; ++j)
        for (int h = 0; h < 2; ++h) {
            float8 r_half = h == 0 ? r[j].lo : r[j].hi;
            b->r_lo[j / 16][h].s[j % 16] = min_lane(r_half);
            b->r_hi[j / 16][h].s[j % 16] = max_lane(r_half);
            r_max = maxf(r_max, b->r_hi[j / 16][h].s[j % 16]);
        }
    b->y_max = (float)(y0 + rows - 1);
    b->r_max = r_max;
    return true;
}

/* Rows of group g of a tile (x0: its first column) where triangle `ts` may cover a pixel
 * centre of half row h, as bits (bit j: the group's row j; the lanes are rows here), in
 * bits 16 h .. 16 h + 15 of the result, from its edge functions bounded over the half's 8
 * centres: the linear part peaks at an end of the half, e r at the half's least or largest
 * r. A row is left out only where an edge's bound lies below -1e-5 of the edge's largest
 * magnitude over the tile, far beyond the rounding of either evaluation, so the test would
 * find no lane inside: the hits are the same, bit for bit (binning's tile test, per half
 * row). Both halves share the y part of each edge. */
TB_INLINE uint halves_may_cover(const TriSetup* ts, float x0, const RowBounds* b, int g)
{
    int16 out0 = (int16)(0), out1 = (int16)(0);
    float x_hi = x0 + (float)(TILE_W - 1);
    for (int k = 0; k < 3; ++k) {
        float4 f = ts->edge[k];
        float margin = -1e-5f * (absf(f.x) * x_hi + absf(f.y) * b->y_max + absf(f.z) +
                                 absf(f.w) * b->r_max);
        float16 y_part = f.y * b->y[g] + f.z;
        bool rising = f.w >= 0.0f;               /* e r peaks at the largest r */
        float lin0 = maxf(f.x * x0, f.x * (x0 + (float)(TILE_W / 2 - 1)));
        float lin1 = maxf(f.x * (x0 + (float)(TILE_W / 2)), f.x * x_hi);
        out0 |= (lin0 + y_part) + f.w * (rising ? b->r_hi[g][0].v : b->r_lo[g][0].v) < margin;
        out1 |= (lin1 + y_part) + f.w * (rising ? b->r_hi[g][1].v : b->r_lo[g][1].v) < margin;
    }
    return ~(lane_mask(out0) | (lane_mask(out1) << 16));
}

/* Narrows the rows lo[h] .. hi[h] (of the tile) of each half row h to the first and last
 * that halves_may_cover keeps there (none: lo past hi); the rows between are tested as
 * before (a plain loop runs faster than one over the kept rows' bits). Per half, the bars'
 * long triangles at 0.9c take 47% of the half-row tests that whole rows took. Inlined and
 * without branches on the kept bits (selects): as a call with branches it was ~30% of
 * raster's samples there, and this form took raster -7% (Zen 5, in one process). */
TB_INLINE void narrow_rows(const TriSetup* ts, float x0, const RowBounds* b, int* lo, int* hi)
{
    int first0 = TILE_H, first1 = TILE_H, last0 = -1, last1 = -1;
    int g_lo = min(lo[0], lo[1]) / 16, g_hi = max(hi[0], hi[1]) / 16;
    for (int g = g_lo; g <= g_hi; ++g) {
        uint keep = halves_may_cover(ts, x0, b, g);
        uint keep0 = keep & 0xffffu, keep1 = keep >> 16;
        /* (| 0x10000, | 1: the same bits where the mask is not empty, and defined where
         * it is) */
        first0 = min(first0, keep0 ? 16 * g + (int)__builtin_ctz(keep0 | 0x10000u) : TILE_H);
        first1 = min(first1, keep1 ? 16 * g + (int)__builtin_ctz(keep1 | 0x10000u) : TILE_H);
        last0 = keep0 ? 16 * g + 31 - (int)__builtin_clz(keep0 | 1u) : last0;
        last1 = keep1 ? 16 * g + 31 - (int)__builtin_clz(keep1 | 1u) : last1;
    }
    lo[0] = max(lo[0], first0), hi[0] = min(hi[0], last0);
    lo[1] = max(lo[1], first1), hi[1] = min(hi[1], last1);
}

/* The Time-Buffer keys of 8 pixels (at `line`) raised to those of hits (s, triangle): the key
 * time_key(s, triangle) where s < inf, 0 (no change) elsewhere, in vector operations
 * (a loop over the hit lanes' bits was a tenth of raster at the bars at 0.9c). */
inline void merge_keys(float8 s, uint8 tri, __global ulong8* line)
{
    int8 hit = s < INFINITY;
    uint8 lo = hit ? tri : (uint8)(0u), hi = hit ? ~as_uint8(s) : (uint8)(0u);
    ulong8 key = as_ulong8((uint16)(lo.s0, hi.s0, lo.s1, hi.s1, lo.s2, hi.s2, lo.s3, hi.s3,
                                    lo.s4, hi.s4, lo.s5, hi.s5, lo.s6, hi.s6, lo.s7, hi.s7));
    ulong8 old = *line;
    *line = key > old ? key : old;
}

/* Opaque triangles: the nearest hit per pixel (translucent ones are skipped), kept as
 * (s, triangle) per lane and compared like the key: smaller s, then larger index.
 * One work-item takes a tile's chunks first .. last (a run of its share): each triangle is
 * read once and tested on its own rows only (most span a row or two of the tile), the
 * tile's rows kept in private arrays and merged into the Time-Buffer once, at the end.
 * whole: the run holds all of the tile's chunks. */
inline void raster_tile(__global const int4* chunks, int first, int last, int end, bool whole,
                        __global const uint* tile_list, __global const TriSetup* setup,
                        __constant const View* view, __global volatile ulong* tbuffer)
{
    int tile = chunks[first].x;
    int W = view->width, tiles_x = view->tiles_x;
    int y0 = (tile / tiles_x) * TILE_H, x0 = (tile % tiles_x) * TILE_W;
    int rows = min(TILE_H, view->height - y0);
    /* the tile's Time-Buffer lines, merged into at the end, asked for now (the resolve of the
     * last frame, which cleared them, has long left them) */
    for (int j = 0; j < rows; ++j) {
        __builtin_prefetch((__global const ulong*)tbuffer + (y0 + j) * W + x0);
        __builtin_prefetch((__global const ulong*)tbuffer + (y0 + j) * W + x0 + TILE_W - 1);
    }
    float16 x = (float16)(x0) + (float16)(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15);
    float16 r[TILE_H];
    float8 best_s[TILE_H][2];                    /* (the row's halves: nearer_hits) */
    uint8 best_tri[TILE_H][2];
    for (int j = 0; j < rows; ++j) {
        r[j] = row_r(view, y0 + j, x);
        best_s[j][0] = best_s[j][1] = (float8)(INFINITY);
        best_tri[j][0] = best_tri[j][1] = (uint8)(0);
    }
    /* tile_row_bounds, made when the first triangle needs them (chunks of small triangles
     * never do) */
    RowBounds bounds;
    bool row_bounds = false;
    TriSetup local_setup[CHUNK];
    uint local_tri[CHUNK];
    for (int c = first; c <= last; ++c) {
        int4 chunk = chunks[c];
        /* The chunk's setups first, in a loop of independent loads so that their cache
         * misses overlap (at a million triangles the setup buffer is far larger than the
         * caches). */
        int n = chunk.z - chunk.y;
        for (int k = 0; k < n; ++k) {
            uint tri = tile_list[chunk.y + k];
            local_tri[k] = tri;
            local_setup[k] = setup[tri];
        }
        /* and the next chunk's setups asked for while this one's are tested */
        if (c + 1 < end) {
            int4 next = chunks[c + 1];
            for (int k = next.y; k < next.z; ++k) {
                __global const char* at = (__global const char*)&setup[tile_list[k]];
                __builtin_prefetch(at);
                __builtin_prefetch(at + sizeof(TriSetup) - 1);
            }
        }
        for (int k = 0; k < n; ++k) {
            const TriSetup* ts = &local_setup[k];
            const TriRows box = ts->rows;
            if (box.columns & TB_ROWS_TRANSLUCENT)
                continue;
            /* first_row and last_row are whole numbers (the box's pixel rows) */
            int lo = max((int)box.first_row - y0, 0), hi = min((int)box.last_row - y0, rows - 1);
            /* the halves of the row its box's columns meet (most small triangles: one) */
            int first_col = (int)(box.columns & COLUMN_MASK) - x0;
            int last_col = (int)((box.columns >> TB_COLUMN_BITS) & COLUMN_MASK) - x0;
            int h_lo[2] = {lo, lo}, h_hi[2] = {first_col < TILE_W / 2 ? hi : lo - 1,
                                               last_col >= TILE_W / 2 ? hi : lo - 1};
            /* where the box holds more than ROW_BOUND_MIN of the tile's rows (long
             * triangles), the rows its edge functions may reach in each half (about one
             * row's test to bound) */
            if (hi - lo >= ROW_BOUND_MIN) {
                if (!row_bounds)
                    row_bounds = tile_row_bounds(r, rows, y0, &bounds);
                narrow_rows(ts, (float)x0, &bounds, h_lo, h_hi);
            }
            for (int j = h_lo[0]; j <= h_hi[0]; ++j)
                nearer_hits(ts, box.num, local_tri[k], x.lo, (float)(y0 + j), r[j].lo,
                            &best_s[j][0], &best_tri[j][0]);
            for (int j = h_lo[1]; j <= h_hi[1]; ++j)
                nearer_hits(ts, box.num, local_tri[k], x.hi, (float)(y0 + j), r[j].hi,
                            &best_s[j][1], &best_tri[j][1]);
        }
    }
    /* A run of all of the tile's chunks is the only writer of its pixels in this kernel (the
     * triangle stage's keys came before, on the in-order queue): a plain max, the value
     * atom_max leaves, without the atomics (up to 256 a tile; bars at 0.9c: raster -5%; at
     * the teapot the crowded tiles' chunks were merged by atom_max one by one, a fifth of
     * raster). Loading the key first to skip atom_max where it would not change it cost
     * the crowded tiles of the teapot more than it saved. */
    int lanes = min(TILE_W, W - x0);
    __global uchar* marks = TB_RUN_MARKS(tbuffer, W * view->height);
    for (int j = 0; j < rows; ++j) {
        float16 row_s = (float16)(best_s[j][0], best_s[j][1]);
        /* the row's hit lanes as bits, then only those (a branch per lane mispredicts) */
        uint hits = lane_mask(row_s < INFINITY) & ((1u << lanes) - 1u);
        if (hits == 0)
            continue;
        int pixel = (y0 + j) * W + x0;
        mark_runs(marks, pixel + __builtin_ctz(hits), pixel + 31 - __builtin_clz(hits));
        if (whole && lanes == TILE_W && ((size_t)(tbuffer + pixel) & 63) == 0) {
            /* the plain max of 8 keys at once (where the row's keys are 64-byte aligned:
             * rows of a multiple of 8 pixels), per half row that holds a hit (misses: key
             * 0, which leaves the key there) */
            for (int h = 0; h < 2; ++h)
                if ((hits >> (8 * h)) & 0xffu)
                    merge_keys(best_s[j][h], best_tri[j][h],
                               (__global ulong8*)(tbuffer + pixel + 8 * h));
            continue;
        }
        float s_out[16];
        uint t_out[16];
        vstore16(row_s, 0, s_out);
        vstore16((uint16)(best_tri[j][0], best_tri[j][1]), 0, t_out);
        for (; hits != 0; hits &= hits - 1u) {
            int i = __builtin_ctz(hits);
            ulong key = time_key(s_out[i], t_out[i]);
            if (!whole)
                atom_max(&tbuffer[pixel + i], key);
            else if (key > tbuffer[pixel + i])
                tbuffer[pixel + i] = key;
        }
    }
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
        if (!(rows.columns & TB_ROWS_TRANSLUCENT) || y < rows.first_row || y > rows.last_row)
            continue;
        const TriSetup one = *ts;
        float8 s_lo, s_hi;
        int8 in_lo = triangle_hits(&one, rows.num, x.lo, (float)y, r.lo, &s_lo);
        int8 in_hi = triangle_hits(&one, rows.num, x.hi, (float)y, r.hi, &s_hi);
        float16 s = (float16)(s_lo, s_hi);
        int16 inside = (int16)(in_lo, in_hi);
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
            ulong key = time_key(s_lane[j], tri);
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
    /* a contiguous share of the chunks (work-groups of 1), a tile's chunks in it at a time:
     * a tile's chunks are neighbours, so most tiles lie whole in one share */
    int n = (int)totals[1], groups = get_num_groups(0), g = get_group_id(0);
    int end = (int)((long)n * (g + 1) / groups);
    for (int c = (int)((long)n * g / groups); c < end;) {
        int tile = chunks[c].x, last = c;
        while (last + 1 < end && chunks[last + 1].x == tile)
            ++last;
        bool whole = (c == 0 || chunks[c - 1].x != tile) &&
                     (last + 1 == n || chunks[last + 1].x != tile);
        raster_tile(chunks, c, last, end, whole, tile_list, setup, view, tbuffer);
        c = last + 1;
    }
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
