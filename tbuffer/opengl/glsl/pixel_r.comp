/* The desktop's r = |p(x, y)| of every pixel (tb_common.glsl pixel_r) into an R32F image,
 * once per view (renderer.py _pixel_r), for the compacted point path's fragment stage
 * (visibility.frag TB_PIXEL_R): a load there costs llvmpipe less than the square root. */
layout(local_size_x = 8, local_size_y = 8) in;
layout(r32f, binding = 0) writeonly uniform highp image2D u_pixel_r;

void main()
{
    ivec2 pixel = ivec2(gl_GlobalInvocationID.xy);
    if (pixel.x < int(u_size.x) && pixel.y < int(u_size.y))
        imageStore(u_pixel_r, pixel, vec4(pixel_r(float(pixel.x), float(pixel.y))));
}
