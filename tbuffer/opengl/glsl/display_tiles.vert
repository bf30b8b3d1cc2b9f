/* The page's preview over some tiles only (tbuffer_webgl.js show): on a canvas that keeps
 * its drawing buffer, a frame redraws only the tiles covered in it or in the frame before
 * (every other pixel shows the background in both); vertices 6k to 6k + 5 are tile k's two
 * triangles, as resolve_tiles.vert's, with the rows turned over as display.frag reads
 * them (the canvas's row 0 is the image's bottom row); an unmarked tile collapses. */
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
    pixel.y = u_size.y - pixel.y;
    gl_Position = vec4(pixel / u_size * 2.0 - 1.0, 0.0, 1.0);
}
