/* The desktop's compacted point path (renderer.py _compacted_points: GL 4.3 compute
 * shaders, which WebGL2 lacks). A kept triangle is drawn as a point over its box, or,
 * where some box in the frame is wider than TB_POINT_BOX pixels, every kept triangle as a
 * quad over its box (visibility_tiles.vert), a wide box as quads over its tiles of
 * TB_POINT_TILE pixels a side that the conservative tile test (tb_tiles.glsl) keeps
 * (wide_tiles.comp). Each triangle is a row of ROW_VEC4S vec4s in one buffer
 * (setup.comp), which the points' draw fetches as vertex attributes by an index list in
 * draw order, the quads' draw from the buffer by a list of (draw slot, tile): edge0,
 * edge1, edge2, den, the box, (num, draw slot, 0, 0). */
#define ROW_VEC4S 6

/* Whether a box is drawn as tiles (wider than TB_POINT_BOX pixels); setup.comp flags its
 * count of tiles with WIDE_BOX */
#define WIDE_BOX 0x80000000u
bool box_is_wide(vec4 box)
{
    vec2 size = box.zw - box.xy;
    return max(size.x, size.y) > float(TB_POINT_BOX);
}

/* Where a box's grid of tiles starts: its first pixel, or (TB_SCISSORED: every box tiled
 * on the image's tiles, the scissor rectangles of visibility_tiles.vert) the first pixel
 * of the image's tile it starts in */
vec2 grid_origin(vec4 box)
{
#ifdef TB_SCISSORED
    return float(TB_POINT_TILE) * floor(box.xy / float(TB_POINT_TILE));
#else
    return box.xy;
#endif
}

/* Tile t of the grid from grid_origin (row by row), within the box */
vec4 grid_tile(vec4 box, int t)
{
    vec2 origin = grid_origin(box);
    int columns = int(ceil((box.z - origin.x) / float(TB_POINT_TILE)));
    vec2 lo = origin + float(TB_POINT_TILE) * vec2(t % columns, t / columns);
    return vec4(max(lo, box.xy), min(lo + float(TB_POINT_TILE), box.zw));
}

/* The tiles a side of a box's grid: (1, 1) for a box drawn whole */
ivec2 point_grid(vec4 box)
{
#ifndef TB_SCISSORED
    if (!box_is_wide(box))
        return ivec2(1);
#endif
    return ivec2(ceil((box.zw - grid_origin(box)) / float(TB_POINT_TILE)));
}

/* Tile t of the box's grid (row by row), its borders as the box's: x_lo, y_lo, x_hi + 1,
 * y_hi + 1 (window coordinates of whole pixels); the box itself when drawn whole */
vec4 point_tile(vec4 box, int t)
{
    return box_is_wide(box) ? grid_tile(box, t) : box;
}

/* Where the point over a row's box (borders as point_tile's) starts: its square of side
 * max(box sides) + 0.5 spans [start - 0.25, start + side + 0.25] on each axis, so it holds
 * `side` pixel centres a side, from pixel `start` on. Along the box's longer side that is
 * the box; along the shorter one the square must hold the box's centres and is otherwise
 * free: it starts at a multiple of 4 where it can (llvmpipe shades whole 4 x 4 blocks, and
 * every block a point's centres reach costs its fragment shader on all 16 lanes), and stays
 * within the image where the image is large enough. The centres outside the box are
 * discarded by the exact test, as before; a box's point reaches at most side - (box side)
 * pixels past it (setup.comp's reach). */
vec2 point_start(vec4 box)
{
    vec2 size = box.zw - box.xy;
    float side = max(size.x, size.y);
    vec2 lo = max(box.zw - side, 0.0), hi = min(box.xy, u_size - side);
    vec2 aligned = 4.0 * ceil(lo * 0.25);
    vec2 start = mix(lo, aligned, lessThanEqual(aligned, hi));
    /* (an image narrower than the square: centred on the box) */
    return mix(start, box.xy + 0.5 * (size - side), greaterThan(lo, hi));
}

#ifdef TB_COMPUTE
#ifndef TB_HITS
#define TB_HITS 1
#endif
/* The box (borders as a point_tile's) shrunk to the pixel centres in it where
 * visibility.frag's exact test passes (tb_common.glsl exact_hit, r as pixel_r.comp's), all
 * 0 where none does: the draw discards outside those centres anyway, so the image is the
 * same from fewer and smaller points (llvmpipe's cost is per point and per 4 x 4 block).
 * As the page's tbufferTrimRows. hits: the first TB_HITS centres that pass, (bits of s,
 * pixel y * width + x) each ((0, 0) past the last), and passed: how many pass (setup.comp's
 * merged hits: a triangle with at most TB_HITS is not drawn). */
vec4 covered_box(vec4 box, vec4 edge0, vec4 edge1, vec4 edge2, vec4 den, float num,
                 out uvec2 hits[TB_HITS], out int passed)
{
    for (int h = 0; h < TB_HITS; ++h)
        hits[h] = uvec2(0u);
    passed = 0;
    vec2 lo = box.zw, hi = box.xy - 1.0;
    /* one loop over the centres, row by row: the SIMD lanes of a group then loop as often
     * as the group's largest box has centres, not its widest times its tallest */
    float x = box.x, y = box.y;
    int centres = int((box.z - box.x) * (box.w - box.y));
    for (int k = 0; k < centres; ++k) {
        float s;
        if (exact_hit(edge0, edge1, edge2, den, num, x, y, pixel_r(x, y), s)) {
            lo = min(lo, vec2(x, y)), hi = max(hi, vec2(x, y));
            uvec2 hit = uvec2(floatBitsToUint(s), uint(y) * uint(u_size.x) + uint(x));
            for (int h = 0; h < TB_HITS; ++h)       /* (constant indices: no local array) */
                hits[h] = passed == h ? hit : hits[h];
            passed += 1;
        }
        bool row_done = x + 1.0 >= box.z;
        x = row_done ? box.x : x + 1.0;
        y = row_done ? y + 1.0 : y;
    }
    return lo.x <= hi.x ? vec4(lo, hi + 1.0) : vec4(0.0);
}

/* The index of global invocation (x, y) of a compute dispatch that may need two
 * dimensions (renderer.py dispatch: at most 65535 groups a side) */
uint invocation_index()
{
    return gl_GlobalInvocationID.y * (gl_NumWorkGroups.x * uint(TB_GROUP_SIZE)) +
           gl_GlobalInvocationID.x;
}
#endif
