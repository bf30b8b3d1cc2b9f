/* The desktop's compacted point path, vertex stage: one point per row of the index list
 * (renderer.py _compacted_points: a triangle's row, or one of its tiles'; tb_compact.glsl),
 * fetched as attributes, a square of side max(box) + 0.5 pixels over the row's box
 * (tb_compact.glsl point_start: along the box's shorter side placed on llvmpipe's 4 x 4
 * blocks). Every point is on the screen, so none reaches llvmpipe's
 * clipper (a draw where some do takes its slower path). */
uniform int u_triangles;
in vec4 a_edge0, a_edge1, a_edge2, a_den, a_box;
in float a_num;
in float a_slot;

flat out vec4 v_edge0, v_edge1, v_edge2, v_den;
flat out float v_num;
flat out int v_tri;
flat out int v_overflow;        /* (visibility_points.vert's; 0 here) */

void main()
{
    v_tri = u_triangles - 1 - int(a_slot);
    v_edge0 = a_edge0, v_edge1 = a_edge1, v_edge2 = a_edge2, v_den = a_den, v_num = a_num;
    v_overflow = 0;
    vec2 size = a_box.zw - a_box.xy;
    float side = max(size.x, size.y);
    gl_PointSize = side + 0.5;
    gl_Position = vec4((2.0 * point_start(a_box) + side) / u_size - 1.0, 0.0, 1.0);
}
