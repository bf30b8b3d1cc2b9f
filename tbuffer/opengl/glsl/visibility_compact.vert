/* The desktop's compacted point path, vertex stage: one point per entry of the point list
 * (compact.comp: draw slot j, tile t), from the setup row of triangle T - 1 - j (storage
 * buffer, setup.comp), a square of side max(tile) + 0.5 pixels centred on the tile, as
 * visibility_points.vert's over a box. Every point is on the screen, so none reaches
 * llvmpipe's clipper (a draw where some do takes its slower path). */
layout(std430, binding = 0) readonly buffer SetupRows { vec4 rows[]; };
uniform int u_triangles;
in uvec2 a_point;

flat out vec4 v_edge0, v_edge1, v_edge2, v_den;
flat out float v_num;
flat out int v_tri;
flat out int v_overflow;        /* (visibility_points.vert's; 0 here) */

void main()
{
    uint row = ROW_VEC4S * a_point.x;
    v_tri = u_triangles - 1 - int(a_point.x);
    v_edge0 = rows[row], v_edge1 = rows[row + 1u], v_edge2 = rows[row + 2u];
    v_den = rows[row + 3u], v_num = rows[row + 5u].x;
    v_overflow = 0;
    vec4 b = point_tile(rows[row + 4u], int(a_point.y));
    vec2 size = b.zw - b.xy;
    gl_PointSize = max(size.x, size.y) + 0.5;
    gl_Position = vec4((b.xy + b.zw) / u_size - 1.0, 0.0, 1.0);
}
