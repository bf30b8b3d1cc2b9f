/* The T-Buffer's visibility pass, fragment stage: the exact test of cl/raster.cl at the
 * pixel centre, in the triangle's rest frame (three edge signs of the backward light ray,
 * and its hit distance s > 0), then the paper's inverted compare: gl_FragDepth is the
 * emission key of s (tb_common.glsl: a smaller s, a later emission time, gives a larger
 * depth; the host compares GL_GREATER). */
flat in vec4 v_edge0, v_edge1, v_edge2, v_den;
flat in float v_num;
flat in int v_tri;
flat in int v_overflow;         /* 1: a point-path triangle too wide for a point: the marker */
#ifdef TB_PIXEL_R
uniform highp sampler2D u_pixel_r;  /* desktop GL: r of every pixel (pixel_r.comp), fetched:
                                     * cheaper on llvmpipe than its square root */
#endif
#ifdef TB_SPLAT
/* desktop GL: the winner of the small triangles the splat pass (setup.comp, splat_ties.comp)
 * keyed already: a fragment goes on only where it beats it, by the same order (the larger
 * key, then the larger triangle index); splat_merge.frag puts the splat's winner where no
 * fragment did */
uniform highp usampler2D u_splat_key, u_splat_id;
#endif

layout(location = 0) out uvec2 o_key;   /* triangle index + 1 (0: nothing), bits of s */

void main()
{
    if (v_overflow != 0) {      /* the marker at pixel (0, 0): wins every compare */
        gl_FragDepth = 1.0;
        o_key = uvec2(0xFFFFFFFFu, 0u);
        return;
    }
    float x = floor(gl_FragCoord.x), y = floor(gl_FragCoord.y);
#ifdef TB_PIXEL_R
    float r = texelFetch(u_pixel_r, ivec2(gl_FragCoord.xy), 0).x;
#else
    float r = pixel_r(x, y);
#endif
    float s;
    if (!exact_hit(v_edge0, v_edge1, v_edge2, v_den, v_num, x, y, r, s))
        discard;
    uint key = emission_key(s);
#ifdef TB_SPLAT
    ivec2 pixel = ivec2(gl_FragCoord.xy);
    uint splat = texelFetch(u_splat_key, pixel, 0).x;
    if (key < splat || (key == splat && uint(v_tri) < texelFetch(u_splat_id, pixel, 0).x))
        discard;
#endif
    gl_FragDepth = uintBitsToFloat(key);
    o_key = uvec2(uint(v_tri) + 1u, floatBitsToUint(s));
}
