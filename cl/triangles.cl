/* Stage 2b: per-triangle setup (host: tbuffer/pipeline/triangles.py).
 *
 * For each triangle, assembled from its vertices' setup (cl/vertices.cl), in its own rest
 * frame S', relative to the imaging event x'_from:
 *  - the three edge functions and the hit-distance denominator as `a x + b y + c + e r`
 *    in the pixel (x, y) (DESIGN.md section 3, step 4);
 *  - a conservative box of the pixel centres its curved screen image may cover, from the
 *    vertices' S directions and a bound on the curvature of the edges' images; back faces
 *    of closed surfaces and triangles that cover no pixel centre are dropped here.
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
                              __global const float4* w_object,
                              __global const float4* d_camera, __global const int* frame_index,
                              __global const uchar* flags, __global const uchar* cluster_visible,
                              __constant const View* view, __global const FrameView* frames,
                              __global TriSetup* setup, __global int4* tile_box,
                              __global ulong* point_key, __global int* point_pixel)
{
    int i = get_global_id(0);
    if (i >= view->triangles)
        return;
    const FrameView fv = frames[frame_index[i]];
    /* a work-group is a cluster (cl/clusters.cl): dropped whole, or frame left out */
    if (!cluster_visible[get_group_id(0)] || fv.bhat.w < 0.0f) {
        tile_box[i] = (int4)(1, 1, 0, 0);
        point_key[i] = 0;
        return;
    }
    int4 f = faces[i];
    float3 w0 = w_object[f.x].xyz, w1 = w_object[f.y].xyz, w2 = w_object[f.z].xyz;
    float3 v0 = v_object[f.x].xyz, v1 = v_object[f.y].xyz, v2 = v_object[f.z].xyz;
    float3 n0 = edge_normal(w1, w2, v1, v2), n1 = edge_normal(w2, w0, v2, v0);
    float3 n2 = edge_normal(w0, w1, v0, v1);
    float3 normal = cross3(v1 - v0, v2 - v0);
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
    ts.rows.num = num;
    ts.rows.translucent = (flag & TB_TRANSLUCENT) ? 1.0f : 0.0f;

    /* One straight path for every triangle (PoCL vectorises it across work-items);
     * `visible` collects the reasons to drop it. */
    bool visible = num != 0.0f && num - num == 0.0f;     /* not edge-on, finite */
    /* Back face of a closed surface: the ray's path in S' is the straight line from x'_from,
     * so sign(num) = sign(n . D') at every hit (s > 0); num > 0 faces away from the ray. */
    visible = visible && !((flag & TB_CULL_BACK) && num > 0.0f);

    /* Conservative screen box of the curved image. Aberration maps the great circles of the
     * edges (seen from x'_from in S') to circles of geodesic curvature <= beta gamma in S, so
     * each edge's image lies within h = kappa l^2 / 4 of the geodesic between its vertices'
     * directions d_i (l: their angle, <= the chord). The pinhole maps geodesics to straight
     * lines and stretches angles by at most 1 / cos^2 of the off-axis angle, so the box of
     * the projected d_i, widened by h / cos^2, holds the image. Triangles too large or too
     * close to the camera plane for that bound take the whole screen (binning's per-tile
     * edge test still prunes); small ones wholly behind the camera are dropped. */
    float3 fwd = view->forward.xyz;
    float3 d0 = d_camera[f.x].xyz, d1 = d_camera[f.y].xyz, d2 = d_camera[f.z].xyz;
    float chord2 = maxf(maxf(dist2(d0, d1), dist2(d1, d2)), dist2(d2, d0));
    float kappa = fv.bhat.w * fv.gbeta.w;
    float h = 0.25f * kappa * chord2 * 1.0001f + 1e-5f + 2e-6f * fv.gbeta.w * fv.gbeta.w;
    float c0 = dot3(d0, fwd), c1 = dot3(d1, fwd), c2 = dot3(d2, fwd);
    float c_min = minf(minf(c0, c1), c2) - h;
    bool small = chord2 < 0.04f && kappa * kappa * chord2 < 1.0f;
    visible = visible && !(small && maxf(maxf(c0, c1), c2) < -h);      /* behind */
    bool bounded = small && c_min > 0.05f;
    float3 right = view->right.xyz, up = view->up.xyz;
    float sx0 = dot3(d0, right) / c0, sx1 = dot3(d1, right) / c1, sx2 = dot3(d2, right) / c2;
    float sy0 = dot3(d0, up) / c0, sy1 = dot3(d1, up) / c1, sy2 = dot3(d2, up) / c2;
    float margin = h / (c_min * c_min) * 1.001f + 1e-6f;
    float sx_lo = minf(minf(sx0, sx1), sx2) - margin, sx_hi = maxf(maxf(sx0, sx1), sx2) + margin;
    float sy_lo = minf(minf(sy0, sy1), sy2) - margin, sy_hi = maxf(maxf(sy0, sy1), sy2) + margin;

    int W = view->width, H = view->height;
    /* screen coordinates -> pixel indices (pixel centres at index + 0.5); else the screen */
    float x_lo = bounded ? (sx_lo / view->tan_half_fov_x + 1.0f) * 0.5f * W - 0.5f : 0.0f;
    float x_hi = bounded ? (sx_hi / view->tan_half_fov_x + 1.0f) * 0.5f * W - 0.5f : W - 1.0f;
    float y_lo = bounded ? (1.0f - sy_hi / view->tan_half_fov_y) * 0.5f * H - 0.5f : 0.0f;
    float y_hi = bounded ? (1.0f - sy_lo / view->tan_half_fov_y) * 0.5f * H - 0.5f : H - 1.0f;
    /* The pixel centres inside the box (with PIXEL_EPS of margin for the rounding of the
     * projection); none, or off screen (NaN fails too): dropped. */
    float fx_lo = ceilf_(maxf(x_lo - PIXEL_EPS, 0.0f)), fx_hi = floorf_(minf(x_hi + PIXEL_EPS, W - 1.0f));
    float fy_lo = ceilf_(maxf(y_lo - PIXEL_EPS, 0.0f)), fy_hi = floorf_(minf(y_hi + PIXEL_EPS, H - 1.0f));
    visible = visible && fx_lo <= fx_hi && fy_lo <= fy_hi;
    int px_lo = visible ? (int)fx_lo : 0, px_hi = visible ? (int)fx_hi : 0;
    int py_lo = visible ? (int)fy_lo : 0, py_hi = visible ? (int)fy_hi : 0;
    ts.rows.first_row = (float)py_lo;           /* raster rows outside skip the triangle */
    ts.rows.last_row = (float)py_hi;

    /* One pixel centre in the box (most triangles at a million): its key is computed here,
     * with raster.cl's arithmetic (FP_CONTRACT off in both), and scatter_points stores it;
     * the triangle skips binning and raster. */
    bool single = visible && px_lo == px_hi && py_lo == py_hi && !(flag & TB_TRANSLUCENT);
    float xf = (float)px_lo, yf = (float)py_lo;
    float3 row = view->p00.xyz + yf * view->py.xyz;
    float dx = row.x + xf * view->px.x, dy = row.y + xf * view->px.y, dz = row.z + xf * view->px.z;
    float r = sqrtf_(dx * dx + dy * dy + dz * dz);
    bool inside = form1(ts.edge[0], xf, yf, r) >= 0.0f && form1(ts.edge[1], xf, yf, r) >= 0.0f &&
                  form1(ts.edge[2], xf, yf, r) >= 0.0f;
    float s = num * r / form1(ts.den, xf, yf, r);
    point_key[i] = single && inside && s > 0.0f ? ((ulong)(~as_uint(s)) << 32) | (ulong)i : 0;
    point_pixel[i] = py_lo * W + px_lo;

    if (visible && !single)                     /* only binned triangles are read again */
        setup[i] = ts;
    tile_box[i] = visible && !single ?
        (int4)(px_lo / TILE_W, py_lo / TILE_H, px_hi / TILE_W, py_hi / TILE_H) : (int4)(1, 1, 0, 0);
}
