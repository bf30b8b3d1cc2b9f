/* The desktop's compacted point path (renderer.py _compacted_points: GL 4.3 compute
 * shaders, which WebGL2 lacks). A kept triangle is drawn as points: one over its box, or,
 * where the box is wider than TB_POINT_BOX pixels, one per tile of TB_POINT_TILE pixels
 * a side that the conservative tile test (tb_tiles.glsl) keeps (wide_tiles.comp). Each
 * point is a row of ROW_VEC4S vec4s in one buffer, which the draw fetches as vertex
 * attributes by an index list in draw order: edge0, edge1, edge2, den, the box (or the
 * tile's, in the same form), (num, draw slot, 0, 0). Rows 0..T-1 are the
 * triangles' (setup.comp), the tiles' follow. */
#define ROW_VEC4S 6

/* The tiles a side of a box's grid: (1, 1) for a box drawn whole */
ivec2 point_grid(vec4 box)
{
    vec2 size = box.zw - box.xy;
    return max(size.x, size.y) <= float(TB_POINT_BOX) ? ivec2(1)
                                                      : ivec2(ceil(size / float(TB_POINT_TILE)));
}

/* Tile t of the box's grid (row by row), its borders as the box's: x_lo, y_lo, x_hi + 1,
 * y_hi + 1 (window coordinates of whole pixels); the box itself when drawn whole */
vec4 point_tile(vec4 box, int t)
{
    ivec2 grid = point_grid(box);
    if (grid == ivec2(1))
        return box;
    int columns = grid.x;
    vec2 lo = box.xy + float(TB_POINT_TILE) * vec2(t % columns, t / columns);
    return vec4(lo, min(lo + float(TB_POINT_TILE), box.zw));
}

#ifdef TB_COMPUTE
/* The index of global invocation (x, y) of a compute dispatch that may need two
 * dimensions (renderer.py dispatch: at most 65535 groups a side) */
uint invocation_index()
{
    return gl_GlobalInvocationID.y * (gl_NumWorkGroups.x * uint(TB_GROUP_SIZE)) +
           gl_GlobalInvocationID.x;
}
#endif
