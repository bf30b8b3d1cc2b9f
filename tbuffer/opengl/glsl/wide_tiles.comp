/* The desktop's tiles of wide boxes (renderer.py _compacted_points), a compute pass: one
 * work group per triangle whose box is wider than TB_POINT_BOX (draw slot slots[w]), its
 * invocations looping over the box's tiles (tb_compact.glsl) with the conservative edge
 * test of cl/binning.cl, first on blocks of tiles. TB_WRITE 0 counts the tiles kept;
 * TB_WRITE 1 writes a row for each (the triangle's, with the tile for its box) from row
 * first[w] on, in any order within the triangle: its tiles are disjoint on whole pixels,
 * and where two points' squares overlap they give the same fragments of one triangle, so
 * the image does not depend on it. */
layout(local_size_x = TB_GROUP_SIZE) in;
#if TB_WRITE
layout(std430, binding = 0) buffer SetupRows { vec4 rows[]; };
layout(std430, binding = 3) readonly buffer FirstRows { uint first[]; };
#else
layout(std430, binding = 0) readonly buffer SetupRows { vec4 rows[]; };
#endif
layout(std430, binding = 1) readonly buffer WideSlots { uint slots[]; };
layout(std430, binding = 2) buffer TileCounts { uint kept[]; };    /* zeroed by the host */
uniform int u_wide;

/* The conservative edge test (tb_tiles.glsl) of the tile of pixels with borders b
 * (point_tile's) */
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
    vec4 box = rows[row + 4u], e0 = rows[row], e1 = rows[row + 1u], e2 = rows[row + 2u];
    ivec2 grid = point_grid(box);
    /* the tiles in blocks of TB_TILE_SPLIT x TB_TILE_SPLIT, each block tested first: a
     * block the test rules out holds no pixel the exact test keeps */
    ivec2 blocks = (grid + TB_TILE_SPLIT - 1) / TB_TILE_SPLIT;
    uint count = 0u;
    for (int c = int(gl_LocalInvocationID.x); c < blocks.x * blocks.y; c += TB_GROUP_SIZE) {
        ivec2 lo = TB_TILE_SPLIT * ivec2(c % blocks.x, c / blocks.x);
        ivec2 hi = min(lo + TB_TILE_SPLIT, grid);
        vec4 block = vec4(point_tile(box, lo.y * grid.x + lo.x).xy,
                          point_tile(box, (hi.y - 1) * grid.x + hi.x - 1).zw);
        if (!tile_kept(block, e0, e1, e2))
            continue;
        for (int y = lo.y; y < hi.y; y++)
            for (int x = lo.x; x < hi.x; x++) {
                int t = y * grid.x + x;
                if (tile_kept(point_tile(box, t), e0, e1, e2)) {
#if TB_WRITE
                    uint out_row = ROW_VEC4S * (first[w] + atomicAdd(kept[w], 1u));
                    rows[out_row] = e0, rows[out_row + 1u] = e1, rows[out_row + 2u] = e2;
                    rows[out_row + 3u] = rows[row + 3u], rows[out_row + 4u] = point_tile(box, t);
                    rows[out_row + 5u] = rows[row + 5u];
#else
                    count++;
#endif
                }
            }
    }
#if !TB_WRITE
    if (count != 0u)
        atomicAdd(kept[w], count);
#endif
}
