/* Binning of the exact shadow lists (host: tbuffer/pipeline/shadows.py).
 *
 * One work-item per occluder triangle of one light, looping over the emission-time slices. A photon emitted
 * at light-frame time t_E meets an occluder point at distance r from the light at time
 * t_E + r / c, so for slice [e0, e1] the triangle matters only over [e0 + r_lo / c, t_hi]:
 * r_lo a lower bound of its distance (refined over the range), t_hi the latest time one of
 * its vertices meets the light cone of e1 (t - |x(t)|/c increases along a worldline and |x|
 * is convex, so then every point of the triangle has t - |x|/c >= e1). Over that range the
 * triangle lies in the convex hull of its vertices at the two ends (6 points). Per cube face
 * the hull is clipped to z >= r_lo / sqrt(3) (a face's directions at distance r have
 * z >= r / sqrt(3)) and projected from the light: a conservative box of tiles. Only tiles
 * that receivers look up (the occupancy bits of shadow_window.cl) get the triangle.
 * Per light, shadow_bin_count counts per tile (atomic_inc) and keeps the boxes, shadow_scan
 * turns the counts into list starts, and shadow_bin_fill fills the lists (the order inside a
 * tile depends on the schedule; the visibility product does not, up to the float rounding of
 * products of several translucent surfaces).
 *
 * Worldlines: vertex j of triangle i is at x0[3i+j].xyz + (t - x0[3i+j].w) v[3i+j].xyz
 * (light frame, relative to the light).
 */
#include "tb_shadow.h"

inline float3 at_time(float4 x0, float4 v, float t) { return x0.xyz + (t - x0.w) * v.xyz; }

/* Time t >= t_emit at which the worldline (x0, v) meets the light cone of emission t_emit. */
inline float cone_time(float4 x0, float4 v, float t_emit, float c)
{
    float delta = t_emit - x0.w;
    float a = c * c - dot3(v.xyz, v.xyz);
    float half_b = c * c * delta + dot3(x0.xyz, v.xyz);
    float disc = maxf(half_b * half_b - a * (c * c * delta * delta - dot3(x0.xyz, x0.xyz)), 0.0f);
    return x0.w + (half_b + sqrtf_(disc)) / a;
}

/* Lower bound of the distance from the light (origin) to the hull of p[6]: to its box. */
inline float distance_lo(const float3* p)
{
    float3 lo = p[0], hi = p[0];
    for (int j = 1; j < 6; ++j) {
        lo = min3(lo, p[j]);
        hi = max3(hi, p[j]);
    }
    float3 d = max3(max3(lo, -hi), (float3)(0.0f));
    return len3(d);
}

inline void hull(__global const float4* x0, __global const float4* v, int i, float a, float b,
                 float3* p)
{
    for (int j = 0; j < 3; ++j) {
        p[j] = at_time(x0[3 * i + j], v[3 * i + j], a);
        p[3 + j] = at_time(x0[3 * i + j], v[3 * i + j], b);
    }
}

/* The cube face of direction v, as cube_tile (tb_shadow.h) picks it, or -1 within 0.1%
 * of a tie between two axes (where rounding could pick the other face). */
inline int cube_face(float3 v)
{
    float3 a = (float3)(absf(v.x), absf(v.y), absf(v.z));
    float major = maxf(a.x, maxf(a.y, a.z)), lim = 0.999f * major;
    int n_near = (a.x >= lim) + (a.y >= lim) + (a.z >= lim);
    if (n_near > 1)
        return -1;
    return (a.x >= a.y && a.x >= a.z) ? (v.x > 0.0f ? 0 : 1)
         : (a.y >= a.z ? (v.y > 0.0f ? 2 : 3) : (v.z > 0.0f ? 4 : 5));
}

/* The face-coordinate box [x_lo, x_hi] x [y_lo, y_hi] in the fine cells of fine_cell
 * (tb_shadow.h), packed lo_x | hi_x << 8 | lo_y << 16 | hi_y << 24: a receiver whose cell
 * lies outside it cannot see the triangle through this face in this slice. */
inline uint fine_box(float x_lo, float x_hi, float y_lo, float y_hi)
{
    int fx0 = fine_cell(x_lo + 1.0f), fx1 = fine_cell(x_hi + 1.0f);
    int fy0 = fine_cell(1.0f - y_hi), fy1 = fine_cell(1.0f - y_lo);
    return (uint)fx0 | ((uint)fx1 << 8) | ((uint)fy0 << 16) | ((uint)fy1 << 24);
}

/* The tile boxes of hull p[6] on the six faces (into box[6]), counting occupied tiles. */
inline void box_faces(const float3* p, int g, __global const float4* faces,
                      __global const uint* occupied, __global int* counts, int base,
                      __global uint2* box)
{
    float h = distance_lo(p) * 0.57735f * (1.0f - 1e-4f);
    /* Fast path: all 6 points in one face's pyramid (convex), so the hull is too. */
    int f0 = cube_face(p[0]);
    bool one_face = h > 0.0f && f0 >= 0;
    for (int j = 1; j < 6; ++j)
        one_face = one_face && cube_face(p[j]) == f0;
    for (int face = one_face ? f0 : 0; face < (one_face ? f0 + 1 : 6); ++face) {
        float3 fw = faces[3 * face].xyz, rt = faces[3 * face + 1].xyz, up = faces[3 * face + 2].xyz;
        float z[6];
        float zmin = INFINITY, zmax = -INFINITY;
        /* The face's pyramid is z >= |x|, z >= |y|: a hull wholly outside one of those four
         * planes misses the face (the common case, tested first). */
        float s0 = -INFINITY, s1 = -INFINITY, s2 = -INFINITY, s3 = -INFINITY;
        for (int j = 0; j < 6; ++j) {
            z[j] = dot3(p[j], fw);
            float xr = dot3(p[j], rt), yu = dot3(p[j], up);
            s0 = maxf(s0, z[j] - xr); s1 = maxf(s1, z[j] + xr);
            s2 = maxf(s2, z[j] - yu); s3 = maxf(s3, z[j] + yu);
            zmin = minf(zmin, z[j]);
            zmax = maxf(zmax, z[j]);
        }
        float slack = -1e-3f * (absf(zmax) + absf(zmin)) - 1e-6f;
        if (s0 < slack || s1 < slack || s2 < slack || s3 < slack)
            continue;
        float x_lo = INFINITY, x_hi = -INFINITY, y_lo = INFINITY, y_hi = -INFINITY;
        if (h > 0.0f) {
            if (zmax < h)
                continue;
            for (int j = 0; j < 6; ++j) {
                if (z[j] >= h) {
                    float inv = 1.0f / z[j];
                    float sx = dot3(p[j], rt) * inv, sy = dot3(p[j], up) * inv;
                    x_lo = minf(x_lo, sx); x_hi = maxf(x_hi, sx);
                    y_lo = minf(y_lo, sy); y_hi = maxf(y_hi, sy);
                }
                if (zmin >= h)                  /* nothing to clip (the common case) */
                    continue;
                for (int m = j + 1; m < 6; ++m) {
                    if ((z[j] < h) == (z[m] < h))
                        continue;
                    float lam = (z[j] - h) / (z[j] - z[m]);
                    float3 q = p[j] + lam * (p[m] - p[j]);
                    float sx = dot3(q, rt) / h, sy = dot3(q, up) / h;
                    x_lo = minf(x_lo, sx); x_hi = maxf(x_hi, sx);
                    y_lo = minf(y_lo, sy); y_hi = maxf(y_hi, sy);
                }
            }
        } else if (zmin > 0.0f) {
            for (int j = 0; j < 6; ++j) {
                float sx = dot3(p[j], rt) / z[j], sy = dot3(p[j], up) / z[j];
                x_lo = minf(x_lo, sx); x_hi = maxf(x_hi, sx);
                y_lo = minf(y_lo, sy); y_hi = maxf(y_hi, sy);
            }
        } else if (zmax > 0.0f) {
            x_lo = y_lo = -1.0f;                /* the light at the hull: the whole face */
            x_hi = y_hi = 1.0f;
        } else {
            continue;
        }
        float margin = 1e-3f;
        x_lo -= margin; y_lo -= margin; x_hi += margin; y_hi += margin;
        if (x_hi < -1.0f || x_lo > 1.0f || y_hi < -1.0f || y_lo > 1.0f)
            continue;
        int tx0 = maxi((int)floorf_((maxf(x_lo, -1.0f) + 1.0f) * 0.5f * g), 0);
        int tx1 = mini((int)floorf_((minf(x_hi, 1.0f) + 1.0f) * 0.5f * g), g - 1);
        int ty0 = maxi((int)floorf_((1.0f - minf(y_hi, 1.0f)) * 0.5f * g), 0);
        int ty1 = mini((int)floorf_((1.0f - maxf(y_lo, -1.0f)) * 0.5f * g), g - 1);
        box[face] = (uint2)((uint)tx0 | ((uint)tx1 << 6) | ((uint)ty0 << 12) | ((uint)ty1 << 18) |
                            (1u << 24),
                            fine_box(x_lo, x_hi, y_lo, y_hi));
        for (int ty = ty0; ty <= ty1; ++ty)
            for (int tx = tx0; tx <= tx1; ++tx) {
                int tile = base + (face * g + ty) * g + tx;
                if (occupied[tile >> 5] & (1u << (tile & 31)))
                    atomic_inc(&counts[tile]);
            }
    }
}

/* An exit face over [a, b] (host: tbuffer/pipeline/shadows.py _Worldlines): the light
 * behind the plane of the triangle (vertex 0's worldline x0, v; normal n, constant: it
 * translates rigidly) at both ends, so throughout (n . P0(t) is linear), with a margin
 * against rounding. A photon emitted in [a, b] that meets the plane in [a, b] reaches it
 * from behind: it leaves through the face. */
inline bool exit_face(float4 x0, float4 v, float3 n, float a, float b)
{
    float3 pa = at_time(x0, v, a), pb = at_time(x0, v, b);
    float margin = 1e-5f * len3(n) * (maxf(len3(pa), len3(pb)) + 1.0f);
    return dot3(n, pa) > margin && dot3(n, pb) > margin;
}

/* A cheap test before the hull of a slice: over [a, b] the triangle lies in the capsule of
 * radius `radius` around its centroid's path (cv: the centroid's worldline, as x0 and v),
 * which, seen from the light on one face, lies in the box of its ends' face coordinates
 * widened by radius (1 + |s|) / (z - radius) <= 2 radius / (z_min - radius) (|s| <= 1 on
 * the face), plus box_faces' margin. True when that box lies on one face, 5% of the face's
 * half-width inside its border (so box_faces' slack cannot reach a neighbouring face), and
 * holds no tile a receiver looks up: box_faces would count nothing. False: go the full way. */
inline bool sees_no_receiver(const float4* cv, float radius, float a, float b, int g,
                             __global const float4* faces, __global const uint* occupied,
                             int base)
{
    float3 pa = at_time(cv[0], cv[1], a), pb = at_time(cv[0], cv[1], b);
    int face = cube_face(pa);
    if (face < 0 || cube_face(pb) != face)
        return false;
    float3 fw = faces[3 * face].xyz, rt = faces[3 * face + 1].xyz, up = faces[3 * face + 2].xyz;
    float za = dot3(pa, fw), zb = dot3(pb, fw);
    float z_min = minf(za, zb) - radius;
    if (!(z_min > 0.0f))
        return false;
    float m = 2.0f * radius / z_min + 2e-3f;
    float ia = 1.0f / za, ib = 1.0f / zb;
    float sxa = dot3(pa, rt) * ia, sya = dot3(pa, up) * ia;
    float sxb = dot3(pb, rt) * ib, syb = dot3(pb, up) * ib;
    float x_lo = minf(sxa, sxb) - m, x_hi = maxf(sxa, sxb) + m;
    float y_lo = minf(sya, syb) - m, y_hi = maxf(sya, syb) + m;
    if (!(x_lo >= -0.95f && x_hi <= 0.95f && y_lo >= -0.95f && y_hi <= 0.95f))
        return false;
    int tx0 = maxi((int)floorf_((x_lo + 1.0f) * 0.5f * g), 0);
    int tx1 = mini((int)floorf_((x_hi + 1.0f) * 0.5f * g), g - 1);
    int ty0 = maxi((int)floorf_((1.0f - y_hi) * 0.5f * g), 0);
    int ty1 = mini((int)floorf_((1.0f - y_lo) * 0.5f * g), g - 1);
    for (int ty = ty0; ty <= ty1; ++ty)
        for (int tx = tx0; tx <= tx1; ++tx) {
            int tile = base + (face * g + ty) * g + tx;
            if (occupied[tile >> 5] & (1u << (tile & 31)))
                return false;
        }
    return true;
}

/* Pass 1, one work-item per triangle: per slice and face the conservative tile box
 * (x: packed tx0 | tx1 << 6 | ty0 << 12 | ty1 << 18 | 1 << 24, 0: none; y: fine_box) into
 * boxes, and the count of every occupied tile in it into counts; slice_mask[i] has bit k
 * set where slice k's six boxes were written (the others are left as they were). Exit
 * faces of the objects with exit_culled[slot] set get no boxes (slot: the triangle's
 * object, -1: never culled). slices <= 32. */
__kernel void shadow_bin_count(__global const float4* x0, __global const float4* v, int n,
                               int slices, float t_first, float dt, float t_last, float c,
                               int g, int first_tile, __global const float4* faces,
                               __global const uint* occupied, __global int* counts,
                               __global uint2* boxes, __global uint* slice_mask,
                               __global const int* slot, __global const int* exit_culled)
{
    int i = get_global_id(0);
    if (i >= n)
        return;
    __global uint2* box = boxes + (size_t)i * slices * 6;
    slice_mask[i] = 0u;
    /* Exit faces are dropped per slice, from the slice's first emission to the last time
     * its photons can meet them (an entry face of the same surface is then in the slice's
     * lists): over the whole window at once first. */
    bool may_exit = slot[i] >= 0 && exit_culled[slot[i]];
    float3 normal = cross3(x0[3 * i + 1].xyz - x0[3 * i].xyz, x0[3 * i + 2].xyz - x0[3 * i].xyz);
    if (may_exit && exit_face(x0[3 * i], v[3 * i], normal, t_first, t_last))
        return;
    uint mask = 0u;
    float3 p[6];
    hull(x0, v, i, t_first, t_last, p);
    float r_lo_window = distance_lo(p), r_hi = 0.0f;
    for (int j = 0; j < 6; ++j)
        r_hi = maxf(r_hi, len3(p[j]));
    float tol = 1e-4f * (dt + absf(t_first) + absf(t_last)) + 1e-6f;
    /* The triangle within `radius` of its centroid (it translates rigidly), for the cheap
     * test of sees_no_receiver. */
    float4 centre = (float4)((x0[3 * i].xyz + x0[3 * i + 1].xyz + x0[3 * i + 2].xyz) / 3.0f,
                             x0[3 * i].w);
    float4 velocity = v[3 * i];
    float radius = 0.0f;
    for (int j = 0; j < 3; ++j)
        radius = maxf(radius, len3(x0[3 * i + j].xyz - centre.xyz));
    radius = radius * 1.001f + 1e-5f * (len3(centre.xyz) + 1.0f);
    float4 centre_v[2] = {centre, velocity};
    for (int k = 0; k < slices; ++k) {
        float e0 = t_first + k * dt, e1 = e0 + dt;
        float a = maxf(e0 + r_lo_window / c - tol, t_first);
        float b_end = minf(e1 + r_hi / c, t_last);
        /* First with one light cone, the centroid's for e1 + radius / c, which every point
         * of the triangle has reached by then: a later end, so a cheap test first. */
        float b = minf(b_end, cone_time(centre, velocity, e1 + radius / c, c)) + tol;
        int base = first_tile + k * 6 * g * g;
        /* Exit: the light behind the plane from the earliest emission (e0) to the latest
         * meeting (b), so the photon leaves the plane's back at the light and reaches it
         * from there (a moving plane: the sign at both times matters, not the direction). */
        if (a > b || (may_exit && exit_face(x0[3 * i], v[3 * i], normal,
                                            maxf(e0 - tol, t_first), b)))
            continue;
#ifndef TB_NO_PRETEST
        if (sees_no_receiver(centre_v, radius, a, b, g, faces, occupied, base))
            continue;
#endif
        float t_cone = -INFINITY;
        for (int j = 0; j < 3; ++j)
            t_cone = maxf(t_cone, cone_time(x0[3 * i + j], v[3 * i + j], e1, c));
        b = minf(b_end, t_cone) + tol;
        for (int it = 0; it < 2 && a <= b; ++it) {
            hull(x0, v, i, a, b, p);
            a = maxf(a, e0 + distance_lo(p) / c - tol);
        }
        if (a > b)
            continue;
        hull(x0, v, i, a, b, p);
        for (int face = 0; face < 6; ++face)
            box[6 * k + face] = (uint2)(0u);
        box_faces(p, g, faces, occupied, counts, base, box + 6 * k);
        mask |= 1u << k;
    }
    slice_mask[i] = mask;
}

/* Pass 2 (after shadow_scan): each triangle, with its fine box, into the occupied tiles of
 * its boxes (of the slices in its slice_mask). */
__kernel void shadow_bin_fill(__global const int* triangle, int n, int slices, int g,
                              int first_tile, __global const uint* occupied,
                              __global int* cursor, __global const int* start,
                              __global const uint2* boxes, __global const uint* slice_mask,
                              __global int2* tris)
{
    int i = get_global_id(0);
    if (i >= n)
        return;
    __global const uint2* box = boxes + (size_t)i * slices * 6;
    for (uint mask = slice_mask[i]; mask; mask &= mask - 1) {
        int k = 31 - clz(mask & (0u - mask));   /* the lowest slice left */
        for (int face = 0; face < 6; ++face) {
            uint bx = box[6 * k + face].x;
            uint fine = box[6 * k + face].y;
            if (!bx)
                continue;
            int tx0 = bx & 63, tx1 = (bx >> 6) & 63, ty0 = (bx >> 12) & 63, ty1 = (bx >> 18) & 63;
            int base = first_tile + k * 6 * g * g;
            for (int ty = ty0; ty <= ty1; ++ty)
                for (int tx = tx0; tx <= tx1; ++tx) {
                    int tile = base + (face * g + ty) * g + tx;
                    if (occupied[tile >> 5] & (1u << (tile & 31)))
                        tris[start[tile] + atomic_inc(&cursor[tile])] = (int2)(triangle[i], (int)fine);
                }
        }
    }
}

/* One light's tiles [first, first + n): counts -> list starts, continuing from start[first]
 * (0, or where the previous light's lists end), and start[first + n] = where they end; the
 * counts are reset to 0 for the fill pass's cursors. One work-item: n is about 10^5 tiles,
 * a fraction of a millisecond. */
__kernel void shadow_scan(__global int* counts, __global int* start, int first, int n)
{
    if (get_global_id(0) != 0)
        return;
    int sum = start[first];
    for (int i = first; i < first + n; ++i) {
        start[i] = sum;
        sum += counts[i];
        counts[i] = 0;
    }
    start[first + n] = sum;
}
