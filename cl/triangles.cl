/* Stage 2b: per-triangle setup (host: tbuffer/pipeline/triangles.py).
 *
 * For each triangle, assembled from its vertices' setup (cl/vertices.cl), in its own rest
 * frame S', relative to the imaging event x'_from:
 *  - the three edge functions and the hit-distance denominator as `a x + b y + c + e r`
 *    in the pixel (x, y) (docs/ARCHITECTURE.md, One frame);
 *  - a conservative box of the pixel centres its curved screen image may cover, from the
 *    vertices' S directions and a bound on the curvature of the edges' images; back faces
 *    of closed surfaces and triangles that cover no pixel centre are dropped here;
 *  - for a triangle with one pixel centre in its box (most of them at a million), its
 *    Time-Buffer key: binning's count_tiles stores it (atom_max), and it skips raster.
 * A work-item sets up LANES = 16 consecutive triangles, one per lane of float16 (PoCL does
 * not vectorise this kernel across work-items by itself: docs/ARCHITECTURE.md, PoCL notes);
 * a work-group of CLUSTER / LANES work-items is one cluster. Every triangle runs every
 * test, without early exits; the stores, lane by lane, come last.
 */
#pragma OPENCL FP_CONTRACT OFF   /* the one-pixel keys must be raster.cl's, bit for bit */
#include "tb_types.h"
#include "tb_fast.h"
#include "tb_scalar.h"

#ifndef TILE_W
#define TILE_W 16
#endif
#ifndef TILE_H
#define TILE_H 16
#endif
#define PIXEL_EPS 0.01f      /* pixels of margin around a triangle's conservative box */

typedef union {
    float16 v;
    float s[LANES];
} FloatLanes;
typedef union {
    int16 v;
    int s[LANES];
} IntLanes;

/* 16 triples */
typedef struct {
    float16 x, y, z;
} V3;

inline V3 v3(float16 x, float16 y, float16 z)
{
    V3 r = {x, y, z};
    return r;
}
inline V3 v3_splat(float3 a) { return v3((float16)(a.x), (float16)(a.y), (float16)(a.z)); }
inline V3 v3_sub(V3 a, V3 b) { return v3(a.x - b.x, a.y - b.y, a.z - b.z); }
inline V3 v3_neg(V3 a) { return v3(-a.x, -a.y, -a.z); }
inline V3 v3_select(int16 m, V3 a, V3 b) { return v3(m ? a.x : b.x, m ? a.y : b.y, m ? a.z : b.z); }
inline float16 max16(float16 a, float16 b) { return a > b ? a : b; }
inline float16 min16(float16 a, float16 b) { return a < b ? a : b; }

/* Products contracted as tb_fast.h's dot3, cross3 and dist2_2 are in this program (their
 * definitions come before this file's FP_CONTRACT OFF), which the setup used before it
 * ran on float16: the same edge functions, bit for bit. */
#pragma OPENCL FP_CONTRACT ON
inline float16 v3_dot(V3 a, V3 b) { return a.x * b.x + a.y * b.y + a.z * b.z; }
inline V3 v3_cross(V3 a, V3 b)
{
    return v3(a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x);
}
inline float16 dist2_16(float16 ax, float16 ay, float16 bx, float16 by)
{
    float16 dx = ax - bx, dy = ay - by;
    return dx * dx + dy * dy;
}
#pragma OPENCL FP_CONTRACT OFF

/* cross(w_a, w_b), the normal of the plane through x'_from and an edge, computed as
 * cross(w_lo, v_hi - v_lo): far from x'_from the w are long and nearly parallel, and their
 * cross product loses most of its digits, the short edge v_hi - v_lo does not. lo/hi order
 * the ends by position, so the two triangles on an edge compute the same vector and their
 * edge functions are exact negatives (no cracks). */
inline V3 edge_normal(V3 wa, V3 wb, V3 va, V3 vb)
{
    int16 swap = (va.x > vb.x) | ((va.x == vb.x) & ((va.y > vb.y) | ((va.y == vb.y) & (va.z > vb.z))));
    V3 n = v3_cross(v3_select(swap, wb, wa), v3_select(swap, v3_sub(va, vb), v3_sub(vb, va)));
    return v3_select(swap, v3_neg(n), n);
}

/* a x + b y + c + e r in the pixel (x, y), r = |p(x, y)|, of 16 triangles */
typedef struct {
    float16 a, b, c, e;
} PixelForms;

/* a x + b y + c + e r at one pixel per lane, in raster.cl's order of operations (form16) */
inline float16 form_at(PixelForms f, float16 x, float16 y, float16 r)
{
    return f.a * x + (f.b * y + f.c) + f.e * r;
}

/* The S' frames of 16 triangles (the FrameView members the setup reads). */
typedef struct {
    V3 x_from, a0, a1, a2, gbeta;
    float16 gamma, speed;     /* gbeta.w, bhat.w (< 0: frame left out) */
} FrameLanes;

/* The frames of triangles first .. first + LANES - 1: one frame broadcast when the cluster
 * has one (cluster >= 0, nearly always), else gathered lane by lane. */
inline FrameLanes frame_lanes(__global const FrameView* frames, __global const int* frame_index,
                              int cluster, int first, int T)
{
    FloatLanes fr[17];
    const int at[17] = {FLOATS_TO(FrameView, x_from), FLOATS_TO(FrameView, x_from) + 1,
                        FLOATS_TO(FrameView, x_from) + 2, FLOATS_TO(FrameView, a0),
                        FLOATS_TO(FrameView, a0) + 1, FLOATS_TO(FrameView, a0) + 2,
                        FLOATS_TO(FrameView, a1), FLOATS_TO(FrameView, a1) + 1,
                        FLOATS_TO(FrameView, a1) + 2, FLOATS_TO(FrameView, a2),
                        FLOATS_TO(FrameView, a2) + 1, FLOATS_TO(FrameView, a2) + 2,
                        FLOATS_TO(FrameView, gbeta), FLOATS_TO(FrameView, gbeta) + 1,
                        FLOATS_TO(FrameView, gbeta) + 2, FLOATS_TO(FrameView, gbeta) + 3,
                        FLOATS_TO(FrameView, bhat) + 3};
    if (cluster >= 0) {
        __global const float* fv = (__global const float*)(frames + cluster);
        for (int k = 0; k < 17; ++k)
            fr[k].v = (float16)(fv[at[k]]);
    } else {
        for (int j = 0; j < LANES; ++j) {
            __global const float* fv = (__global const float*)(frames + frame_index[mini(first + j, T - 1)]);
            for (int k = 0; k < 17; ++k)
                fr[k].s[j] = fv[at[k]];
        }
    }
    FrameLanes fl = {v3(fr[0].v, fr[1].v, fr[2].v), v3(fr[3].v, fr[4].v, fr[5].v),
                     v3(fr[6].v, fr[7].v, fr[8].v), v3(fr[9].v, fr[10].v, fr[11].v),
                     v3(fr[12].v, fr[13].v, fr[14].v), fr[15].v, fr[16].v};
    return fl;
}

/* Coefficients of M.(A p) + e r with p = p00 + x px + y py, times sign (+-1). */
inline PixelForms pixel_forms(__constant const View* view, const FrameLanes* fv, V3 m,
                              float16 sign)
{
    V3 am = v3(v3_dot(fv->a0, m), v3_dot(fv->a1, m), v3_dot(fv->a2, m));    /* A m */
    PixelForms f = {sign * v3_dot(v3_splat(view->px.xyz), am), sign * v3_dot(v3_splat(view->py.xyz), am),
                    sign * v3_dot(v3_splat(view->p00.xyz), am), sign * v3_dot(fv->gbeta, m)};
    return f;
}

inline void store_form(__global float* out, PixelForms f, int j)
{
    FloatLanes a = {f.a}, b = {f.b}, c = {f.c}, e = {f.e};
    out[0] = a.s[j];
    out[1] = b.s[j];
    out[2] = c.s[j];
    out[3] = e.s[j];
}

__kernel void setup_triangles(__global const int4* faces, __global const float4* v_object,
                              __global const float4* screen, __global const int* frame_index,
                              __global const uchar* flags, __global const uchar* cluster_visible,
                              __global const int* cluster_frame, __constant const View* view,
                              __global const FrameView* frames, __global TriSetup* setup,
                              __global int4* tile_box, __global uchar* binned, int cull_back)
{
    int first = get_global_id(0) * LANES, T = view->triangles;
    /* A work-group is a cluster (cl/clusters.cl): a culled one is skipped whole here and by
     * every later stage, so it writes nothing. */
    if (first >= T || !cluster_visible[get_group_id(0)])
        return;

    /* Gather the lanes' triangles and vertices (lanes past the last triangle repeat it and
     * are never stored). */
    IntLanes flag;
    FloatLanes v[9], p[9];
    for (int j = 0; j < LANES; ++j) {
        int t = mini(first + j, T - 1);
        int4 f = faces[t];
        flag.s[j] = flags[t];
        float4 a = v_object[f.x], b = v_object[f.y], c = v_object[f.z];
        v[0].s[j] = a.x, v[1].s[j] = a.y, v[2].s[j] = a.z;
        v[3].s[j] = b.x, v[4].s[j] = b.y, v[5].s[j] = b.z;
        v[6].s[j] = c.x, v[7].s[j] = c.y, v[8].s[j] = c.z;
        a = screen[f.x], b = screen[f.y], c = screen[f.z];
        p[0].s[j] = a.x, p[1].s[j] = a.y, p[2].s[j] = a.z;
        p[3].s[j] = b.x, p[4].s[j] = b.y, p[5].s[j] = b.z;
        p[6].s[j] = c.x, p[7].s[j] = c.y, p[8].s[j] = c.z;
    }
    V3 v0 = v3(v[0].v, v[1].v, v[2].v), v1 = v3(v[3].v, v[4].v, v[5].v), v2 = v3(v[6].v, v[7].v, v[8].v);
    FrameLanes fv = frame_lanes(frames, frame_index, cluster_frame[get_group_id(0)], first, T);

    V3 w0 = v3_sub(v0, fv.x_from), w1 = v3_sub(v1, fv.x_from), w2 = v3_sub(v2, fv.x_from);
    V3 normal = v3_cross(v3_sub(v1, v0), v3_sub(v2, v0));
    float16 num = v3_dot(normal, w0);
    int16 lane = (int16)(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15);
    int16 cull = cull_back ? ((flag.v & TB_CULL_BACK) != 0) : (int16)(0);
    /* Dropped: a lane past the end; its frame left out; edge-on or not finite; or the back
     * face of a closed surface: the ray's path in S' is the straight line from x'_from, so
     * sign(num) = sign(n . D') at every hit (s > 0), and num > 0 faces away from the ray. */
    int16 keep = (first + lane < T) & ~(fv.speed < 0.0f) & (num != 0.0f) & (num - num == 0.0f) &
                 ~(cull & (num > 0.0f));

    /* Conservative screen box of the curved image. Aberration maps the great circles of the
     * edges (seen from x'_from in S') to circles of geodesic curvature <= beta gamma in S, so
     * each edge's image lies within h = kappa l^2 / 4 of the geodesic between its vertices'
     * directions d_i (l: their angle). The pinhole maps geodesics to straight lines and
     * stretches angles by at most 1 / cos^2 of the off-axis angle, so the box of the
     * projected d_i (cl/vertices.cl), widened by h / cos^2, holds the image. Triangles too large or too
     * close to the camera plane for that bound take the whole screen (binning's per-tile
     * edge test still prunes); small ones wholly behind the camera are dropped. */
    float16 c0 = p[2].v, c1 = p[5].v, c2 = p[8].v;
    int16 one_side = ((c0 > 0.0f) & (c1 > 0.0f) & (c2 > 0.0f)) | ((c0 < 0.0f) & (c1 < 0.0f) & (c2 < 0.0f));
    /* the pinhole stretches angles, so the projected distance bounds the angle l */
    float16 l2 = max16(max16(dist2_16(p[0].v, p[1].v, p[3].v, p[4].v), dist2_16(p[3].v, p[4].v, p[6].v, p[7].v)),
                       dist2_16(p[6].v, p[7].v, p[0].v, p[1].v));
    float16 kappa = fv.speed * fv.gamma;
    float16 h = 0.25f * kappa * l2 * 1.0001f + 1e-5f + 2e-6f * fv.gamma * fv.gamma;
    float16 c_min = min16(min16(c0, c1), c2) - h;
    int16 small = one_side & (l2 < 0.04f) & (kappa * kappa * l2 < 1.0f);
    keep &= ~(small & (max16(max16(c0, c1), c2) < -h));                    /* behind */
    int16 bounded = small & (c_min > 0.05f);
    float W = (float)view->width, H = (float)view->height;
    float16 margin = h / (c_min * c_min) * 1.001f + 1e-6f;
    float16 sx_lo = min16(min16(p[0].v, p[3].v), p[6].v) - margin, sx_hi = max16(max16(p[0].v, p[3].v), p[6].v) + margin;
    float16 sy_lo = min16(min16(p[1].v, p[4].v), p[7].v) - margin, sy_hi = max16(max16(p[1].v, p[4].v), p[7].v) + margin;
    /* screen coordinates -> pixel indices (samples at index + view->sample, the pixel
     * centres (0.5) unless a render.spp pass shifts them); unbounded: the screen */
    float ox = view->sample.x, oy = view->sample.y;
    float16 x_lo = bounded ? (sx_lo / view->tan_half_fov_x + 1.0f) * 0.5f * W - ox : (float16)(0.0f);
    float16 x_hi = bounded ? (sx_hi / view->tan_half_fov_x + 1.0f) * 0.5f * W - ox : (float16)(W - 1.0f);
    float16 y_lo = bounded ? (1.0f - sy_hi / view->tan_half_fov_y) * 0.5f * H - oy : (float16)(0.0f);
    float16 y_hi = bounded ? (1.0f - sy_lo / view->tan_half_fov_y) * 0.5f * H - oy : (float16)(H - 1.0f);
    /* The pixel samples inside the box (with PIXEL_EPS of margin for the rounding of the
     * projection); none, or off screen (NaN fails too): dropped. */
    float16 fx_lo = __builtin_elementwise_ceil(max16(x_lo - PIXEL_EPS, (float16)(0.0f)));
    float16 fx_hi = __builtin_elementwise_floor(min16(x_hi + PIXEL_EPS, (float16)(W - 1.0f)));
    float16 fy_lo = __builtin_elementwise_ceil(max16(y_lo - PIXEL_EPS, (float16)(0.0f)));
    float16 fy_hi = __builtin_elementwise_floor(min16(y_hi + PIXEL_EPS, (float16)(H - 1.0f)));
    keep &= (fx_lo <= fx_hi) & (fy_lo <= fy_hi);

    /* Edge functions, oriented so that all three are >= 0 exactly where the backward ray
     * meets the triangle in front of the camera: then D' = sum c_i w_i with c_i = E_i / num
     * >= 0. Negation is exact, so a shared edge still gives exactly opposite values. */
    float16 orient = num > 0.0f ? (float16)(1.0f) : (float16)(-1.0f);
    PixelForms e0 = pixel_forms(view, &fv, edge_normal(w1, w2, v1, v2), orient);
    PixelForms e1 = pixel_forms(view, &fv, edge_normal(w2, w0, v2, v0), orient);
    PixelForms e2 = pixel_forms(view, &fv, edge_normal(w0, w1, v0, v1), orient);
    PixelForms den = pixel_forms(view, &fv, normal, (float16)(1.0f));

    /* One pixel centre in the box (most triangles at a million): its key, with raster.cl's
     * arithmetic; count_tiles stores it in the Time-Buffer and the triangle skips raster. */
    int16 one_pixel = (fx_lo == fx_hi) & (fy_lo == fy_hi) & ((flag.v & TB_TRANSLUCENT) == 0);
    float16 row_x = view->p00.x + fy_lo * view->py.x, row_y = view->p00.y + fy_lo * view->py.y;
    float16 row_z = view->p00.z + fy_lo * view->py.z;
    float16 dx = row_x + fx_lo * view->px.x, dy = row_y + fx_lo * view->px.y, dz = row_z + fx_lo * view->px.z;
    FloatLanes r = {dx * dx + dy * dy + dz * dz};
    for (int j = 0; j < LANES; ++j)             /* lane by lane with the intrinsic, as raster */
        r.s[j] = sqrtf_(r.s[j]);
    int16 inside = (form_at(e0, fx_lo, fy_lo, r.v) >= 0.0f) & (form_at(e1, fx_lo, fy_lo, r.v) >= 0.0f) &
                   (form_at(e2, fx_lo, fy_lo, r.v) >= 0.0f);
    FloatLanes s = {num * r.v / form_at(den, fx_lo, fy_lo, r.v)};
    IntLanes state = {(keep & one_pixel & inside & (s.v > 0.0f)) ? (int16)(TB_ONE_PIXEL)
                      : (keep & ~one_pixel) ? (int16)(TB_BINNED) : (int16)(TB_DROPPED)};

    FloatLanes x0 = {fx_lo}, x1 = {fx_hi}, y0 = {fy_lo}, y1 = {fy_hi}, n = {num};
    int last = mini(LANES, T - first);
    for (int j = 0; j < last; ++j) {
        int t = first + j;
        binned[t] = (uchar)state.s[j];
        int px_lo = (int)x0.s[j], px_hi = (int)x1.s[j], py_lo = (int)y0.s[j], py_hi = (int)y1.s[j];
        if (state.s[j] == TB_ONE_PIXEL)         /* (its pixel, high word of its key) */
            tile_box[t] = (int4)(py_lo * (int)W + px_lo, (int)~as_uint(s.s[j]), 0, 0);
        if (state.s[j] != TB_BINNED)            /* only binned triangles are read again */
            continue;
        __global float* out = (__global float*)(setup + t);
        store_form(out, e0, j);
        store_form(out + 4, e1, j);
        store_form(out + 8, e2, j);
        store_form(out + 12, den, j);
        out[16] = n.s[j];                       /* TriRows */
        out[17] = (flag.s[j] & TB_TRANSLUCENT) ? 1.0f : 0.0f;
        out[18] = y0.s[j];                      /* raster rows outside skip it */
        out[19] = y1.s[j];
        tile_box[t] = (int4)(px_lo / TILE_W, py_lo / TILE_H, px_hi / TILE_W, py_hi / TILE_H);
    }
}
