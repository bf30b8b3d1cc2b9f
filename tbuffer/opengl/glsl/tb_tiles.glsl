/* The conservative tile test of cl/binning.cl, for the tiles of a wide box: the quad path
 * (visibility.vert) collapses the tiles it rules out, the desktop's compacted point path
 * (wide_tiles.comp) leaves them out. */

/* r = |p(x, y)| at the tile's corner pixel centres (x_lo, x_hi, y_lo, y_hi indices): at
 * (x_lo, y_lo), (x_hi, y_lo), (x_lo, y_hi), (x_hi, y_hi) */
vec4 tile_corner_r(vec4 tile)
{
    return vec4(pixel_r(tile.x, tile.z), pixel_r(tile.y, tile.z), pixel_r(tile.x, tile.w),
                pixel_r(tile.y, tile.w));
}

/* r at the tile's centre and its gradient there, (r, dr/dx, dr/dy) */
vec3 tile_centre_r(vec4 tile)
{
    vec3 p = u_p00 + 0.5 * (tile.x + tile.y) * u_px + 0.5 * (tile.z + tile.w) * u_py;
    float r = length(p);
    return vec3(r, dot(p, u_px) / r, dot(p, u_py) / r);
}

/* false only if the edge form a x + b y + c + e r is negative at every pixel centre of the
 * tile (corner_r and centre_r: the tile's, above). r is convex in (x, y), so for e >= 0 the
 * form is convex and its largest at a corner; for e < 0 it is concave and below its tangent
 * plane at the tile's centre, whose largest is at a corner. (cl/binning.cl bounds each term
 * on its own, with r no less than the pixel grid plane's distance: for the bars' long
 * triangles at 0.9c that kept nearly twice the tiles.) The margin covers float rounding. */
bool edge_may_cover(vec4 f, vec4 tile, vec4 corner_r, vec3 centre_r)
{
    float hi;
    if (f.w >= 0.0) {
        hi = max(max(pixel_form(f, tile.x, tile.z, corner_r.x),
                     pixel_form(f, tile.y, tile.z, corner_r.y)),
                 max(pixel_form(f, tile.x, tile.w, corner_r.z),
                     pixel_form(f, tile.y, tile.w, corner_r.w)));
    } else {
        vec2 half_size = 0.5 * vec2(tile.y - tile.x, tile.w - tile.z);
        vec2 slope = f.xy + f.w * centre_r.yz;
        hi = pixel_form(f, 0.5 * (tile.x + tile.y), 0.5 * (tile.z + tile.w), centre_r.x) +
             dot(abs(slope), half_size);
    }
    float r_hi = max(max(corner_r.x, corner_r.y), max(corner_r.z, corner_r.w));
    float scale = abs(f.x) * tile.y + abs(f.y) * tile.w + abs(f.z) + abs(f.w) * r_hi;
    return !(hi < -1e-5 * scale);
}

/* Whether the tile may hold a pixel centre inside all three edges */
bool tile_may_cover(vec4 tile, vec4 e0, vec4 e1, vec4 e2)
{
    vec4 corner_r = tile_corner_r(tile);
    vec3 centre_r = tile_centre_r(tile);
    return edge_may_cover(e0, tile, corner_r, centre_r) &&
           edge_may_cover(e1, tile, corner_r, centre_r) &&
           edge_may_cover(e2, tile, corner_r, centre_r);
}
