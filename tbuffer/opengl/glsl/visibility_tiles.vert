/* The desktop's compacted path where some box is wide, vertex stage: one instance per
 * (draw slot, tile) of the list (renderer.py _compacted_points), a quad of 4 vertices
 * (a triangle strip) over the tile of the slot's box (tb_compact.glsl point_tile: the box
 * itself when drawn whole), its edges a quarter pixel beyond the tile's outer pixel
 * centres; the slot's row read from the setup pass's buffer. A wide box's tile is clipped
 * (gl_ClipDistance) to where linear upper bounds of its three edge forms are not negative
 * (tile_edge_bound): a thin triangle crossing a tile reaches llvmpipe's 4 x 4 blocks along
 * it, not the whole tile, and the exact test (visibility.frag) then decides each centre. */
layout(std430, binding = 0) readonly buffer SetupRows { vec4 rows[]; };
uniform int u_triangles;
in uvec2 a_slot_tile;           /* (draw slot j, tile number of its box's grid) */

flat out vec4 v_edge0, v_edge1, v_edge2, v_den;
flat out float v_num;
flat out int v_tri;
flat out int v_overflow;        /* (visibility_points.vert's; 0 here) */
out float gl_ClipDistance[3];

/* An upper bound of the edge form f = a x + b y + c + e r over the pixel centres of the
 * tile t (indices x_lo, x_hi, y_lo, y_hi), linear in (x, y), at the vertex v (pixel
 * coordinates), widened so that the clipped quad keeps every centre where f >= 0 with a
 * quarter pixel to spare. centre: the tile's centre c, r there and its gradient (as
 * tb_tiles.glsl tile_centre_r); bulge: the most r exceeds its tangent plane at c over the
 * tile (r - plane is convex: at a corner). For e >= 0, r <= plane + bulge, so f <= the
 * form with r replaced by that; for e < 0, r >= plane (convex), so f <= the form with r
 * replaced by the plane. The 1e-4 of the form's scale covers float rounding (tb_tiles.glsl
 * edge_may_cover's 1e-5, and the plane's). */
float tile_edge_bound(vec4 f, vec4 t, vec2 c, vec3 centre, float bulge, float r_hi, vec2 v)
{
    vec2 slope = f.xy + f.w * centre.yz;
    float bound = pixel_form(f, c.x, c.y, centre.x) + dot(slope, v - c) + max(f.w, 0.0) * bulge;
    float scale = abs(f.x) * t.y + abs(f.y) * t.w + abs(f.z) + abs(f.w) * r_hi;
    return bound + 1e-4 * scale + 0.25 * (abs(slope.x) + abs(slope.y));
}

void main()
{
    uint row = ROW_VEC4S * a_slot_tile.x;
    vec4 edge0 = rows[row], edge1 = rows[row + 1u], edge2 = rows[row + 2u];
    vec4 box = rows[row + 4u], last = rows[row + 5u];
    v_tri = u_triangles - 1 - int(a_slot_tile.x);
    v_edge0 = edge0, v_edge1 = edge1, v_edge2 = edge2, v_den = rows[row + 3u];
    v_num = last.x;
    v_overflow = 0;
    vec4 b = point_tile(box, int(a_slot_tile.y));
    int corner = gl_VertexID & 3;
    vec2 win = vec2((corner & 1) != 0 ? b.z - 0.25 : b.x + 0.25,
                    (corner & 2) != 0 ? b.w - 0.25 : b.y + 0.25);
    gl_Position = vec4(2.0 * win / u_size - 1.0, 0.0, 1.0);
    if (!box_is_wide(box)) {    /* a small box whole: no clipping (llvmpipe's clipper
                                   costs more than the few blocks it would save) */
        gl_ClipDistance[0] = gl_ClipDistance[1] = gl_ClipDistance[2] = 1.0;
        return;
    }
    vec4 t = vec4(b.x, b.z - 1.0, b.y, b.w - 1.0);     /* the tile's pixel centres */
    vec2 c = 0.5 * vec2(t.x + t.y, t.z + t.w);
    vec3 centre = tile_centre_r(t);
    vec4 corner_r = tile_corner_r(t);
    vec4 plane = centre.x + centre.y * (t.xyxy - c.x) + centre.z * (t.zzww - c.y);
    vec4 above = corner_r - plane;
    float bulge = max(max(max(above.x, above.y), max(above.z, above.w)), 0.0);
    float r_hi = max(max(corner_r.x, corner_r.y), max(corner_r.z, corner_r.w));
    vec2 v = win - 0.5;         /* (pixel x has its centre at window x + 0.5) */
    gl_ClipDistance[0] = tile_edge_bound(edge0, t, c, centre, bulge, r_hi, v);
    gl_ClipDistance[1] = tile_edge_bound(edge1, t, c, centre, bulge, r_hi, v);
    gl_ClipDistance[2] = tile_edge_bound(edge2, t, c, centre, bulge, r_hi, v);
}
