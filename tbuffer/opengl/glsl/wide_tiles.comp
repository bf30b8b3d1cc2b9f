/* The desktop's tiles of wide boxes (renderer.py _compacted_points), a compute pass: one
 * work group per triangle whose box is wider than TB_POINT_BOX (draw slot slots[w]). Its
 * invocations loop over the box's tiles (tb_compact.glsl) with the conservative edge test
 * (tb_tiles.glsl), first on blocks of tiles, count the tiles kept (kept[w]) and list their
 * numbers from tiles[grid_first[w]] on (grid_first: the prefix sums of the boxes' grids),
 * which the host turns into the draw's (slot, tile) list (visibility_tiles.vert). Within a
 * triangle the order is any: its tiles are disjoint on whole pixels. */
layout(local_size_x = TB_GROUP_SIZE) in;
layout(std430, binding = 0) readonly buffer SetupRows { vec4 rows[]; };
layout(std430, binding = 1) readonly buffer WideSlots { uint slots[]; };
layout(std430, binding = 2) buffer TileCounts { uint kept[]; };    /* zeroed by the host */
layout(std430, binding = 3) writeonly buffer TileList { uint tiles[]; };
layout(std430, binding = 4) readonly buffer GridFirst { uint grid_first[]; };
uniform int u_wide;
#if TB_TILE_SPLIT * TB_TILE_SPLIT > 32
#error "a block's kept tiles are a 32-bit mask: TB_TILE_SPLIT is at most 5"
#endif

/* The conservative edge test of the tile of pixels with borders b (point_tile's) */
bool tile_kept(vec4 b, vec4 e0, vec4 e1, vec4 e2)
{
    return tile_may_cover(vec4(b.x, b.z - 1.0, b.y, b.w - 1.0), e0, e1, e2);  /* indices */
}

void main()
{
    uint w = gl_WorkGroupID.y * gl_NumWorkGroups.x + gl_WorkGroupID.x;
    if (w >= uint(u_wide))
        return;
    uint j = slots[w], row = ROW_VEC4S * j;
    vec4 box = rows[row + 4u];
    vec4 e0 = rows[row], e1 = rows[row + 1u], e2 = rows[row + 2u];
    ivec2 grid = point_grid(box);
    /* the tiles in blocks of TB_TILE_SPLIT x TB_TILE_SPLIT, each block tested first: a
     * block the test rules out holds no pixel the exact test keeps */
    ivec2 blocks = (grid + TB_TILE_SPLIT - 1) / TB_TILE_SPLIT;
    for (int c = int(gl_LocalInvocationID.x); c < blocks.x * blocks.y; c += TB_GROUP_SIZE) {
        ivec2 lo = TB_TILE_SPLIT * ivec2(c % blocks.x, c / blocks.x);
        ivec2 hi = min(lo + TB_TILE_SPLIT, grid);
        vec4 block = vec4(point_tile(box, lo.y * grid.x + lo.x).xy,
                          point_tile(box, (hi.y - 1) * grid.x + hi.x - 1).zw);
        if (!tile_kept(block, e0, e1, e2))
            continue;
        uint mask = 0u;                             /* the block's kept tiles, row by row */
        for (int y = lo.y; y < hi.y; y++)
            for (int x = lo.x; x < hi.x; x++)
                if (tile_kept(point_tile(box, y * grid.x + x), e0, e1, e2))
                    mask |= 1u << ((y - lo.y) * TB_TILE_SPLIT + x - lo.x);
        if (mask == 0u)
            continue;
        uint at = grid_first[w] + atomicAdd(kept[w], uint(bitCount(mask)));
        for (; mask != 0u; mask &= mask - 1u) {         /* one atomic a block, not a tile */
            int bit = findLSB(mask);
            tiles[at++] = uint((lo.y + bit / TB_TILE_SPLIT) * grid.x + lo.x + bit % TB_TILE_SPLIT);
        }
    }
}
