/* The desktop's splat pass, merged into the visibility pass's targets (renderer.py
 * _visibility): where a splatted triangle won a pixel (u_splat_id: index + 1) its key goes
 * in as a fragment of depth = its emission key, compared GL_GREATER as the drawn points:
 * a drawn fragment there has beaten it already (visibility.frag TB_SPLAT), so it stays. */
uniform highp usampler2D u_splat_key, u_splat_id;

layout(location = 0) out uvec2 o_key;   /* triangle index + 1, bits of s (from the key:
                                         * within 2^-62 <= s <= 2^62) */

void main()
{
    ivec2 pixel = ivec2(gl_FragCoord.xy);
    uint id = texelFetch(u_splat_id, pixel, 0).x;
    if (id == 0u)
        discard;
    uint key = texelFetch(u_splat_key, pixel, 0).x;
    gl_FragDepth = uintBitsToFloat(key);
    o_key = uvec2(id, S_HI + 0x00800000u - key);
}
