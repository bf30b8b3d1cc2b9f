/* The T-Buffer's visibility pass, vertex stage: one instance per triangle, a quad (a
 * 4-vertex strip) over its conservative box, or its dilated image (a triangle: the strip's
 * last corner repeated), from its row of the setup pass (setup.vert, per instance). Instances run from the last triangle to the first: the depth compare is
 * strict (GL_GREATER), so of two equal keys the first drawn, the larger index, stays, as in
 * the OpenCL key's tie-break. */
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
    vec2 corner = vec2((gl_VertexID & 1) != 0 ? a_box.z : a_box.x,
                       (gl_VertexID & 2) != 0 ? a_box.w : a_box.y);
    if (a_corner2.z != 0.0)
        corner = gl_VertexID == 0 ? a_corners.xy : gl_VertexID == 1 ? a_corners.zw : a_corner2.xy;
    gl_Position = vec4(corner / u_size * 2.0 - 1.0, 0.0, 1.0);    /* (dropped: a point) */
}
