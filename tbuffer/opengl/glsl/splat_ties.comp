/* The desktop's splat pass, second half (renderer.py _compacted_points): with 32-bit image
 * atomics the T-Buffer's order (the larger emission key, then the larger triangle index, as
 * the depth test and the draw order decide it for drawn points) takes two passes.
 * setup.comp put the largest key of each pixel into u_splat_key; here each splatted
 * triangle (draw slot j, row z = 1) runs its exact tests again over its trimmed box, and
 * where its key equals the pixel's, imageAtomicMax gives u_splat_id the larger index + 1. */
layout(local_size_x = TB_GROUP_SIZE) in;
/* the setup rows (tb_compact.glsl) as a buffer texture over the storage buffer: llvmpipe
 * fetches a texture's texels for all lanes at once, a storage buffer's lane by lane */
layout(binding = TB_ROWS_UNIT) uniform highp samplerBuffer u_rows;
layout(binding = TB_KEYS_UNIT) uniform highp usampler2D u_splat_key;     /* (a texture: fetched
                                                                 * for all lanes at once) */
layout(r32ui, binding = 1) uniform highp uimage2D u_splat_id;
uniform int u_triangles;
uniform int u_contenders;
layout(std430, binding = 1) readonly buffer Contenders { uint contenders[]; };

void main()
{
    uint i = invocation_index();
    if (i >= uint(u_contenders))
        return;
    uint j = contenders[i];
    uint row = ROW_VEC4S * j;
    vec4 meta = texelFetch(u_rows, int(row + 5u));
    if (meta.z == 0.0)
        return;
    vec4 e0 = texelFetch(u_rows, int(row)), e1 = texelFetch(u_rows, int(row + 1u)), e2 = texelFetch(u_rows, int(row + 2u)), den = texelFetch(u_rows, int(row + 3u));
    vec4 box = texelFetch(u_rows, int(row + 4u));
    uint id = uint(u_triangles) - j;            /* triangle T - 1 - j, + 1 */
    for (float y = box.y; y < box.w; y += 1.0)
        for (float x = box.x; x < box.z; x += 1.0) {
            float s;
            ivec2 pixel = ivec2(x, y);
            if (exact_hit(e0, e1, e2, den, meta.x, x, y, pixel_r(x, y), s) &&
                texelFetch(u_splat_key, pixel, 0).x == emission_key(s))
                imageAtomicMax(u_splat_id, pixel, id);
        }
}
