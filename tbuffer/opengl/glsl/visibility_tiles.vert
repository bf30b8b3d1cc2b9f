/* The desktop's compacted path where some box is wide, vertex stage: one instance per
 * (draw slot, tile) of the list (renderer.py _compacted_points), a quad of 4 vertices
 * (a triangle strip) over the tile of the slot's box (tb_compact.glsl point_tile: the box
 * itself when drawn whole), its edges a quarter pixel beyond the tile's outer pixel
 * centres; the slot's row read from the setup pass's buffer. A wide box's tile is clipped
 * (gl_ClipDistance) to where linear upper bounds of its three edge forms are not negative
 * (edge_line): a thin triangle crossing a tile reaches llvmpipe's 4 x 4 blocks along it,
 * not the whole tile, and the exact test (visibility.frag) then decides each centre.
 * TB_SCISSORED (GL_ARB_shader_viewport_layer_array: renderer.py draw_scissored): every
 * box is tiled on the image's tiles (tb_compact.glsl grid_origin), 6 vertices a pair (read by
 * gl_VertexID), each tile drawn as the triangle of its three bounds within the scissor
 * rectangle of its image tile (gl_ViewportIndex: one of the 4 x 4 tiles a draw takes),
 * or where that triangle has far corners as the quad. */
layout(std430, binding = 0) readonly buffer SetupRows { vec4 rows[]; };
uniform int u_triangles;
#ifdef TB_SCISSORED
layout(std430, binding = 1) readonly buffer TilePairs { uvec2 pairs[]; };
#else
in uvec2 a_slot_tile;           /* (draw slot j, tile number of its box's grid) */
#endif

flat out vec4 v_edge0, v_edge1, v_edge2, v_den;
flat out float v_num;
flat out int v_tri;
flat out int v_overflow;        /* (visibility_points.vert's; 0 here) */
out float gl_ClipDistance[3];

/* An upper bound of the edge form f = a x + b y + c + e r over the pixel centres of the
 * tile t (indices x_lo, x_hi, y_lo, y_hi), linear in (x, y): (its slope, its value at the
 * tile's centre c), widened so that the region where it is not negative keeps every centre
 * where f >= 0 with a quarter pixel to spare. centre: r at c and its gradient (as
 * tb_tiles.glsl tile_centre_r); bulge: the most r exceeds its tangent plane at c over the
 * tile (r - plane is convex: at a corner). For e >= 0, r <= plane + bulge, so f <= the
 * form with r replaced by that; for e < 0, r >= plane (convex), so f <= the form with r
 * replaced by the plane. The 1e-4 of the form's scale covers float rounding (tb_tiles.glsl
 * edge_may_cover's 1e-5, and the plane's). */
vec3 edge_line(vec4 f, vec4 t, vec2 c, vec3 centre, float bulge, float r_hi)
{
    vec2 slope = f.xy + f.w * centre.yz;
    float scale = abs(f.x) * t.y + abs(f.y) * t.w + abs(f.z) + abs(f.w) * r_hi;
    return vec3(slope, pixel_form(f, c.x, c.y, centre.x) + max(f.w, 0.0) * bulge +
                1e-4 * scale + 0.25 * (abs(slope.x) + abs(slope.y)));
}

#ifdef TB_SCISSORED
/* Where lines l and m (slope . u + value = 0, u from the tile's centre) meet; ok: whether
 * they do */
vec2 meet(vec3 l, vec3 m, out bool ok)
{
    float det = l.x * m.y - l.y * m.x;
    ok = det != 0.0;
    return vec2(m.z * l.y - l.z * m.y, l.z * m.x - m.z * l.x) / det;
}
#endif

void main()
{
#ifdef TB_SCISSORED
    uvec2 a_slot_tile = pairs[gl_VertexID / 6];
    int k = gl_VertexID % 6;
    int corner = (0x312210 >> (4 * k)) & 3;     /* a quad as two triangles: 0 1 2, 2 1 3 */
#else
    int corner = gl_VertexID & 3;
#endif
    uint row = ROW_VEC4S * a_slot_tile.x;
    vec4 edge0 = rows[row], edge1 = rows[row + 1u], edge2 = rows[row + 2u];
    vec4 box = rows[row + 4u], last = rows[row + 5u];
    v_tri = u_triangles - 1 - int(a_slot_tile.x);
    v_edge0 = edge0, v_edge1 = edge1, v_edge2 = edge2, v_den = rows[row + 3u];
    v_num = last.x;
    v_overflow = 0;
#ifdef TB_SCISSORED
    vec4 b = grid_tile(box, int(a_slot_tile.y));
    ivec2 cell = ivec2(b.xy) / TB_POINT_TILE;
    gl_ViewportIndex = (cell.x & 3) + 4 * (cell.y & 3);
#else
    vec4 b = point_tile(box, int(a_slot_tile.y));
#endif
    vec2 win = vec2((corner & 1) != 0 ? b.z - 0.25 : b.x + 0.25,
                    (corner & 2) != 0 ? b.w - 0.25 : b.y + 0.25);
    gl_Position = vec4(2.0 * win / u_size - 1.0, 0.0, 1.0);
    gl_ClipDistance[0] = gl_ClipDistance[1] = gl_ClipDistance[2] = 1.0;
    bool wide = box_is_wide(box);
#ifndef TB_SCISSORED
    if (!wide)                  /* a small box whole: no clipping (llvmpipe's clipper
                                   costs more than the few blocks it would save) */
        return;
#endif
    vec4 t = vec4(b.x, b.z - 1.0, b.y, b.w - 1.0);     /* the tile's pixel centres */
    vec2 c = 0.5 * vec2(t.x + t.y, t.z + t.w);
    vec3 centre = tile_centre_r(t);
    vec4 corner_r = tile_corner_r(t);
    vec4 plane = centre.x + centre.y * (t.xyxy - c.x) + centre.z * (t.zzww - c.y);
    vec4 above = corner_r - plane;
    float bulge = max(max(max(above.x, above.y), max(above.z, above.w)), 0.0);
    float r_hi = max(max(corner_r.x, corner_r.y), max(corner_r.z, corner_r.w));
    vec3 l0 = edge_line(edge0, t, c, centre, bulge, r_hi);
    vec3 l1 = edge_line(edge1, t, c, centre, bulge, r_hi);
    vec3 l2 = edge_line(edge2, t, c, centre, bulge, r_hi);
#ifdef TB_SCISSORED
    /* the three bounds' triangle where they meet around the tile (each corner on the
     * inner side of the third bound), one primitive within the tile's scissor rectangle:
     * llvmpipe shades a clipped quad's fan of thin triangles once per triangle on the
     * 4 x 4 blocks their shared sides cross; else (far corners: nearly parallel bounds)
     * the quad, clipped where the box is wide */
    bool ok0, ok1, ok2;
    vec2 u0 = meet(l1, l2, ok0), u1 = meet(l2, l0, ok1), u2 = meet(l0, l1, ok2);
    vec2 lo = min(min(u0, u1), u2) + c + 0.5, hi = max(max(u0, u1), u2) + c + 0.5;
    bool ok = ok0 && ok1 && ok2 && dot(l0.xy, u0) + l0.z > 0.0 &&
              dot(l1.xy, u1) + l1.z > 0.0 && dot(l2.xy, u2) + l2.z > 0.0 &&
              all(lessThan(abs(vec4(lo, hi) - 0.5 * u_size.xyxy), vec4(4096.0)));
    if (ok) {
        vec2 u = k == 1 ? u1 : k == 2 ? u2 : u0;
        gl_Position = vec4(2.0 * (u + c + 0.5) / u_size - 1.0, 0.0, 1.0);
        return;
    }
    if (!wide)
        return;
#endif
    vec2 v = win - 0.5 - c;     /* (pixel x has its centre at window x + 0.5) */
    gl_ClipDistance[0] = dot(l0.xy, v) + l0.z;
    gl_ClipDistance[1] = dot(l1.xy, v) + l1.z;
    gl_ClipDistance[2] = dot(l2.xy, v) + l2.z;
}
