/* Stage 3: binning triangles into screen tiles (host: tbuffer/pipeline/binning.py).
 *
 * count_tiles: each triangle adds one to every tile of its box that it may cover.
 * scan_tiles (one work-item) scans the counts into list offsets and cuts each tile's list
 * into chunks of at most CHUNK triangles (one raster work-group each, so crowded tiles
 * spread over the cores); fill_tiles then writes each triangle's index into the same
 * tiles' lists. Everything stays on the device: lists longer than the capacity are not
 * written, and the host, reading the totals at the end of the pass, grows the buffers and
 * runs the pass again. The order inside a list depends on scheduling; the raster result
 * does not (atom_max).
 * Only binned candidates (TB_BINNED) are read: the one- and few-pixel ones went straight
 * into the Time-Buffer in the triangle stage. */
#pragma OPENCL EXTENSION cl_khr_int64_base_atomics : enable
#pragma OPENCL EXTENSION cl_khr_int64_extended_atomics : enable
#include "tb_types.h"
#include "tb_fast.h"

/* Conservative: false only if one oriented edge function is negative at every pixel
 * centre of the tile. E = a x + b y + c + e r: the linear part peaks at a corner, e r at
 * r_min or r_max. tile: (x_lo, x_hi, y_lo, y_hi) pixel centres, (r_min, r_max) of the tile
 * (host table, tbuffer/pipeline/binning.py). */
inline bool tile_may_cover(__global const TriSetup* ts, float4 corners, float2 r)
{
    for (int k = 0; k < 3; ++k) {
        float4 f = ts->edge[k];
        float hi = maxf(f.x * corners.x, f.x * corners.y) + maxf(f.y * corners.z, f.y * corners.w) +
                   f.z + maxf(f.w * r.x, f.w * r.y);
        float scale = absf(f.x) * corners.y + absf(f.y) * corners.w + absf(f.z) + absf(f.w) * r.y;
        if (hi < -1e-5f * scale)
            return false;
    }
    return true;
}

/* Bit j of the result: the j-th tile of the box (row-major) may be covered. Boxes of more
 * than 64 tiles get all bits set here and are tested tile by tile in fill_tiles. */
inline ulong tile_mask(__global const TriSetup* ts, int4 box, __global const float8* tile_table,
                       int tiles_x)
{
    int nx = box.z - box.x + 1, ny = box.w - box.y + 1;
    if (nx <= 0 || ny <= 0)
        return 0;
    if (nx * ny == 1)
        return 1;                   /* the box itself is conservative */
    if (nx * ny > 64)
        return ~(ulong)0;
    ulong mask = 0;
    for (int j = 0; j < nx * ny; ++j) {
        float8 t = tile_table[(box.y + j / nx) * tiles_x + box.x + j % nx];
        if (tile_may_cover(ts, t.s0123, t.s45))
            mask |= (ulong)1 << j;
    }
    return mask;
}

/* Does the triangle go into `tile`, the j-th tile of its box (row-major)? Bit j of its
 * tile_mask, or for a box of more than 64 tiles the test itself (count and fill agree). */
inline bool box_tile_covered(__global const TriSetup* ts, ulong mask, int j,
                             __global const float8* tile_table, int tile)
{
    bool covers = j < 64 ? (mask >> j) & 1 : true;
    if (covers && mask == ~(ulong)0) {
        float8 t = tile_table[tile];
        covers = tile_may_cover(ts, t.s0123, t.s45);
    }
    return covers;
}

/* count_tiles and fill_tiles run over the triangle stage's binned candidates (binned,
 * tile_box and tile_masks are indexed by the slot k in that list, setup by the triangle):
 * cluster c's are among slots c CLUSTER .. c CLUSTER + n_c - 1 (cluster_candidates[c] =
 * n_c, plus TB_CLUSTER_BINNED where some are binned: only those clusters are read), taken
 * LANES at a time, a work-item taking a contiguous share of the clusters: neighbouring
 * candidates write the same tiles, and on two threads at once those lines would bounce
 * between the cores (interleaved shares made count 1.6-1.9x slower at 1080p).
 * Consecutive triangles often go into the same tile, so a work-item adds its entries to a
 * tile in runs, one atomic per run (PoCL's atomics are calls). */
/* This work-item's contiguous share [*first, *end) of the pass's clusters. */
inline void cluster_share(__constant const View* view, int* first, int* end)
{
    int clusters = (view->triangles + CLUSTER - 1) / CLUSTER;
    int items = get_global_size(0), g = get_global_id(0);
    *first = (int)((long)clusters * g / items);
    *end = (int)((long)clusters * (g + 1) / items);
}

typedef struct {
    int tile, length;
    uint tri[LANES];          /* fill: the run's triangles */
} TileRun;

inline void count_triangle(int k, uint i, __global const int4* tile_box,
                           __global const TriSetup* setup, __constant const View* view,
                           __global const float8* tile_table, __global ulong* tile_masks,
                           __global volatile int* tile_count, TileRun* run)
{
    int4 box = tile_box[k];
    int tiles_x = view->tiles_x;
    ulong mask = tile_mask(&setup[i], box, tile_table, tiles_x);
    tile_masks[k] = mask;
    int j = 0;
    for (int ty = box.y; ty <= box.w; ++ty)
        for (int tx = box.x; tx <= box.z; ++tx, ++j) {
            int tile = ty * tiles_x + tx;
            if (!box_tile_covered(&setup[i], mask, j, tile_table, tile))
                continue;
            if (tile != run->tile) {
                if (run->length)
                    atomic_add(&tile_count[run->tile], run->length);
                run->tile = tile, run->length = 0;
            }
            ++run->length;
        }
}

/* Cluster c's slots [*first, *last) when some of its candidates are binned, else none. */
inline void binned_slots(__global const int* cluster_candidates, int c, int* first, int* last)
{
    int n = cluster_candidates[c];
    *first = c * CLUSTER;
    *last = *first + ((n & TB_CLUSTER_BINNED) ? (n & (TB_CLUSTER_BINNED - 1)) : 0);
}

__kernel void count_tiles(__global const int* candidates,
                          __global const int* cluster_candidates,
                          __global const int4* tile_box, __global const TriSetup* setup,
                          __global const uchar* binned, __constant const View* view,
                          __global const float8* tile_table, __global ulong* tile_masks,
                          __global volatile int* tile_count)
{
    int c, end;
    cluster_share(view, &c, &end);
    for (; c < end; ++c) {
        int first, last;
        binned_slots(cluster_candidates, c, &first, &last);
        for (; first < last; first += LANES) {
            TileRun run = {-1, 0};
            for (int k = first; k < mini(first + LANES, last); ++k)
                if (binned[k] == TB_BINNED)
                    count_triangle(k, (uint)candidates[k], tile_box, setup, view, tile_table,
                                   tile_masks, tile_count, &run);
            if (run.length)
                atomic_add(&tile_count[run.tile], run.length);
        }
    }
}

/* totals: x = list entries, y = chunks; chunks beyond chunk_capacity are not written. */
__kernel void scan_tiles(__global const int* tile_count, int tiles, __global int* tile_offset,
                         __global int4* chunks, int chunk_capacity, __global long* totals)
{
    long offset = 0;
    int n_chunks = 0;
    for (int t = 0; t < tiles; ++t) {
        int count = tile_count[t];
        int base = (int)min(offset, (long)INT_MAX);
        tile_offset[t] = base;
        for (int start = 0; start < count; start += CHUNK, ++n_chunks)
            if (n_chunks < chunk_capacity)
                chunks[n_chunks] = (int4)(t, base + start, base + min(start + CHUNK, count), 0);
        offset += count;
    }
    totals[0] = offset;
    totals[1] = n_chunks;
}

/* The run's triangles into its tile's list, at one atomic's worth of cursor. */
inline void flush_run(const TileRun* run, __global const int* tile_offset,
                      __global volatile int* tile_cursor, __global uint* tile_list, int capacity)
{
    long at = (long)tile_offset[run->tile] + atomic_add(&tile_cursor[run->tile], run->length);
    for (int n = 0; n < run->length; ++n)
        if (at + n < capacity)
            tile_list[at + n] = run->tri[n];
}

inline void fill_triangle(int k, uint i, __global const int4* tile_box,
                          __global const TriSetup* setup, __constant const View* view,
                          __global const float8* tile_table, __global const ulong* tile_masks,
                          __global const int* tile_offset, __global volatile int* tile_cursor,
                          __global uint* tile_list, int capacity, TileRun* run)
{
    int4 box = tile_box[k];
    int tiles_x = view->tiles_x;
    ulong mask = tile_masks[k];
    int j = 0;
    for (int ty = box.y; ty <= box.w; ++ty)
        for (int tx = box.x; tx <= box.z; ++tx, ++j) {
            int tile = ty * tiles_x + tx;
            if (!box_tile_covered(&setup[i], mask, j, tile_table, tile))
                continue;
            if (tile != run->tile) {
                if (run->length)
                    flush_run(run, tile_offset, tile_cursor, tile_list, capacity);
                run->tile = tile, run->length = 0;
            }
            run->tri[run->length++] = i;        /* (a triangle enters a tile once) */
        }
}

__kernel void fill_tiles(__global const int* candidates, __global const int* cluster_candidates,
                         __global const int4* tile_box, __global const TriSetup* setup,
                         __global const uchar* binned, __constant const View* view,
                         __global const float8* tile_table, __global const ulong* tile_masks,
                         __global const int* tile_offset, __global volatile int* tile_cursor,
                         __global uint* tile_list, int capacity)
{
    int c, end;
    cluster_share(view, &c, &end);
    for (; c < end; ++c) {
        int first, last;
        binned_slots(cluster_candidates, c, &first, &last);
        for (; first < last; first += LANES) {
            TileRun run = {-1, 0};
            for (int k = first; k < mini(first + LANES, last); ++k)
                if (binned[k] == TB_BINNED)
                    fill_triangle(k, (uint)candidates[k], tile_box, setup, view, tile_table,
                                  tile_masks, tile_offset, tile_cursor, tile_list, capacity,
                                  &run);
            if (run.length)
                flush_run(&run, tile_offset, tile_cursor, tile_list, capacity);
        }
    }
}
