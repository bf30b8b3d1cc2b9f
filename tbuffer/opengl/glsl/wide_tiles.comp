/* The desktop's tiles of wide boxes (renderer.py _visibility_compacted), a compute pass:
 * one work group per triangle whose box is wider than TB_POINT_BOX (draw slot
 * slots[w]), its invocations looping over the box's tiles (tb_compact.glsl) with the
 * conservative edge test of cl/binning.cl. TB_WRITE 0 counts the tiles kept; TB_WRITE 1
 * writes them, (draw slot, tile), from points[first[w]] on, in any order within the
 * triangle: its tiles are disjoint on whole pixels, and where two points' squares overlap
 * they give the same fragments of one triangle, so the image does not depend on it. */
layout(local_size_x = TB_GROUP_SIZE) in;
layout(std430, binding = 0) readonly buffer SetupRows { vec4 rows[]; };
layout(std430, binding = 1) readonly buffer WideSlots { uint slots[]; };
layout(std430, binding = 2) buffer TileCounts { uint kept[]; };    /* zeroed by the host */
#if TB_WRITE
layout(std430, binding = 3) readonly buffer FirstPoints { uint first[]; };
layout(std430, binding = 4) writeonly buffer Points { uvec2 points[]; };
#endif
uniform int u_wide;

void main()
{
    uint w = gl_WorkGroupID.y * gl_NumWorkGroups.x + gl_WorkGroupID.x;
    if (w >= uint(u_wide))
        return;
    uint j = slots[w], row = ROW_VEC4S * j;
    vec4 box = rows[row + 4u], e0 = rows[row], e1 = rows[row + 1u], e2 = rows[row + 2u];
    ivec2 grid = point_grid(box);
    uint count = 0u;
    for (int t = int(gl_LocalInvocationID.x); t < grid.x * grid.y; t += TB_GROUP_SIZE) {
        vec4 b = point_tile(box, t);
        vec4 tile = vec4(b.x, b.z - 1.0, b.y, b.w - 1.0);          /* pixel indices */
        vec2 r = tile_r(tile);
        if (edge_may_cover(e0, tile, r) && edge_may_cover(e1, tile, r) &&
            edge_may_cover(e2, tile, r)) {
#if TB_WRITE
            points[first[w] + atomicAdd(kept[w], 1u)] = uvec2(j, uint(t));
#else
            count++;
#endif
        }
    }
#if !TB_WRITE
    if (count != 0u)
        atomicAdd(kept[w], count);
#endif
}
