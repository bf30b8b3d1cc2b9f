/* The T-Buffer's visibility pass, vertex stage: one instance per triangle, from its row of
 * the setup pass (setup.vert, per instance), as TB_TILE_GRID^2 cells of two triangles each
 * (6 vertices a cell). A triangle draws its dilated image (cell 0's first triangle) or a
 * quad over its conservative box (cell 0); one whose box is wider than TILE_MIN draws the
 * box as a grid of TB_TILE_GRID x TB_TILE_GRID tiles instead, and collapses each tile that
 * cl/binning.cl's conservative edge test (tile_may_cover, ported here) proves it cannot
 * cover: at 0.9c the bars' long triangles take the whole screen, and the exact test
 * (visibility.frag) then runs on their tiles alone. The tiles partition the box on whole
 * pixels, so each pixel still gets at most one fragment per triangle. Unused cells collapse.
 * Instances run from the last triangle to the first: the depth compare is strict
 * (GL_GREATER), so of two equal keys the first drawn, the larger index, stays, as in the
 * OpenCL key's tie-break. */
#ifndef TB_TILE_GRID
#define TB_TILE_GRID 1      /* renderer.py tile_grid; the WebGL page: 1 */
#endif
#ifndef TILE_MIN
#define TILE_MIN 64.0       /* pixels: a box this wide or narrower is drawn whole
                             * (renderer.py TILE_MIN) */
#endif

uniform int u_triangles;

in vec4 a_edge0, a_edge1, a_edge2, a_den, a_box, a_corners, a_corner2;
in float a_num;

flat out vec4 v_edge0, v_edge1, v_edge2, v_den;
flat out float v_num;
flat out int v_tri;
flat out int v_overflow;        /* (visibility_points.vert's; 0 here) */

void main()
{
    v_edge0 = a_edge0, v_edge1 = a_edge1, v_edge2 = a_edge2, v_den = a_den, v_num = a_num;
    v_tri = u_triangles - 1 - gl_InstanceID;
    v_overflow = 0;
    int cell = gl_VertexID / 6, k = gl_VertexID - 6 * cell;
    int quad = k < 3 ? k : 6 - k;           /* the quad's corners: 0 1 2, 3 2 1 */
    vec2 corner = vec2(0.0);
    bool drawn = false;                     /* false: the cell collapses (off screen) */
    vec2 size = a_box.zw - a_box.xy;
    if (a_corner2.z != 0.0) {               /* the dilated image */
        drawn = cell == 0 && k < 3;
        if (drawn)
            corner = k == 0 ? a_corners.xy : k == 1 ? a_corners.zw : a_corner2.xy;
    } else if (max(size.x, size.y) <= TILE_MIN) {
        drawn = cell == 0;
        if (drawn)
            corner = vec2((quad & 1) != 0 ? a_box.z : a_box.x, (quad & 2) != 0 ? a_box.w : a_box.y);
    } else {                                /* a tile of the box's grid */
        vec2 step = ceil(size / float(TB_TILE_GRID));
        vec2 lo = a_box.xy + step * vec2(cell % TB_TILE_GRID, cell / TB_TILE_GRID);
        vec2 hi = min(lo + step, a_box.zw);
        if (lo.x < a_box.z && lo.y < a_box.w) {
            vec4 tile = vec4(lo.x, hi.x - 1.0, lo.y, hi.y - 1.0);   /* pixel indices */
            if (tile_may_cover(tile, a_edge0, a_edge1, a_edge2)) {
                drawn = true;
                corner = vec2((quad & 1) != 0 ? hi.x : lo.x, (quad & 2) != 0 ? hi.y : lo.y);
            }
        }
    }
    gl_Position = !drawn ? vec4(-2.0, -2.0, 0.0, 1.0)
                                   : vec4(corner / u_size * 2.0 - 1.0, 0.0, 1.0);
}
