/* The page's resolve in tiles (tbuffer_webgl.js): one fragment per TB_TILE x TB_TILE tile of
 * the image, 1 where the visibility pass wrote a key in it. A CPU WebGL2 (SwiftShader)
 * shades every fragment of a full-screen pass, covered or not; the tiled resolve draws
 * only the covered tiles (resolve_tiles.vert), and the depth test keeps the covered pixels
 * within them, so the image is the full-screen pass's. */
uniform usampler2D u_keys;

layout(location = 0) out vec4 o_covered;

void main()
{
    ivec2 first = ivec2(gl_FragCoord.xy) * TB_TILE;
    ivec2 size = ivec2(u_size);
    uint covered = 0u;
    for (int j = 0; j < TB_TILE; j++)
        for (int i = 0; i < TB_TILE; i++) {
            ivec2 p = first + ivec2(i, j);
            if (p.x < size.x && p.y < size.y)
                covered |= texelFetch(u_keys, p, 0).x;
        }
    o_covered = vec4(covered != 0u ? 1.0 : 0.0);
}
