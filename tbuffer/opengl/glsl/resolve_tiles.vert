/* The resolve pass over the covered tiles only (tiles.frag): vertices 6k to 6k + 5 are the
 * two triangles of tile k = (k % columns, k / columns), a quad at window depth 0 as
 * fullscreen.vert's triangle; an empty tile collapses to a point and draws nothing. One
 * draw, not instanced: SwiftShader runs each instance of a draw as a draw of its own
 * (~50 us each, 1024 tiles at 512x512). */
uniform sampler2D u_tiles;

void main()
{
    int columns = (int(u_size.x) + TB_TILE - 1) / TB_TILE;
    int k = gl_VertexID / 6, corner_index = gl_VertexID - 6 * k;
    int quad = corner_index < 3 ? corner_index : 6 - corner_index;     /* 0 1 2, 3 2 1 */
    ivec2 tile = ivec2(k % columns, k / columns);
    vec2 corner = vec2(float(quad & 1), float(quad >> 1));
    if (texelFetch(u_tiles, tile, 0).x == 0.0)
        corner = vec2(0.0);
    vec2 pixel = min((vec2(tile) + corner) * float(TB_TILE), u_size);
    gl_Position = vec4(pixel / u_size * 2.0 - 1.0, -1.0, 1.0);
}
