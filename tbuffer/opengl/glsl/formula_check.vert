/* Test harness (tests/test_opengl.py, the twin of cl/formula_check.cl): the shared formulas
 * of tb_common.glsl on one input per vertex, out through transform feedback, against
 * tbuffer/tools/reference.py. Frame 0 of u_frames is the frame under test. */
uniform float u_c;
in vec4 a_in;                   /* a unit S direction (xyz), or an event (xyz, w: t) */
out vec3 o_ray_direction;       /* ray_direction_in_frame(frame 0, a_in.xyz) */
out vec3 o_camera_ray;          /* camera_ray(a_in.xyz as a unit S' direction) */
out vec4 o_object_event;        /* object_from_camera(frame 0, a_in) */
out vec4 o_back;                /* camera_from_object_vec(object_from_camera_vec(a_in)) */

void main()
{
    Frame fv = frame_at(0);
    o_ray_direction = ray_direction_in_frame(fv, a_in.xyz);
    o_camera_ray = camera_ray(a_in.xyz, fv.bhat, fv.gbeta, fv.gamma);
    o_object_event = object_from_camera(fv, a_in, u_c);
    o_back = camera_from_object_vec(fv, object_from_camera_vec(fv, a_in, u_c), u_c);
    gl_Position = vec4(0.0);
}
