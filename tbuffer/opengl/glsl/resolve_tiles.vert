/* The resolve pass over the covered tiles only (tiles.frag): instance k is the tile
 * (k % columns, k / columns), a quad at window depth 0 as fullscreen.vert's triangle;
 * an empty tile collapses to a point and draws nothing. */
uniform sampler2D u_tiles;

void main()
{
    int columns = (int(u_size.x) + TB_TILE - 1) / TB_TILE;
    ivec2 tile = ivec2(gl_InstanceID % columns, gl_InstanceID / columns);
    vec2 corner = vec2(float(gl_VertexID & 1), float(gl_VertexID >> 1));
    if (texelFetch(u_tiles, tile, 0).x == 0.0)
        corner = vec2(0.0);
    vec2 pixel = min((vec2(tile) + corner) * float(TB_TILE), u_size);
    gl_Position = vec4(pixel / u_size * 2.0 - 1.0, -1.0, 1.0);
}
