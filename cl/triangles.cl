/* Stage 2: per-triangle setup (host: tbuffer/triangles.py).
 *
 * For each triangle, in its own rest frame S', relative to the imaging event x'_from:
 *  - the three edge functions and the hit-distance denominator as `a x + b y + c + e r`
 *    in the pixel (x, y) (DESIGN.md section 3, step 4);
 *  - a conservative tile box of its curved screen image: the cap of S' directions that
 *    holds the triangle maps to a cap of S directions (aberration maps circles to circles),
 *    and a cap projects to a conic whose bounding box has a closed form.
 */
#pragma OPENCL FP_CONTRACT OFF   /* keep cross products antisymmetric: no cracks */
#include "tb_relativity.h"

#ifndef TILE_W
#define TILE_W 16
#endif
#ifndef TILE_H
#define TILE_H 16
#endif
#define PIXEL_EPS 0.01f      /* pixels of margin around a triangle's conservative box */

/* Cross product written out, so that cross(a, b) == -cross(b, a) bit for bit. */
inline float3 cross_exact(float3 a, float3 b)
{
    return (float3)(a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x);
}

/* Coefficients of M.(A p) + e r with p = p00 + x px + y py. */
inline float4 pixel_form(__constant const View* view, const FrameView fv, float3 m)
{
    float3 am = boost_apply(fv, m);
    return (float4)(dot3(view->px.xyz, am), dot3(view->py.xyz, am), dot3(view->p00.xyz, am),
                    dot3(fv.gbeta.xyz, m));
}

/* Pixel range [lo, hi] along one screen axis of a cap (axis cap_axis, cos/sin of its
 * radius), for the camera axis `side` (right or up). Returns false when the cap reaches
 * behind the camera plane (the caller then takes the whole screen). */
inline bool cap_extent(float3 cap_axis, float cos_r, float sin_r, float3 forward, float3 side,
                       float* lo, float* hi)
{
    float cf = dot3(cap_axis, forward), cs = dot3(cap_axis, side);
    if (cf <= sin_r * 1.0001f + 1e-6f)
        return false;
    float den = cf * cf - sin_r * sin_r;
    float root = sin_r * sqrt(maxf(cf * cf + cs * cs - sin_r * sin_r, 0.0f));
    *lo = (cs * cf - root) / den;
    *hi = (cs * cf + root) / den;
    return true;
}

__kernel void setup_triangles(__global const float4* v0_object, __global const float4* v1_object,
                              __global const float4* v2_object, __global const int* frame_index,
                              __global const uchar* flags,
                              __constant const View* view, __global const FrameView* frames,
                              __global TriSetup* setup, __global int4* tile_box)
{
    int i = get_global_id(0);
    if (i >= view->counts.w)
        return;
    const FrameView fv = frames[frame_index[i]];
    if (fv.bhat.w < 0.0f) {                     /* frame left out of this render */
        tile_box[i] = (int4)(1, 1, 0, 0);
        return;
    }
    float3 w0 = v0_object[i].xyz - fv.x_from.xyz;
    float3 w1 = v1_object[i].xyz - fv.x_from.xyz;
    float3 w2 = v2_object[i].xyz - fv.x_from.xyz;
    float3 n0 = cross_exact(w1, w2), n1 = cross_exact(w2, w0), n2 = cross_exact(w0, w1);
    float3 normal = cross_exact(w1 - w0, w2 - w0);
    float num = dot3(normal, w0);

    /* Oriented so that all three are >= 0 exactly where the backward ray meets the
     * triangle in front of the camera: then D' = sum c_i w_i with c_i = E_i / num >= 0.
     * Negation is exact, so a shared edge still gives exactly opposite values. */
    float orient = num > 0.0f ? 1.0f : -1.0f;
    TriSetup ts;
    ts.edge[0] = orient * pixel_form(view, fv, n0);
    ts.edge[1] = orient * pixel_form(view, fv, n1);
    ts.edge[2] = orient * pixel_form(view, fv, n2);
    ts.den = pixel_form(view, fv, normal);
    uchar flag = flags[i];
    ts.misc = (float4)(num, (flag & TB_TRANSLUCENT) ? 1.0f : 0.0f, 0.0f, -1.0f);

    /* One straight path for every triangle (PoCL vectorises it across work-items);
     * `visible` collects the reasons to drop it. */
    bool visible = num != 0.0f && num - num == 0.0f;     /* not edge-on, finite */
    /* Back face of a closed surface: the ray's path in S' is the straight line from x'_from,
     * so sign(num) = sign(n . D') at every hit (s > 0); num > 0 faces away from the ray. */
    visible = visible && !((flag & TB_CULL_BACK) && num > 0.0f);

    /* Cap of S' directions holding the triangle (exact while its radius is < 90 degrees).
     * Radii come from chords |u - axis|, which stay accurate for tiny triangles (a cosine
     * near 1 does not); the slack covers float rounding, more of it at high gamma. */
    float slack = 1e-5f + 2e-6f * fv.gbeta.w * fv.gbeta.w;
    float3 u0 = unit3(w0), u1 = unit3(w1), u2 = unit3(w2);
    float3 axis = unit3(u0 + u1 + u2);
    float chord = sqrt(maxf(maxf(dist2(axis, u0), dist2(axis, u1)), dist2(axis, u2)))
                  * 1.0001f + slack;
    float cos_r = 1.0f - 0.5f * chord * chord;
    /* The cap's boundary points in the plane of axis and beta map to the ends of a diameter
     * of the image cap (aberration is symmetric about beta); at rest the map is the identity. */
    float3 b = fv.bhat.xyz;
    float3 perp = b - dot3(b, axis) * axis;
    float3 other = absf(axis.x) < 0.9f ? (float3)(1.0f, 0.0f, 0.0f) : (float3)(0.0f, 1.0f, 0.0f);
    perp = dot3(perp, perp) < 1e-12f ? other : perp;
    perp = unit3(perp - dot3(perp, axis) * axis);
    float sin_r = chord * sqrt(maxf(1.0f - 0.25f * chord * chord, 0.0f));
    float3 d_plus = camera_direction_from_object(fv, cos_r * axis + sin_r * perp);
    float3 d_minus = camera_direction_from_object(fv, cos_r * axis - sin_r * perp);
    float3 d_axis = camera_direction_from_object(fv, axis);
    float3 mid = d_plus + d_minus;
    float3 cap = unit3(mid);
    float chord_cap = sqrt(dist2(cap, d_plus)) * 1.0001f + slack;
    float cos_cap = 1.0f - 0.5f * chord_cap * chord_cap;
    bool bounded = cos_r > 0.0f && dot3(mid, mid) > 1e-12f && cos_cap > 0.0f &&
                   dist2(cap, d_axis) <= chord_cap * chord_cap;
    float sin_cap = chord_cap * sqrt(maxf(1.0f - 0.25f * chord_cap * chord_cap, 0.0f));
    visible = visible && !(bounded && dot3(cap, view->forward.xyz) < -sin_cap);  /* behind */

    int W = view->size.x, H = view->size.y;
    float sx_lo, sx_hi, sy_lo, sy_hi;
    bounded = bounded &&
        cap_extent(cap, cos_cap, sin_cap, view->forward.xyz, view->right.xyz, &sx_lo, &sx_hi) &&
        cap_extent(cap, cos_cap, sin_cap, view->forward.xyz, view->up.xyz, &sy_lo, &sy_hi);
    /* screen coordinates -> pixel indices (pixel centres at index + 0.5); else the screen */
    float x_lo = bounded ? (sx_lo / view->lens.x + 1.0f) * 0.5f * W - 0.5f : 0.0f;
    float x_hi = bounded ? (sx_hi / view->lens.x + 1.0f) * 0.5f * W - 0.5f : W - 1.0f;
    float y_lo = bounded ? (1.0f - sy_hi / view->lens.y) * 0.5f * H - 0.5f : 0.0f;
    float y_hi = bounded ? (1.0f - sy_lo / view->lens.y) * 0.5f * H - 0.5f : H - 1.0f;
    /* The pixel centres inside the box (with PIXEL_EPS of margin for the rounding of the
     * projection); none, or off screen (NaN fails too): dropped. */
    float fx_lo = ceil(maxf(x_lo - PIXEL_EPS, 0.0f)), fx_hi = floor(minf(x_hi + PIXEL_EPS, W - 1.0f));
    float fy_lo = ceil(maxf(y_lo - PIXEL_EPS, 0.0f)), fy_hi = floor(minf(y_hi + PIXEL_EPS, H - 1.0f));
    visible = visible && fx_lo <= fx_hi && fy_lo <= fy_hi;
    int px_lo = visible ? (int)fx_lo : 0, px_hi = visible ? (int)fx_hi : 0;
    int py_lo = visible ? (int)fy_lo : 0, py_hi = visible ? (int)fy_hi : 0;
    ts.misc.zw = (float2)(py_lo, py_hi);        /* raster rows outside skip the triangle */
    setup[i] = ts;
    tile_box[i] = visible ? (int4)(px_lo / TILE_W, py_lo / TILE_H, px_hi / TILE_W, py_hi / TILE_H)
                          : (int4)(1, 1, 0, 0);
}
