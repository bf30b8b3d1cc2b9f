/* The fragment stage of a transform-feedback program (setup.vert) where one is required
 * (WebGL2): the rasterizer is off, nothing is drawn. */
layout(location = 0) out vec4 o_unused;

void main()
{
    o_unused = vec4(0.0);
}
