/* The T-Buffer's visibility pass, fragment stage: the exact test of cl/raster.cl at the
 * pixel centre, in the triangle's rest frame (three edge signs of the backward light ray,
 * and its hit distance s > 0), then the paper's inverted compare: gl_FragDepth is an
 * order-reversing map of s's bits (a smaller s, a later emission time, gives a larger
 * depth; the host compares GL_GREATER): tb_common.glsl hit_order. */

flat in vec4 v_edge0, v_edge1, v_edge2, v_den;
flat in float v_num;
flat in int v_tri;
flat in int v_overflow;         /* 1: a point-path triangle too wide for a point: the marker */
#ifdef TB_PIXEL_R
/* desktop GL (the compacted point path, GLSL 4.30): r of every pixel (pixel_r.comp), loaded
 * from an image: cheaper on llvmpipe than its square root, and than a texelFetch */
layout(r32f, binding = TB_PIXEL_R) readonly uniform highp image2D u_pixel_r;
#endif

layout(location = 0) out uvec2 o_key;   /* triangle index + 1 (0: nothing), bits of s */
#ifndef TB_DEPTH_LEAST      /* the least depth's bits (2^-126); the compacted path draws from */
#define TB_DEPTH_LEAST 0x00800000u  /* the next one up (renderer.py HIT_PIXEL_DEPTH) */
#endif

void main()
{
    if (v_overflow != 0) {      /* the marker at pixel (0, 0): wins every compare */
        gl_FragDepth = 1.0;
        o_key = uvec2(0xFFFFFFFFu, 0u);
        return;
    }
    float x = floor(gl_FragCoord.x), y = floor(gl_FragCoord.y);
#ifdef TB_PIXEL_R
    float r = imageLoad(u_pixel_r, ivec2(gl_FragCoord.xy)).x;
#else
    float r = pixel_r(x, y);
#endif
    float s;
    if (!exact_hit(v_edge0, v_edge1, v_edge2, v_den, v_num, x, y, r, s))
        discard;
    uint bits = floatBitsToUint(s);
    gl_FragDepth = uintBitsToFloat(hit_order(bits) + TB_DEPTH_LEAST);
    o_key = uvec2(uint(v_tri) + 1u, bits);
}
