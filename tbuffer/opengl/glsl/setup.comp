/* The desktop's triangle setup (renderer.py _compacted_points), a compute pass: one
 * invocation per draw slot j, the setup of triangle T - 1 - j (tb_setup.glsl: the points
 * are drawn from the last triangle to the first, so ties keep the larger index), its row
 * j (tb_compact.glsl) and how many points it needs (0: dropped). */
layout(local_size_x = TB_GROUP_SIZE) in;
layout(std430, binding = 0) writeonly buffer SetupRows { vec4 rows[]; };
layout(std430, binding = 1) writeonly buffer PointCounts { uint counts[]; };

void main()
{
    uint j = invocation_index();
    if (j >= uint(u_triangles))
        return;
    TriangleSetup ts = setup_triangle(u_triangles - 1 - int(j));
    uint row = ROW_VEC4S * j;
    rows[row] = ts.edge0, rows[row + 1u] = ts.edge1, rows[row + 2u] = ts.edge2;
    rows[row + 3u] = ts.den, rows[row + 4u] = ts.box;
    rows[row + 5u] = vec4(ts.num, float(j), 0.0, 0.0);    /* (exact: T < 2^24) */
    ivec2 grid = point_grid(ts.box);
    counts[j] = ts.box.z > ts.box.x ? uint(grid.x * grid.y) : 0u;    /* (a dropped box is 0) */
}
