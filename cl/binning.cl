/* Stage 3: binning triangles into screen tiles (host: tbuffer/pipeline/binning.py).
 *
 * count_tiles: each triangle adds one to every tile of its box that it may cover.
 * scan_tiles (one work-item) scans the counts into list offsets (each tile's fill cursor
 * starts there), leaves the counts zeroed for the next pass's count, and cuts each tile's
 * list into chunks of at most CHUNK triangles (one raster work-group each, so crowded tiles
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
#include "tb_lanes.h"

#if TILE_BLOCK != 4
#error "binning.cl tests a block's 4 x 4 tiles in one set of LANES (block_tiles)"
#endif

/* Conservative: an edge form f = (a, b, c, e) misses a tile only if E = a x + b y + c + e r
 * is negative at every pixel centre of it: the linear part peaks at a corner, e r at r_min
 * or r_max. The tile: x_lo, x_hi, y_lo, y_hi pixel centres and r_lo, r_hi (r_min, r_max),
 * all float (MAX maxf) or all float16 (MAX max16): one formula for tile_may_cover and
 * bounds_may_cover, so both give the same verdicts. */
#define EDGE_MISSES(f, MAX, x_lo, x_hi, y_lo, y_hi, r_lo, r_hi)                                \
    (MAX((f).x * (x_lo), (f).x * (x_hi)) + MAX((f).y * (y_lo), (f).y * (y_hi)) + (f).z +     \
     MAX((f).w * (r_lo), (f).w * (r_hi)) <                                                 \
     -1e-5f * (absf((f).x) * (x_hi) + absf((f).y) * (y_hi) + absf((f).z) + absf((f).w) * (r_hi)))

/* tile: (x_lo, x_hi, y_lo, y_hi) pixel centres, (r_min, r_max) of the tile (host table,
 * tbuffer/pipeline/binning.py). */
inline bool tile_may_cover(__global const TriSetup* ts, float4 corners, float2 r)
{
    for (int k = 0; k < 3; ++k) {
        float4 f = ts->edge[k];
        if (EDGE_MISSES(f, maxf, corners.x, corners.y, corners.z, corners.w, r.x, r.y))
            return false;
    }
    return true;
}

/* tile_may_cover on LANES tiles at once (lane j: bounds .s[j]), with the same floats and
 * operations, so the same verdicts: bit j of the result is lane j's, where bit j of
 * `valid` is set. One vector test instead of up to 16 scalar ones, for the blocks and
 * tiles of large boxes (the bars at 0.9c: 251 triangles take the whole screen). */
inline uint bounds_may_cover(__global const TriSetup* ts, float16 x_lo, float16 x_hi,
                             float16 y_lo, float16 y_hi, float16 r_lo, float16 r_hi, uint valid)
{
    int16 out = (int16)(0);
    for (int k = 0; k < 3; ++k) {
        float4 f = ts->edge[k];
        out |= EDGE_MISSES(f, max16, x_lo, x_hi, y_lo, y_hi, r_lo, r_hi);
    }
    return ~lane_mask(out) & valid;
}

/* bounds_may_cover on LANES entries of `table` (lane j: entry at.s[j]; the lanes not in
 * `valid` hold some valid entry). */
inline uint lanes_may_cover(__global const TriSetup* ts, __global const float8* table,
                            IntLanes at, uint valid)
{
    FloatLanes x_lo, x_hi, y_lo, y_hi, r_lo, r_hi;
    for (int j = 0; j < LANES; ++j) {
        float8 t = table[at.s[j]];
        x_lo.s[j] = t.s0, x_hi.s[j] = t.s1, y_lo.s[j] = t.s2, y_hi.s[j] = t.s3;
        r_lo.s[j] = t.s4, r_hi.s[j] = t.s5;
    }
    return bounds_may_cover(ts, x_lo.v, x_hi.v, y_lo.v, y_hi.v, r_lo.v, r_hi.v, valid);
}

/* The tiles of block (bx, by) inside the box (x_lo, y_lo, x_hi, y_hi) that triangle ts may
 * cover: bit 4 r + c for the block's row r, column c (row-major, a tile-by-tile walk's
 * order). block_lanes: per block its tiles' table entries transposed (6 x float16:
 * binning.py block_lanes), loaded as vectors rather than gathered tile by tile (count and
 * fill at the bars at 0.9c: a third of their time went to the gathers). */
inline uint block_tiles(__global const TriSetup* ts, int bx, int by, int4 box,
                        __global const float16* block_lanes, int blocks_x)
{
    int tx0 = bx * TILE_BLOCK, ty0 = by * TILE_BLOCK;
    uint inside = 0xffffu;                      /* (most blocks of a large box lie inside it) */
    if (tx0 < box.x || tx0 + TILE_BLOCK - 1 > box.z || ty0 < box.y ||
        ty0 + TILE_BLOCK - 1 > box.w) {
        inside = 0;
        for (int j = 0; j < LANES; ++j) {
            int tx = tx0 + j % TILE_BLOCK, ty = ty0 + j / TILE_BLOCK;
            bool in_box = tx >= box.x && tx <= box.z && ty >= box.y && ty <= box.w;
            inside |= (uint)in_box << j;
        }
    }
    __global const float16* t = block_lanes + 6 * (by * blocks_x + bx);
    return bounds_may_cover(ts, t[0], t[1], t[2], t[3], t[4], t[5], inside);
}

/* 16 floats from any address (a packed struct: an unaligned vector load, not PoCL's
 * vload16 call). */
typedef struct __attribute__((packed)) {
    float16 v;
} UnalignedFloat16;

inline float16 load_unaligned16(__global const float* p)
{
    return ((__global const UnalignedFloat16*)p)->v;
}

/* Blocks j0 .. j0 + LANES - 1 (of `count`, row-major, `width` a row) of the box's `blocks`
 * (first block column and row in x, y) that triangle ts may cover, as bits. A box as wide
 * as the grid (the bars' triangles that take the whole screen) holds consecutive blocks of
 * the grid, whose entries are loaded from the block planes (binning.py block_planes, one
 * plane of `planes` floats per entry) as vectors; the others are gathered block by block
 * from the table (the same floats either way). */
inline uint box_blocks(__global const TriSetup* ts, int4 blocks, int width, int count, int j0,
                       __global const float8* block_table, __global const float* block_planes,
                       int blocks_x, int planes)
{
    uint valid = count - j0 >= LANES ? 0xffffu : (1u << (count - j0)) - 1u;
    if (width == blocks_x) {
        __global const float* p = block_planes + blocks.y * blocks_x + j0;
        return bounds_may_cover(ts, load_unaligned16(p), load_unaligned16(p + planes),
                                load_unaligned16(p + 2 * planes), load_unaligned16(p + 3 * planes),
                                load_unaligned16(p + 4 * planes), load_unaligned16(p + 5 * planes),
                                valid);
    }
    IntLanes at;
    /* block j0 + j's column and row, stepped (no division per lane) */
    int row = j0 / width, column = j0 - row * width;
    for (int j = 0; j < LANES; ++j) {
        at.s[j] = j0 + j < count ? (blocks.y + row) * blocks_x + blocks.x + column
                                 : blocks.y * blocks_x + blocks.x;
        if (++column == width)
            column = 0, ++row;
    }
    return lanes_may_cover(ts, block_table, at, valid);
}

/* Bit j of the result: the j-th tile of a box of 2 to 64 tiles (row-major) may be covered. */
inline ulong tile_mask(__global const TriSetup* ts, int4 box, __global const float8* tile_table,
                       int tiles_x)
{
    ulong mask = 0;
    int j = 0;
    for (int ty = box.y; ty <= box.w; ++ty)
        for (int tx = box.x; tx <= box.z; ++tx, ++j) {
            float8 t = tile_table[ty * tiles_x + tx];
            if (tile_may_cover(ts, t.s0123, t.s45))
                mask |= (ulong)1 << j;
        }
    return mask;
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

/* Where a run goes: count_tiles adds its length to the tile's count (count != 0);
 * fill_tiles writes its triangles into the tile's list at one atomic's worth of the tile's
 * cursor, which scan_tiles started at the list's first entry. */
typedef struct {
    __global volatile int* count;
    __global volatile uint* cursor;
    __global uint* list;
    int capacity;
} TileLists;

inline void flush_run(TileRun* run, const TileLists* lists)
{
    if (run->length == 0)
        return;
    if (lists->count) {
        atomic_add(&lists->count[run->tile], run->length);
    } else {
        /* (uint: a cursor that starts at most at INT_MAX does not wrap; lists that long
         * overflow the capacity, and the host grows it or refuses) */
        long at = (long)atomic_add(&lists->cursor[run->tile], (uint)run->length);
        for (int n = 0; n < run->length; ++n)
            if (at + n < lists->capacity)
                lists->list[at + n] = run->tri[n];
    }
    run->length = 0;
}

inline void add_entry(TileRun* run, int tile, uint i, const TileLists* lists)
{
    if (tile != run->tile) {
        flush_run(run, lists);
        run->tile = tile;
    }
    run->tri[run->length++] = i;        /* (a triangle enters a tile once) */
}

/* Triangle i (slot k) into every tile of its box that it may cover; count and fill walk
 * the same tiles with the same tests. A box of up to 64 tiles: bit j of its tile mask
 * (written by count, read by fill) is its j-th tile (row-major). A larger box (long
 * triangles, and those that take the whole screen, which at 512x512 are 1,024 tiles) is
 * walked in blocks of TILE_BLOCK x TILE_BLOCK tiles, and only the tiles of the blocks it
 * may cover are tested: a block's bounds are the min and max of its tiles' entries, and
 * tile_may_cover's float products, sums and maxima only grow with the bounds, so a block it
 * rejects holds no tile it would keep. The tiles are those of the tile-by-tile test, bit for
 * bit. Its mask then holds a bit per block the box meets (row-major), where those are at
 * most 64; beyond, both kernels test the blocks. */
inline void bin_triangle(int k, uint i, __global const int4* tile_box,
                         __global const TriSetup* setup, __constant const View* view,
                         __global const float8* tile_table, __global const float8* block_table,
                         __global const float* block_planes, __global const float16* block_lanes,
                         __global ulong* tile_masks, bool counting, const TileLists* lists,
                         TileRun* run)
{
    __global const TriSetup* ts = &setup[i];
    int4 box = tile_box[k];
    int tiles_x = view->tiles_x;
    int nx = box.z - box.x + 1, ny = box.w - box.y + 1;
    if (nx <= 0 || ny <= 0)
        return;
    if (nx * ny == 1) {                 /* the box itself is conservative */
        add_entry(run, box.y * tiles_x + box.x, i, lists);
        return;
    }
    if (nx * ny <= 64) {
        ulong mask = counting ? tile_mask(ts, box, tile_table, tiles_x) : tile_masks[k];
        if (counting)
            tile_masks[k] = mask;
        /* its rows' bits in turn (nx of them a row) */
        ulong row_bits = nx >= 64 ? ~(ulong)0 : ((ulong)1 << nx) - 1;
        for (int row = box.y * tiles_x + box.x; mask != 0; mask = nx >= 64 ? 0 : mask >> nx,
             row += tiles_x)
            for (ulong left = mask & row_bits; left != 0; left &= left - 1)
                add_entry(run, row + (int)__builtin_ctzl(left), i, lists);
        return;
    }
    int blocks_x = (tiles_x + TILE_BLOCK - 1) / TILE_BLOCK;
    int blocks_y = (view->tiles_y + TILE_BLOCK - 1) / TILE_BLOCK;
    int4 blocks = box / TILE_BLOCK;     /* the blocks the box meets */
    int width = blocks.z - blocks.x + 1, count = width * (blocks.w - blocks.y + 1);
    bool kept = count <= 64;
    ulong mask = kept && !counting ? tile_masks[k] : 0;
    for (int j0 = 0; j0 < count; j0 += LANES) {
        uint covers = kept && !counting ? (uint)(mask >> j0) & 0xffffu
                      : box_blocks(ts, blocks, width, count, j0, block_table, block_planes,
                                   blocks_x, blocks_x * blocks_y + LANES);
        if (kept && counting)                   /* (then j0 < 64) */
            mask |= (ulong)covers << j0;
        int row0 = j0 / width, column0 = j0 - row0 * width;      /* block j0's */
        for (; covers != 0; covers &= covers - 1) {
            int column = column0 + __builtin_ctz(covers), row = row0;
            for (; column >= width; column -= width)
                ++row;
            int bx = blocks.x + column, by = blocks.y + row;
            /* its tiles in the box, row by row (the order of a tile-by-tile walk) */
            uint t = block_tiles(ts, bx, by, box, block_lanes, blocks_x);
            for (; t != 0; t &= t - 1) {
                int q = __builtin_ctz(t);
                add_entry(run, (by * TILE_BLOCK + q / TILE_BLOCK) * tiles_x + bx * TILE_BLOCK +
                          q % TILE_BLOCK, i, lists);
            }
        }
    }
    if (counting && kept)
        tile_masks[k] = mask;
}

/* Cluster c's slots [*first, *last) when some of its candidates are binned, else none. */
inline void binned_slots(__global const int* cluster_candidates, int c, int* first, int* last)
{
    int n = cluster_candidates[c];
    *first = c * CLUSTER;
    *last = *first + ((n & TB_CLUSTER_BINNED) ? (n & (TB_CLUSTER_BINNED - 1)) : 0);
}

/* count_tiles and fill_tiles: this work-item's share of the binned candidates, each into
 * its tiles (bin_triangle), in runs of LANES candidates. */
inline void bin_share(__global const int* candidates, __global const int* cluster_candidates,
                      __global const int4* tile_box, __global const TriSetup* setup,
                      __global const uchar* binned, __constant const View* view,
                      __global const float8* tile_table, __global const float8* block_table,
                      __global const float* block_planes, __global const float16* block_lanes,
                      __global ulong* tile_masks,
                      bool counting, const TileLists* lists)
{
    int c, end;
    cluster_share(view, &c, &end);
    for (; c < end; ++c) {
        int first, last;
        binned_slots(cluster_candidates, c, &first, &last);
        for (; first < last; first += LANES) {
            TileRun run = {-1, 0};
            /* count tests the edges of the triangles whose box holds 2 to 64 tiles: their
             * setups' edge lines asked for first, so that their misses overlap (at a
             * million triangles the setup buffer is far larger than the caches) */
            if (counting)
                for (int k = first; k < mini(first + LANES, last); ++k)
                    if (binned[k] == TB_BINNED) {
                        __global const char* edges = (__global const char*)&setup[candidates[k]];
                        __builtin_prefetch(edges);
                        __builtin_prefetch(edges + sizeof(float4) * 3 - 1);
                    }
            for (int k = first; k < mini(first + LANES, last); ++k)
                if (binned[k] == TB_BINNED)
                    bin_triangle(k, (uint)candidates[k], tile_box, setup, view, tile_table,
                                 block_table, block_planes, block_lanes, tile_masks, counting,
                                 lists, &run);
            flush_run(&run, lists);
        }
    }
}

__kernel void count_tiles(__global const int* candidates,
                          __global const int* cluster_candidates,
                          __global const int4* tile_box, __global const TriSetup* setup,
                          __global const uchar* binned, __constant const View* view,
                          __global const float8* tile_table, __global const float8* block_table,
                          __global const float* block_planes, __global const float16* block_lanes,
                          __global ulong* tile_masks, __global volatile int* tile_count)
{
    TileLists lists = {tile_count, 0, 0, 0};
    bin_share(candidates, cluster_candidates, tile_box, setup, binned, view, tile_table,
              block_table, block_planes, block_lanes, tile_masks, true, &lists);
}

/* chunks: (tile, first entry, end, 0), a tile's chunks one after another (raster takes
 * them in runs of one tile); totals: x = list entries, y = chunks; chunks beyond
 * chunk_capacity are not written. Each tile's fill cursor starts at its list's first entry,
 * and its count is left zeroed for the next pass (the host need not clear it:
 * BinningStage.run). */
__kernel void scan_tiles(__global int* tile_count, int tiles, __global uint* tile_cursor,
                         __global int4* chunks, int chunk_capacity, __global long* totals)
{
    long offset = 0;
    int n_chunks = 0;
    for (int t = 0; t < tiles; ++t) {
        int count = tile_count[t];
        tile_count[t] = 0;
        int base = (int)min(offset, (long)INT_MAX);
        tile_cursor[t] = (uint)base;
        for (int start = 0; start < count; start += CHUNK, ++n_chunks)
            if (n_chunks < chunk_capacity)
                chunks[n_chunks] = (int4)(t, base + start, base + min(start + CHUNK, count), 0);
        offset += count;
    }
    totals[0] = offset;
    totals[1] = n_chunks;
}

__kernel void fill_tiles(__global const int* candidates, __global const int* cluster_candidates,
                         __global const int4* tile_box, __global const TriSetup* setup,
                         __global const uchar* binned, __constant const View* view,
                         __global const float8* tile_table, __global const float8* block_table,
                         __global const float* block_planes, __global const float16* block_lanes,
                         __global ulong* tile_masks,
                         __global volatile uint* tile_cursor,
                         __global uint* tile_list, int capacity)
{
    TileLists lists = {0, tile_cursor, tile_list, capacity};
    bin_share(candidates, cluster_candidates, tile_box, setup, binned, view, tile_table,
              block_table, block_planes, block_lanes, tile_masks, false, &lists);
}
