/* The desktop's triangle setup (renderer.py _compacted_points), a compute pass: one
 * invocation per draw slot j, the setup of triangle T - 1 - j (tb_setup.glsl: the points
 * are drawn from the last triangle to the first, so ties keep the larger index), its row
 * j (tb_compact.glsl; only where it is drawn), how many points it needs (0: dropped, or
 * merged), the window bounds its points can reach (the host's bound on the pixels the
 * draw writes: renderer.py drawn_bounds), and under TB_SINGLES, where at most TB_HITS
 * centres of its trimmed box pass the exact test, those centres and their hit distances
 * (the host takes the best hit of each pixel instead of drawing the triangle, and the
 * resolve pass the drawn key or that hit: renderer.py _merge_hits). */
layout(local_size_x = TB_GROUP_SIZE) in;
layout(std430, binding = 0) writeonly buffer SetupRows { vec4 rows[]; };
layout(std430, binding = 1) writeonly buffer PointCounts { uint counts[]; };
layout(std430, binding = 2) writeonly buffer PointReach { vec4 reach[]; };
#if TB_SINGLES
layout(std430, binding = 3) writeonly buffer Singles { uvec2 singles[]; };  /* TB_HITS a
                  * triangle: (bits of s, pixel y * width + x) of a merged hit, (0, 0) else */
#endif

/* A box of at most TB_TRIM_PIXELS pixel centres shrunk to those its triangle covers
 * (tb_compact.glsl covered_box), all 0 where none (the triangle is dropped); hits and
 * passed as covered_box's (passed 0: not trimmed) */
vec4 trimmed_box(TriangleSetup ts, out uvec2 hits[TB_HITS], out int passed)
{
    vec2 size = ts.box.zw - ts.box.xy;
    if (ts.box.z > ts.box.x && size.x * size.y <= float(TB_TRIM_PIXELS))
        return covered_box(ts.box, ts.edge0, ts.edge1, ts.edge2, ts.den, ts.num, hits, passed);
    for (int h = 0; h < TB_HITS; ++h)
        hits[h] = uvec2(0u);
    passed = 0;
    return ts.box;
}

void main()
{
    uint j = invocation_index();
    if (j >= uint(u_triangles))
        return;
    TriangleSetup ts = setup_triangle(u_triangles - 1 - int(j));
    uvec2 hits[TB_HITS];
    int passed;
    ts.box = trimmed_box(ts, hits, passed);
    ivec2 grid = point_grid(ts.box);
    bool wide = box_is_wide(ts.box);
    uint count = ts.box.z > ts.box.x ? uint(grid.x * grid.y) | (wide ? WIDE_BOX : 0u)
                                     : 0u;                      /* (a dropped box is 0) */
#if TB_SINGLES
    /* at most TB_HITS centres pass: their keys are known, no point drawn */
    bool merged = passed > 0 && passed <= TB_HITS;
    for (int h = 0; h < TB_HITS; ++h)
        singles[uint(TB_HITS) * j + uint(h)] = merged ? hits[h] : uvec2(0u);
    if (merged)
        count = 0u;
#endif
    counts[j] = count;
    /* the row only where it is drawn: llvmpipe stores a storage buffer lane by lane, and
     * skips the lanes a branch leaves out */
    if (count > 0u) {
        uint row = ROW_VEC4S * j;
        rows[row] = ts.edge0, rows[row + 1u] = ts.edge1, rows[row + 2u] = ts.edge2;
        rows[row + 3u] = ts.den, rows[row + 4u] = ts.box;
        rows[row + 5u] = vec4(ts.num, float(j), 0.0, 0.0);    /* (exact: T < 2^24) */
    }
    /* a point is a square of side max(box sides) + 0.5 over its box (tb_compact.glsl
     * point_start), up to the difference of the box's sides past it; a quad
     * (visibility_tiles.vert: a wide box's tiles, and in such a frame every box) a
     * quarter pixel. A dropped box reaches nothing (empty bounds). */
    vec2 size = ts.box.zw - ts.box.xy;
    float past = (wide ? 0.0 : abs(size.x - size.y)) + 0.25;
    reach[j] = ts.box.z > ts.box.x ? vec4(ts.box.xy - past, ts.box.zw + past)
                                   : vec4(3.0e38, 3.0e38, -3.0e38, -3.0e38);
}
