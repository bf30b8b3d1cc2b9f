/* The page's point path (tbuffer_webgl.js): visibility_points.vert with the triangle
 * setup done in the page's script (tbufferSetupRows: tb_setup.glsl's, in float32, for the
 * kept triangles only, the last first), one row of attributes a point. A CPU WebGL2
 * (SwiftShader) spends ~2 us a vertex on the setup, far more than the script does; here
 * the vertex stage only places the point, as visibility_points.vert does. */
in vec4 a_edge0, a_edge1, a_edge2, a_den, a_box;
in vec2 a_num_tri;              /* num, the triangle's index (exact in float: < 2^24) */

flat out vec4 v_edge0, v_edge1, v_edge2, v_den;
flat out float v_num;
flat out int v_tri;
flat out int v_overflow;        /* (visibility_points.vert's; 0 here: the script found none) */

void main()
{
    v_edge0 = a_edge0, v_edge1 = a_edge1, v_edge2 = a_edge2, v_den = a_den;
    v_num = a_num_tri.x;
    v_tri = int(a_num_tri.y);
    v_overflow = 0;
    vec2 size = a_box.zw - a_box.xy;
    gl_PointSize = max(size.x, size.y) + 0.5;
    gl_Position = vec4((a_box.xy + a_box.zw) / u_size - 1.0, 0.0, 1.0);
}
