/* The conservative tile test of cl/binning.cl, for the tiles of a wide box: the quad path
 * (visibility.vert) collapses the tiles it rules out, the desktop's compacted point path
 * (wide_tiles.comp) leaves them out. */
/* cl/binning.cl tile_may_cover for one edge form: false only if it is negative at every
 * pixel centre of the tile (x_lo, x_hi, y_lo, y_hi indices; r in (r_lo, r_hi)). */
bool edge_may_cover(vec4 f, vec4 tile, vec2 r)
{
    float hi = max(f.x * tile.x, f.x * tile.y) + max(f.y * tile.z, f.y * tile.w) + f.z +
               max(f.w * r.x, f.w * r.y);
    float scale = abs(f.x) * tile.y + abs(f.y) * tile.w + abs(f.z) + abs(f.w) * r.y;
    return !(hi < -1e-5 * scale);
}

/* The range of r = |p(x, y)| over the tile's pixel centres, rounded outwards: its largest
 * at a corner (|p| is convex), its least no nearer than the plane of the pixel grid. */
vec2 tile_r(vec4 tile)
{
    float r_hi = max(max(pixel_r(tile.x, tile.z), pixel_r(tile.y, tile.z)),
                     max(pixel_r(tile.x, tile.w), pixel_r(tile.y, tile.w)));
    vec3 n = cross(u_px, u_py);
    float r_lo = abs(dot(u_p00, n)) / length(n);
    return vec2(r_lo * (1.0 - 1e-5), r_hi * (1.0 + 1e-5));
}
