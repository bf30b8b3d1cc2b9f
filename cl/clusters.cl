/* Stage 2a: cluster culling (host: tbuffer/pipeline/clusters.py), before the triangles.
 *
 * A cluster is the CLUSTER consecutive triangles of one triangle-stage work-group, all in
 * one frame S'. Its bounds are static in S': a sphere (centre, radius) holding its
 * vertices and a cone (axis, half-angle) holding its unit normals. Per view, a cluster is
 * dropped with one test when
 *  - it is back-facing: every triangle faces away from the ray (closed opaque surfaces
 *    only). The ray's path in S' is the straight line from x'_from, so a triangle faces
 *    away when n . (v0' - x'_from) > 0 (cl/triangles.cl); over the sphere and the cone that
 *    holds when L cos(theta + alpha) > R, theta the angle between the axis and v = c - x'_from;
 *  - it is off screen: the cap of S' directions holding its sphere, mapped to S by the
 *    inverse aberration (circles map to circles), lies outside one side of the view frustum.
 * Dropped clusters cost the triangle stage nothing (it skips them whole).
 * Back faces are culled only in camera views (cull_back): the camera is never inside a
 * closed object (a SceneError), a light may be, and then every face it sees is a back face.
 */
#include "tb_lanes.h"

/* The inverse aberration (TB_CAMERA_RAY, tb_formulas.h) in 16 lanes, normalised */
inline V3 camera_direction_lanes(V3 n_object, V3 bhat, V3 gbeta, float16 gamma)
{
    V3 d = camera_ray_lanes(n_object, bhat, gbeta, gamma);
    return v3_scale(1.0f / sqrt(v3_dot(d, d)), d);
}
inline float16 sqrt_clamped(float16 x) { return sqrt(max16(x, (float16)(0.0f))); }

/* A work-item takes LANES clusters, one per lane (the bounds are padded to whole blocks). */
__kernel void cull_clusters(__global const float4* sphere_object, __global const float4* cone_object,
                            __global const int* cluster_frame, __constant const View* view,
                            __global const FrameView* frames, __global uchar* cluster_visible,
                            int clusters, int cull_back)
{
    int first = get_global_id(0) * LANES;
    if (first >= clusters)
        return;
    FloatLanes sphere[4], cone[4], fr[11];    /* cone w: cos(alpha), < -1: no test */
    load_records4(sphere_object + first, sphere);
    load_records4(cone_object + first, cone);
    IntLanes frame = {((__global const int16*)cluster_frame)[first / LANES]}, read;
    int uniform = frame.s[0];
    for (int j = 0; j < LANES; ++j) {
        uniform = frame.s[j] == uniform ? uniform : -1;
        read.s[j] = maxi(frame.s[j], 0);      /* several frames (-1): no test */
    }
    const int at[11] = {FLOATS_TO(FrameView, x_from), FLOATS_TO(FrameView, x_from) + 1,
                        FLOATS_TO(FrameView, x_from) + 2, FLOATS_TO(FrameView, bhat),
                        FLOATS_TO(FrameView, bhat) + 1, FLOATS_TO(FrameView, bhat) + 2,
                        FLOATS_TO(FrameView, bhat) + 3, FLOATS_TO(FrameView, gbeta),
                        FLOATS_TO(FrameView, gbeta) + 1, FLOATS_TO(FrameView, gbeta) + 2,
                        FLOATS_TO(FrameView, gbeta) + 3};
    frame_fields(frames, read, uniform, at, 11, fr);
    V3 x_from = v3(fr[0].v, fr[1].v, fr[2].v), b = v3(fr[3].v, fr[4].v, fr[5].v);
    V3 gbeta = v3(fr[7].v, fr[8].v, fr[9].v);
    float16 speed = fr[6].v, gamma = fr[10].v;

    V3 v = v3_sub(v3(sphere[0].v, sphere[1].v, sphere[2].v), x_from);
    float16 L = sqrt(v3_dot(v, v)), R = sphere[3].v;
    int16 visible = speed >= 0.0f;                           /* frame left out: none */

    /* back-facing */
    float16 cos_t = v3_dot(v3(cone[0].v, cone[1].v, cone[2].v), v) / L;
    float16 sin_t = sqrt_clamped(1.0f - cos_t * cos_t);
    float16 cos_a = cone[3].v, sin_a = sqrt_clamped(1.0f - cos_a * cos_a);
    int16 away = (cull_back ? (int16)(-1) : (int16)(0)) & (cos_a >= -1.0f) & (L > R) &
                 (L * (cos_t * cos_a - sin_t * sin_a) > R + 1e-4f * L);
    visible &= ~away;

    /* off screen: the sphere's direction cap in S', its boundary points in the plane of the
     * axis and beta map to a diameter of the S cap (as in the triangle stage) */
    V3 axis = v3(v.x / L, v.y / L, v.z / L);
    float16 sin_r = R / L, cos_r = sqrt_clamped(1.0f - sin_r * sin_r);
    V3 perp = v3_sub(b, v3_scale(v3_dot(b, axis), axis));
    int16 x_far = fabs(axis.x) < 0.9f;
    V3 other = v3(x_far ? (float16)(1.0f) : (float16)(0.0f), x_far ? (float16)(0.0f) : (float16)(1.0f),
                  (float16)(0.0f));
    perp = v3_select(v3_dot(perp, perp) < 1e-12f, other, perp);
    perp = v3_sub(perp, v3_scale(v3_dot(perp, axis), axis));
    perp = v3_scale(1.0f / sqrt(v3_dot(perp, perp)), perp);
    V3 d_plus = camera_direction_lanes(v3_add(v3_scale(cos_r, axis), v3_scale(sin_r, perp)), b, gbeta, gamma);
    V3 d_minus = camera_direction_lanes(v3_sub(v3_scale(cos_r, axis), v3_scale(sin_r, perp)), b, gbeta, gamma);
    V3 d_axis = camera_direction_lanes(axis, b, gbeta, gamma);
    V3 mid = v3_add(d_plus, d_minus);
    float16 mid2 = v3_dot(mid, mid);
    V3 cap = v3_scale(1.0f / sqrt(mid2), mid);
    float16 slack = 1e-4f + 2e-6f * gamma * gamma;
    V3 to_plus = v3_sub(cap, d_plus), to_axis = v3_sub(cap, d_axis);
    float16 chord = sqrt(v3_dot(to_plus, to_plus)) * 1.001f + slack;
    float16 sin_cap = chord * sqrt_clamped(1.0f - 0.25f * chord * chord);
    int16 bounded = (L > R * 1.01f) & (cos_r > 0.01f) & (mid2 > 1e-12f) &
                    (v3_dot(to_axis, to_axis) <= chord * chord) & (chord < 1.4f);  /* radius < 90 deg */
    /* inward normals of the four frustum sides (unnormalised): tan fwd -/+ side */
    float3 fwd = view->forward.xyz, right = view->right.xyz, up = view->up.xyz;
    float tx = view->tan_half_fov_x, ty = view->tan_half_fov_y;
    float3 sides[4] = {tx * fwd - right, tx * fwd + right, ty * fwd - up, ty * fwd + up};
    int16 outside = (int16)(0);
    for (int j = 0; j < 4; ++j)
        outside |= v3_dot(cap, v3_splat(sides[j])) < -sin_cap * len3(sides[j]);
    visible &= ~(bounded & outside);
    IntLanes out = {(frame.v < 0) | visible};
    for (int j = 0; j < mini(LANES, clusters - first); ++j)
        cluster_visible[first + j] = out.s[j] ? 1 : 0;
}
