/* The desktop's tiles of wide boxes (renderer.py _compacted_points), a compute pass: one
 * work group per triangle whose box is wider than TB_POINT_BOX (draw slot slots[w]). Its
 * invocations loop over the box's tiles (tb_compact.glsl) with the conservative edge test
 * (tb_tiles.glsl), a tile an invocation, count the tiles kept (kept[w]) and list their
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
    /* a tile an invocation (the 64 px tiles of a 512 px image: one pass of a group) */
    for (int t = int(gl_LocalInvocationID.x); t < grid.x * grid.y; t += TB_GROUP_SIZE) {
        if (tile_kept(point_tile(box, t), e0, e1, e2))
            tiles[grid_first[w] + atomicAdd(kept[w], 1u)] = uint(t);
    }
}
