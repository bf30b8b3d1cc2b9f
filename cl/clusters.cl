/* Stage 2c: cluster culling (host: tbuffer/pipeline/clusters.py), before the triangles.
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
 * Dropped clusters cost the triangle stage nothing (the test is uniform per work-group).
 * Back faces are culled only in camera views (cull_back): the camera is never inside a
 * closed object (a SceneError), a light may be, and then every face it sees is a back face.
 */
#include "tb_relativity.h"

__kernel void cull_clusters(__global const float4* sphere_object, __global const float4* cone_object,
                            __global const int* cluster_frame, __constant const View* view,
                            __global const FrameView* frames, __global uchar* cluster_visible,
                            int clusters, int cull_back)
{
    int k = get_global_id(0);
    if (k >= clusters)
        return;
    if (cluster_frame[k] < 0) {                /* triangles of several frames: no test */
        cluster_visible[k] = 1;
        return;
    }
    const FrameView fv = frames[cluster_frame[k]];
    float4 sphere = sphere_object[k], cone = cone_object[k];    /* cone.w: cos(alpha), < -1: no test */
    float3 v = sphere.xyz - fv.x_from.xyz;
    float L = len3(v), R = sphere.w;
    bool visible = fv.bhat.w >= 0.0f;                          /* frame left out: none */

    /* back-facing */
    float cos_t = dot3(cone.xyz, v) / L, sin_t = sqrtf_(maxf(1.0f - cos_t * cos_t, 0.0f));
    float cos_a = cone.w, sin_a = sqrtf_(maxf(1.0f - cos_a * cos_a, 0.0f));
    bool away = cull_back && cos_a >= -1.0f && L > R && L * (cos_t * cos_a - sin_t * sin_a) > R + 1e-4f * L;
    visible = visible && !away;

    /* off screen: the sphere's direction cap in S', its boundary points in the plane of the
     * axis and beta map to a diameter of the S cap (as in the triangle stage) */
    float3 axis = v / L;
    float sin_r = R / L, cos_r = sqrtf_(maxf(1.0f - sin_r * sin_r, 0.0f));
    float3 b = fv.bhat.xyz;
    float3 perp = b - dot3(b, axis) * axis;
    float3 other = absf(axis.x) < 0.9f ? (float3)(1.0f, 0.0f, 0.0f) : (float3)(0.0f, 1.0f, 0.0f);
    perp = dot3(perp, perp) < 1e-12f ? other : perp;
    perp = unit3(perp - dot3(perp, axis) * axis);
    float3 d_plus = camera_direction_from_object(fv, cos_r * axis + sin_r * perp);
    float3 d_minus = camera_direction_from_object(fv, cos_r * axis - sin_r * perp);
    float3 d_axis = camera_direction_from_object(fv, axis);
    float3 mid = d_plus + d_minus;
    float3 cap = unit3(mid);
    float slack = 1e-4f + 2e-6f * fv.gbeta.w * fv.gbeta.w;
    float chord = sqrtf_(dist2(cap, d_plus)) * 1.001f + slack;
    float sin_cap = chord * sqrtf_(maxf(1.0f - 0.25f * chord * chord, 0.0f));
    bool bounded = L > R * 1.01f && cos_r > 0.01f && dot3(mid, mid) > 1e-12f &&
                   dist2(cap, d_axis) <= chord * chord && chord < 1.4f;  /* radius < 90 deg */
    /* inward normals of the four frustum sides (unnormalised): tan fwd -/+ side */
    float3 fwd = view->forward.xyz, right = view->right.xyz, up = view->up.xyz;
    float tx = view->tan_half_fov_x, ty = view->tan_half_fov_y;
    float3 sides[4] = {tx * fwd - right, tx * fwd + right, ty * fwd - up, ty * fwd + up};
    bool outside = false;
    for (int j = 0; j < 4; ++j)
        outside = outside || dot3(cap, sides[j]) < -sin_cap * len3(sides[j]);
    visible = visible && !(bounded && outside);
    cluster_visible[k] = visible ? 1 : 0;
}
