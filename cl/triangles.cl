/* Stage 2b: per-triangle setup (host: tbuffer/pipeline/triangles.py).
 *
 * For each triangle, assembled from its vertices' setup (cl/vertices.cl), in its own rest
 * frame S', relative to the imaging event x'_from:
 *  - the three edge functions and the hit-distance denominator as `a x + b y + c + e r`
 *    in the pixel (x, y) (docs/ARCHITECTURE.md, One frame);
 *  - a conservative box of the pixel centres its curved screen image may cover, from the
 *    vertices' S directions and a bound on the curvature of the edges' images; back faces
 *    of closed surfaces and triangles that cover no pixel centre are dropped here.
 */
#pragma OPENCL FP_CONTRACT OFF   /* keep cross products antisymmetric: no cracks */
#pragma OPENCL EXTENSION cl_khr_int64_base_atomics : enable
#pragma OPENCL EXTENSION cl_khr_int64_extended_atomics : enable
#include "tb_relativity.h"

#ifndef TILE_W
#define TILE_W 16
#endif
#ifndef TILE_H
#define TILE_H 16
#endif
#define PIXEL_EPS 0.01f      /* pixels of margin around a triangle's conservative box */

/* cross(w_a, w_b), the normal of the plane through x'_from and an edge, computed as
 * cross(w_lo, v_hi - v_lo): far from x'_from the w are long and nearly parallel, and their
 * cross product loses most of its digits, the short edge v_hi - v_lo does not. lo/hi order
 * the ends by position, so the two triangles on an edge compute the same vector and their
 * edge functions are exact negatives (no cracks). */
inline float3 edge_normal(float3 wa, float3 wb, float3 va, float3 vb)
{
    bool swap = va.x > vb.x || (va.x == vb.x && (va.y > vb.y || (va.y == vb.y && va.z > vb.z)));
    float3 n = swap ? cross3(wb, va - vb) : cross3(wa, vb - va);
    return swap ? -n : n;
}

/* a x + b y + c + e r at one pixel, in raster.cl's order of operations (form16) */
inline float form1(float4 f, float x, float y, float r)
{
    return f.x * x + (f.y * y + f.z) + f.w * r;
}

/* Coefficients of M.(A p) + e r with p = p00 + x px + y py. */
inline float4 pixel_form(__constant const View* view, const FrameView fv, float3 m)
{
    float3 am = boost_apply(fv, m);
    return (float4)(dot3(view->px.xyz, am), dot3(view->py.xyz, am), dot3(view->p00.xyz, am),
                    dot3(fv.gbeta.xyz, m));
}

__kernel void setup_triangles(__global const int4* faces, __global const float4* v_object,
                              __global const float4* screen, __global const int* frame_index,
                              __global const uchar* flags, __global const uchar* cluster_visible,
                              __constant const View* view, __global const FrameView* frames,
                              __global TriSetup* setup, __global int4* tile_box,
                              __global uchar* binned, __global volatile ulong* tbuffer,
                              int cull_back)
{
    int i = get_global_id(0);
    if (i >= view->triangles)
        return;
    /* A work-group is a cluster (cl/clusters.cl): a culled one is skipped whole here and by
     * every later stage, so it writes nothing. In the others, a triangle is binned (binned[i]
     * = 1, with its setup and tile box) or dropped. The checks run cheapest first and return early: PoCL
     * runs this kernel one work-item at a time (its float3 arithmetic is not vectorised
     * across work-items), so a dropped triangle costs only the tests before its exit. */
    if (!cluster_visible[get_group_id(0)])
        return;
    binned[i] = 0;
    const FrameView fv = frames[frame_index[i]];
    if (fv.bhat.w < 0.0f)                       /* frame left out */
        return;
    int4 f = faces[i];
    float3 v0 = v_object[f.x].xyz, v1 = v_object[f.y].xyz, v2 = v_object[f.z].xyz;
    float3 w0 = v0 - fv.x_from.xyz;            /* relative to x'_from, as cl/vertices.cl */
    float3 normal = cross3(v1 - v0, v2 - v0);
    float num = dot3(normal, w0);
    uchar flag = flags[i];
    /* Edge-on or not finite; or the back face of a closed surface: the ray's path in S' is
     * the straight line from x'_from, so sign(num) = sign(n . D') at every hit (s > 0), and
     * num > 0 faces away from the ray. */
    if (!(num != 0.0f && num - num == 0.0f) || (cull_back && (flag & TB_CULL_BACK) && num > 0.0f))
        return;

    /* Conservative screen box of the curved image. Aberration maps the great circles of the
     * edges (seen from x'_from in S') to circles of geodesic curvature <= beta gamma in S, so
     * each edge's image lies within h = kappa l^2 / 4 of the geodesic between its vertices'
     * directions d_i (l: their angle). The pinhole maps geodesics to straight lines and
     * stretches angles by at most 1 / cos^2 of the off-axis angle, so the box of the
     * projected d_i (cl/vertices.cl), widened by h / cos^2, holds the image. Triangles too large or too
     * close to the camera plane for that bound take the whole screen (binning's per-tile
     * edge test still prunes); small ones wholly behind the camera are dropped. */
    float4 p0 = screen[f.x], p1 = screen[f.y], p2 = screen[f.z];
    float c0 = p0.z, c1 = p1.z, c2 = p2.z;
    bool one_side = (c0 > 0.0f && c1 > 0.0f && c2 > 0.0f) || (c0 < 0.0f && c1 < 0.0f && c2 < 0.0f);
    /* the pinhole stretches angles, so the projected distance bounds the angle l */
    float l2 = maxf(maxf(dist2_2(p0.xy, p1.xy), dist2_2(p1.xy, p2.xy)), dist2_2(p2.xy, p0.xy));
    float kappa = fv.bhat.w * fv.gbeta.w;
    float h = 0.25f * kappa * l2 * 1.0001f + 1e-5f + 2e-6f * fv.gbeta.w * fv.gbeta.w;
    float c_min = minf(minf(c0, c1), c2) - h;
    bool small = one_side && l2 < 0.04f && kappa * kappa * l2 < 1.0f;
    if (small && maxf(maxf(c0, c1), c2) < -h)                          /* behind */
        return;
    bool bounded = small && c_min > 0.05f;
    int W = view->width, H = view->height;
    float x_lo = 0.0f, x_hi = W - 1.0f, y_lo = 0.0f, y_hi = H - 1.0f;  /* else the screen */
    if (bounded) {
        float margin = h / (c_min * c_min) * 1.001f + 1e-6f;
        float sx_lo = minf(minf(p0.x, p1.x), p2.x) - margin, sx_hi = maxf(maxf(p0.x, p1.x), p2.x) + margin;
        float sy_lo = minf(minf(p0.y, p1.y), p2.y) - margin, sy_hi = maxf(maxf(p0.y, p1.y), p2.y) + margin;
        /* screen coordinates -> pixel indices (samples at index + view->sample, the pixel
         * centres (0.5) unless a render.spp pass shifts them) */
        float ox = view->sample.x, oy = view->sample.y;
        x_lo = (sx_lo / view->tan_half_fov_x + 1.0f) * 0.5f * W - ox;
        x_hi = (sx_hi / view->tan_half_fov_x + 1.0f) * 0.5f * W - ox;
        y_lo = (1.0f - sy_hi / view->tan_half_fov_y) * 0.5f * H - oy;
        y_hi = (1.0f - sy_lo / view->tan_half_fov_y) * 0.5f * H - oy;
    }
    /* The pixel samples inside the box (with PIXEL_EPS of margin for the rounding of the
     * projection); none, or off screen (NaN fails too): dropped. */
    float fx_lo = ceilf_(maxf(x_lo - PIXEL_EPS, 0.0f)), fx_hi = floorf_(minf(x_hi + PIXEL_EPS, W - 1.0f));
    float fy_lo = ceilf_(maxf(y_lo - PIXEL_EPS, 0.0f)), fy_hi = floorf_(minf(y_hi + PIXEL_EPS, H - 1.0f));
    if (!(fx_lo <= fx_hi && fy_lo <= fy_hi))
        return;
    int px_lo = (int)fx_lo, px_hi = (int)fx_hi, py_lo = (int)fy_lo, py_hi = (int)fy_hi;

    /* Edge functions, oriented so that all three are >= 0 exactly where the backward ray
     * meets the triangle in front of the camera: then D' = sum c_i w_i with c_i = E_i / num
     * >= 0. Negation is exact, so a shared edge still gives exactly opposite values. */
    float3 w1 = v1 - fv.x_from.xyz, w2 = v2 - fv.x_from.xyz;
    float orient = num > 0.0f ? 1.0f : -1.0f;
    TriSetup ts;
    ts.edge[0] = orient * pixel_form(view, fv, edge_normal(w1, w2, v1, v2));
    ts.edge[1] = orient * pixel_form(view, fv, edge_normal(w2, w0, v2, v0));
    ts.edge[2] = orient * pixel_form(view, fv, edge_normal(w0, w1, v0, v1));
    ts.den = pixel_form(view, fv, normal);
    ts.rows.num = num;
    ts.rows.translucent = (flag & TB_TRANSLUCENT) ? 1.0f : 0.0f;
    ts.rows.first_row = (float)py_lo;           /* raster rows outside skip the triangle */
    ts.rows.last_row = (float)py_hi;

    /* One pixel centre in the box (most triangles at a million): its key is computed here,
     * with raster.cl's arithmetic (FP_CONTRACT off in both), and goes straight into the
     * Time-Buffer (atom_max, as raster's); the triangle skips binning and raster. */
    if (px_lo == px_hi && py_lo == py_hi && !(flag & TB_TRANSLUCENT)) {
        float xf = (float)px_lo, yf = (float)py_lo;
        float3 row = view->p00.xyz + yf * view->py.xyz;
        float dx = row.x + xf * view->px.x, dy = row.y + xf * view->px.y, dz = row.z + xf * view->px.z;
        float r = sqrtf_(dx * dx + dy * dy + dz * dz);
        bool inside = form1(ts.edge[0], xf, yf, r) >= 0.0f &&
                      form1(ts.edge[1], xf, yf, r) >= 0.0f && form1(ts.edge[2], xf, yf, r) >= 0.0f;
        float s = num * r / form1(ts.den, xf, yf, r);
        if (inside && s > 0.0f)
            atom_max(&tbuffer[py_lo * W + px_lo], ((ulong)(~as_uint(s)) << 32) | (ulong)i);
        return;
    }
    setup[i] = ts;                              /* only binned triangles are read again */
    tile_box[i] = (int4)(px_lo / TILE_W, py_lo / TILE_H, px_hi / TILE_W, py_hi / TILE_H);
    binned[i] = 1;
}
