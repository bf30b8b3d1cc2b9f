/* The setup pass of the quad path: tb_setup.glsl's setup_triangle, one vertex per
 * triangle, out through transform feedback (the rasterizer off). Vertex j sets up triangle
 * T - 1 - j: the visibility pass draws the rows in order, from the last triangle to the
 * first (visibility.vert). */
out vec4 t_edge0, t_edge1, t_edge2, t_den;
out vec4 t_box;
out float t_num;
out vec4 t_corners;
out vec4 t_corner2;

void main()
{
    TriangleSetup ts = setup_triangle(u_triangles - 1 - gl_VertexID);
    t_edge0 = ts.edge0, t_edge1 = ts.edge1, t_edge2 = ts.edge2, t_den = ts.den;
    t_num = ts.num, t_box = ts.box, t_corners = ts.corners, t_corner2 = ts.corner2;
    gl_Position = vec4(0.0);
}
