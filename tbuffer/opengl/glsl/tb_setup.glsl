/* The T-Buffer's triangle setup (cl/triangles.cl), per triangle: its edge functions and
 * hit-distance denominator as `a x + b y + c + e r` in the pixel (x, y), in its rest frame
 * S' relative to x'_from, and the conservative bound of the pixel centres its curved image
 * may cover. The point path (visibility_points.vert) runs it in its one vertex per
 * triangle; the quad path takes it from the setup pass (setup.vert, transform feedback). */
#define PIXEL_EPS 0.05      /* pixels of margin around the box (cl/triangles.cl: 0.01) */
#define TB_CULL_BACK 2      /* cl/tb_types.h */
#define MITER_MAX 1.0       /* pixels a dilated corner may move before the box is drawn */

TB_ROWS u_records;              /* 4 rows per triangle: v0 (w: frame), v1 (w: object),
                                 * v2 (w: flags), unit normal (w: shading row) */
uniform vec3 u_forward, u_right, u_up;
uniform vec2 u_tan;             /* tan(fov/2) * aspect, tan(fov/2) */
uniform vec2 u_sample;          /* where in its pixel p(x, y) points ((0.5, 0.5): the centre) */
uniform int u_triangles;
uniform int u_cull_back;

struct TriangleSetup {
    vec4 edge0, edge1, edge2, den;  /* the edge functions and the denominator */
    float num;                  /* n.(v0' - x'_from): s = num r / den */
    vec4 box;                   /* the box's pixel borders: x_lo, y_lo, x_hi + 1, y_hi + 1
                                 * (window coordinates); all 0 when the triangle is dropped */
    vec4 corners, corner2;      /* a bounded triangle's dilated image: corners 0 and 1, and
                                 * corner 2 (xy, window coordinates), z: 1 drawn, 0 the box */
};

/* The normal of the plane through x'_from and an edge, as cl/triangles.cl edge_normal:
 * ends ordered by position, so both triangles of an edge compute the same vector and
 * their edge functions are exact negatives (no cracks). */
vec3 edge_normal(vec3 wa, vec3 wb, vec3 va, vec3 vb)
{
    bool swap = va.x > vb.x || (va.x == vb.x && (va.y > vb.y || (va.y == vb.y && va.z > vb.z)));
    vec3 n = swap ? tb_cross(wb, va - vb) : tb_cross(wa, vb - va);
    return swap ? -n : n;
}

/* Coefficients of m.(A p) + e r with p = p00 + x px + y py, times sign (pixel_forms). */
vec4 pixel_forms(Frame fv, vec3 m, float sign)
{
    vec3 am = boost_apply(fv, m);
    return sign * vec4(tb_dot(u_px, am), tb_dot(u_py, am), tb_dot(u_p00, am), tb_dot(fv.gbeta, m));
}

/* Where the camera sees rest-frame point v (transform_vertices): pixel indices (x, y)
 * (fractional: the index whose sample it is) and
 * c = d.forward of its unit S direction d. */
vec3 vertex_image(Frame fv, vec3 v)
{
    vec3 w = v - fv.x_from;
    vec3 n = w / sqrt(tb_dot(w, w));
    vec3 e = camera_ray(n, fv.bhat, fv.gbeta, fv.gamma);
    float e_forward = tb_dot(e, u_forward);
    float c = e_forward / sqrt(tb_dot(e, e));
    float inv = 1.0 / max(abs(e_forward), 1e-30);
    vec2 to = 0.5 * u_size / u_tan;
    return vec3(tb_dot(e, u_right) * inv * to.x + 0.5 * u_size.x - u_sample.x,
                0.5 * u_size.y - u_sample.y - tb_dot(e, u_up) * inv * to.y, c);
}

float dist2(vec3 a, vec3 b) { vec2 d = a.xy - b.xy; return tb_dot(vec3(d, 0.0), vec3(d, 0.0)); }

/* How far an edge's curved image may stray from the geodesic between its ends' images
 * (cl/triangles.cl EDGE_BOW). */
float edge_bow(float kappa, float l2, float gamma, float rounding)
{
    return 0.25 * kappa * l2 * 1.0001 + rounding + 2e-6 * gamma * gamma;
}

TriangleSetup setup_triangle(int tri)
{
    TriangleSetup ts;
    vec4 r0 = row_at(u_records, 4 * tri), r1 = row_at(u_records, 4 * tri + 1);
    vec4 r2 = row_at(u_records, 4 * tri + 2);
    Frame fv = frame_at(int(r0.w));
    int flags = int(r2.w);
    vec3 v0 = r0.xyz, v1 = r1.xyz, v2 = r2.xyz;

    /* the setup (setup_candidates) */
    vec3 w0 = v0 - fv.x_from, w1 = v1 - fv.x_from, w2 = v2 - fv.x_from;
    vec3 normal = tb_cross(v1 - v0, v2 - v0);
    float num = tb_dot(normal, w0);
    /* dropped: edge-on or not finite, its frame left out, or the back face of a closed
     * surface (num > 0: it faces away from every backward ray that meets it) */
    bool keep = num != 0.0 && !isnan(num) && !isinf(num) && fv.speed >= 0.0 &&
                !(u_cull_back != 0 && (flags & TB_CULL_BACK) != 0 && num > 0.0);
    float orient = num > 0.0 ? 1.0 : -1.0;
    ts.edge0 = pixel_forms(fv, edge_normal(w1, w2, v1, v2), orient);
    ts.edge1 = pixel_forms(fv, edge_normal(w2, w0, v2, v0), orient);
    ts.edge2 = pixel_forms(fv, edge_normal(w0, w1, v0, v1), orient);
    ts.den = pixel_forms(fv, normal, 1.0);
    ts.num = num;

    /* The conservative box of the curved image (select_lanes): aberration maps the edges'
     * great circles to circles of geodesic curvature <= beta gamma, so each edge's image
     * lies within h = kappa l^2 / 4 of the geodesic between its ends' directions; the
     * pinhole maps geodesics to lines and stretches by at most 1 / c^2. Triangles too large
     * or too near the camera plane for the bound take the whole screen. */
    vec3 p0 = vertex_image(fv, v0), p1 = vertex_image(fv, v1), p2 = vertex_image(fv, v2);
    float c0 = p0.z, c1 = p1.z, c2 = p2.z;
    bool one_side = (c0 > 0.0 && c1 > 0.0 && c2 > 0.0) || (c0 < 0.0 && c1 < 0.0 && c2 < 0.0);
    vec2 to = 0.5 * u_size / u_tan;
    float to_lo = min(to.x, to.y), to_hi = max(to.x, to.y);
    float l2 = max(max(dist2(p0, p1), dist2(p1, p2)), dist2(p2, p0)) / (to_lo * to_lo);
    float kappa = fv.speed * fv.gamma;
    float h = edge_bow(kappa, l2, fv.gamma, 1e-5);
    float c_min = min(min(c0, c1), c2) - h;
    bool small = one_side && l2 < 0.04 && kappa * kappa * l2 < 1.0;
    keep = keep && !(small && max(max(c0, c1), c2) < -h);       /* wholly behind */
    bool bounded = small && c_min > 0.05;
    float margin = (h / (c_min * c_min) * 1.001 + 1e-6) * to_hi + PIXEL_EPS;
    vec2 lo = vec2(0.0), hi = u_size - 1.0;
    if (bounded) {
        lo = max(min(min(p0.xy, p1.xy), p2.xy) - margin, lo);
        hi = min(max(max(p0.xy, p1.xy), p2.xy) + margin, hi);
    }
    lo = ceil(lo), hi = floor(hi);          /* the pixel centres inside (indices) */
    keep = keep && lo.x <= hi.x && lo.y <= hi.y;        /* (NaN fails too) */
    /* pixel index i spans [i, i + 1) in window coordinates; image row y is window row y
     * (the host reads the rows bottom-up) */
    ts.box = keep ? vec4(lo, hi + 1.0) : vec4(0.0);

    /* A bounded triangle's image lies within `margin` of the straight triangle between its
     * vertex images (each curved edge within it of its chord: cl/triangles.cl's one-sample
     * miss test), so that triangle with its edges pushed out by `margin` holds it, in far
     * fewer fragments than the box. Its corners move out by margin / sin(half the corner's
     * angle); a sliver whose corners would move more than MITER_MAX keeps the box. */
    ts.corners = vec4(0.0), ts.corner2 = vec4(0.0);
    vec2 a = p0.xy, b = p1.xy, c = p2.xy;
    float area2 = (b.x - a.x) * (c.y - a.y) - (b.y - a.y) * (c.x - a.x);
    if (area2 < 0.0) {                      /* counter-clockwise */
        vec2 swap = b;
        b = c, c = swap;
    }
    vec2 n_ab = normalize(vec2(b.y - a.y, a.x - b.x)), n_bc = normalize(vec2(c.y - b.y, b.x - c.x));
    vec2 n_ca = normalize(vec2(a.y - c.y, c.x - a.x));          /* outward unit normals */
    vec2 da = margin * (n_ca + n_ab) / (1.0 + dot(n_ca, n_ab));
    vec2 db = margin * (n_ab + n_bc) / (1.0 + dot(n_ab, n_bc));
    vec2 dc = margin * (n_bc + n_ca) / (1.0 + dot(n_bc, n_ca));
    float moved = max(max(length(da), length(db)), length(dc));
    if (keep && bounded && abs(area2) > 1e-3 && moved < MITER_MAX) {
        /* pixel index x samples at window x + 0.5 (the pixel grid goes through it) */
        ts.corners = vec4(a + da + 0.5, b + db + 0.5);
        ts.corner2 = vec4(c + dc + 0.5, 1.0, 0.0);
    }
    return ts;
}
