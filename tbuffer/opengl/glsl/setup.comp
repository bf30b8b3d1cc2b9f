/* The desktop's triangle setup (renderer.py _compacted_points), a compute pass: one
 * invocation per draw slot j, the setup of triangle T - 1 - j (tb_setup.glsl: the points
 * are drawn from the last triangle to the first, so ties keep the larger index), its row
 * j (tb_compact.glsl), how many points it needs (0: dropped, or splatted) and the window
 * bounds its points (or its splat) can reach (the host's bound on the pixels the
 * visibility pass writes: renderer.py drawn_bounds). With TB_SPLAT a trimmed box is not
 * drawn: its exact tests here put their emission keys into the splat image (covered_box),
 * and splat_ties.comp gives each pixel the larger index of a tie. */
layout(local_size_x = TB_GROUP_SIZE) in;
layout(std430, binding = 0) writeonly buffer SetupRows { vec4 rows[]; };
layout(std430, binding = 1) writeonly buffer PointCounts { uint counts[]; };
layout(std430, binding = 2) writeonly buffer PointReach { vec4 reach[]; };

void main()
{
    uint j = invocation_index();
    if (j >= uint(u_triangles))
        return;
    TriangleSetup ts = setup_triangle(u_triangles - 1 - int(j));
    /* a box of at most TB_TRIM_PIXELS pixel centres is shrunk to those its triangle
     * covers (covered_box), all 0 where none (the triangle is dropped) */
    vec2 size = ts.box.zw - ts.box.xy;
    bool trimmed = ts.box.z > ts.box.x && size.x * size.y <= float(TB_TRIM_PIXELS);
    if (trimmed)
        ts.box = covered_box(ts.box, ts.edge0, ts.edge1, ts.edge2, ts.den, ts.num);
    bool kept = ts.box.z > ts.box.x;
    size = ts.box.zw - ts.box.xy;
    /* a trimmed box of at most TB_SPLAT_PIXELS centres is splatted, not drawn */
    bool splat = TB_SPLAT != 0 && trimmed && kept && size.x * size.y <= float(TB_SPLAT_PIXELS);
    bool contender = false;
#if TB_SPLAT
    if (splat)
        contender = splat_box(ts.box, ts.edge0, ts.edge1, ts.edge2, ts.den, ts.num);
#endif
    uint row = ROW_VEC4S * j;
    rows[row] = ts.edge0, rows[row + 1u] = ts.edge1, rows[row + 2u] = ts.edge2;
    rows[row + 3u] = ts.den, rows[row + 4u] = ts.box;
    /* (j exact: T < 2^24; z: 1 splatted) */
    rows[row + 5u] = vec4(ts.num, float(j), splat ? 1.0 : 0.0, 0.0);
    ivec2 grid = point_grid(ts.box);
    counts[j] = !kept ? 0u : !splat ? uint(grid.x * grid.y) : contender ? SPLAT_CONTENDER : 0u;
    /* a point is a square of side max(box sides) + 0.5 centred on its box
     * (visibility_compact.vert), past a box that is not square; a tile's (wide_tiles.comp)
     * past the box by at most half a tile; a splat keeps to its box. A dropped box reaches
     * nothing (empty bounds). */
    size = ts.box.zw - ts.box.xy;
    float past = splat ? 0.0
               : (grid.x * grid.y > 1 ? 0.5 * float(TB_POINT_TILE) : 0.5 * abs(size.x - size.y))
                 + 0.25;
    reach[j] = kept ? vec4(ts.box.xy - past, ts.box.zw + past)
                    : vec4(3.0e38, 3.0e38, -3.0e38, -3.0e38);
}
