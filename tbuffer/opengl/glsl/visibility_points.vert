/* The visibility pass's point path (most triangles cover a pixel or a few): one vertex
 * per triangle, which sets the triangle up (tb_setup.glsl) and draws it as one point, a
 * square of side max(box) + 0.5 pixels centred on its box: the box's borders are whole
 * pixels, so the square's edges lie a quarter pixel beyond the outer pixel centres (no
 * rasterization tie) and it covers only the box's pixels along its longer side. Vertices run from the last
 * triangle to the first, so ties keep the larger index, as on the quad path. A triangle
 * whose box is wider than u_point_max instead marks pixel (0, 0) (v_overflow): the host
 * then draws the frame with the quad path (setup.vert, visibility.vert). */
uniform float u_point_max;

flat out vec4 v_edge0, v_edge1, v_edge2, v_den;
flat out float v_num;
flat out int v_tri;
flat out int v_overflow;

void main()
{
    v_tri = u_triangles - 1 - gl_VertexID;
    TriangleSetup ts = setup_triangle(v_tri);
    v_edge0 = ts.edge0, v_edge1 = ts.edge1, v_edge2 = ts.edge2, v_den = ts.den, v_num = ts.num;
    v_overflow = 0;
    vec2 size = ts.box.zw - ts.box.xy;
    float side = max(size.x, size.y) + 0.5;
    gl_PointSize = 1.0;
    if (!(size.x > 0.0)) {                              /* dropped (its box is all 0) */
        gl_Position = vec4(-2.0, -2.0, 0.0, 1.0);
    } else if (side > u_point_max) {
        v_overflow = 1;
        gl_Position = vec4(1.0 / u_size - 1.0, 0.0, 1.0);   /* pixel (0, 0)'s centre */
    } else {
        gl_PointSize = side;
        gl_Position = vec4((ts.box.xy + ts.box.zw) / u_size - 1.0, 0.0, 1.0);
    }
}
