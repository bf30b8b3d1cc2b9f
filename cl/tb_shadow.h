/* Shadow tests for resolve.cl: static cube maps and exact segment lists (tbuffer/pipeline/shadows.py). */
#ifndef TB_SHADOW_H
#define TB_SHADOW_H
#include "tb_relativity.h"

/* The cube face of direction v (faces: each face's forward, right, up axes) and v's
 * coordinates (sx, sy) in [-1, 1] on it. */
inline int cube_coords(__global const float4* faces, float3 v, float* sx, float* sy)
{
    float3 a = (float3)(absf(v.x), absf(v.y), absf(v.z));
    int face = (a.x >= a.y && a.x >= a.z) ? (v.x > 0.0f ? 0 : 1)
             : (a.y >= a.z ? (v.y > 0.0f ? 2 : 3) : (v.z > 0.0f ? 4 : 5));
    float f = dot3(v, faces[3 * face].xyz);
    *sx = dot3(v, faces[3 * face + 1].xyz) / f;
    *sy = dot3(v, faces[3 * face + 2].xyz) / f;
    return face;
}

/* Fraction of 2x2 nearest texels of cube map `first_face` whose first occluder along the
 * direction v (map frame) lies beyond dist - bias: 1 lit, 0 in shadow. maps: each texel's
 * first occluder distance, INFINITY where none (shadows.py occluder_distances, 4 bytes a
 * texel: half the gathers' and the cache's load of the keys). faces holds each face's
 * forward, right, up axes (fov 90 degrees). */
inline float cube_visibility(__global const float* maps, int first_face, int n,
                             __global const float4* faces, float3 v, float dist, float bias)
{
    float sx, sy;
    int face = cube_coords(faces, v, &sx, &sy);
    float px = (sx + 1.0f) * 0.5f * n - 0.5f, py = (1.0f - sy) * 0.5f * n - 0.5f;
    int x0 = (int)floorf_(px), y0 = (int)floorf_(py);
    float fx = px - x0, fy = py - y0;
    __global const float* map = maps + (size_t)(first_face + face) * n * n;
    float vis = 0.0f;
    for (int dy = 0; dy < 2; ++dy)
        for (int dx = 0; dx < 2; ++dx) {
            int xi = maxi(mini(x0 + dx, n - 1), 0), yi = maxi(mini(y0 + dy, n - 1), 0);
            float s_occluder = map[yi * n + xi];
            float w = (dx ? fx : 1.0f - fx) * (dy ? fy : 1.0f - fy);
            vis += dist <= s_occluder + bias ? w : 0.0f;
        }
    return vis;
}

/* The occluders of the exact lists: triangles in their rest frames, binned per light into
 * tiles of light directions (tile_start: first list entry of each tile, one past the end
 * at the next tile; tile_tris: triangle indices). */
typedef struct {
    __global const FrameView* frames;
    __global const TriRecord* records;
    __global const float* opacity;
    __global const int* tile_start;
    __global const int2* tile_tris;             /* (triangle, fine box) */
} ShadowOccluders;

/* Fine cells: 256 per face side, u = coordinate + 1 in [0, 2] (clamped), for the per-entry
 * boxes of the exact lists (shadow_bin.cl fine_box). */
#define TB_FINE_CELLS 256
inline int fine_cell(float u)
{
    return maxi(mini((int)floorf_(u * (0.5f * TB_FINE_CELLS)), TB_FINE_CELLS - 1), 0);
}

/* The tile of direction v (light frame) in G x G tiles per cube face, as shadows.py bins,
 * and its fine cell (x | y << 8) for the entries' fine boxes. */
inline int cube_tile(__global const float4* faces, float3 v, int g, int* fine)
{
    float sx, sy;
    int face = cube_coords(faces, v, &sx, &sy);
    int tx = maxi(mini((int)floorf_((sx + 1.0f) * 0.5f * g), g - 1), 0);
    int ty = maxi(mini((int)floorf_((1.0f - sy) * 0.5f * g), g - 1), 0);
    *fine = fine_cell(sx + 1.0f) | (fine_cell(1.0f - sy) << 8);
    return (face * g + ty) * g + tx;
}

/* Fraction of light passing the photon segment from the (lifted) receiver event e_receiver
 * to the emission event e_emit (both in S): each triangle of the tile that the segment
 * crosses, tested in its own rest frame (Moller-Trumbore), passes 1 - opacity. The segment
 * stops `gap` (in each occluder's frame) short of the light, as in raytrace_ref. */
inline float exact_visibility(const ShadowOccluders* occ, int tile, int fine,
                              float4 e_receiver, float4 e_emit, float c, float gap)
{
    int fx = fine & 255, fy = fine >> 8;
    float vis = 1.0f;
    int f_current = -1;
    float3 a = (float3)(0.0f), u = (float3)(0.0f);
    float lam_max = 0.0f;
    int end = occ->tile_start[tile + 1];
    for (int i = occ->tile_start[tile]; i < end; ++i) {
        int2 entry = occ->tile_tris[i];
        uint box = (uint)entry.y;               /* fine box: a cheap first rejection */
        if (fx < (int)(box & 255) || fx > (int)((box >> 8) & 255) ||
            fy < (int)((box >> 16) & 255) || fy > (int)(box >> 24))
            continue;
        int tri = entry.x;
        const TriRecord rec = occ->records[tri];
        int f = as_int(rec.v0.w);
        if (f != f_current) {                   /* the segment in this triangle's frame */
            const FrameView fo = occ->frames[f];
            a = object_from_camera(fo, e_receiver, c).xyz;
            u = object_from_camera(fo, e_emit, c).xyz - a;
            lam_max = 1.0f - gap / maxf(len3(u), 1e-30f);
            f_current = f;
        }
        if (lam_max <= 0.0f)
            continue;
        float3 v0 = rec.v0.xyz;
        float3 e1 = rec.v1.xyz - v0, e2 = rec.v2.xyz - v0;
        float3 pv = cross3(u, e2);
        float det = dot3(e1, pv);
        if (det == 0.0f)
            continue;
        /* Moller-Trumbore with the barycentric tests scaled by |det|, so that a miss costs
         * no division (the same comparisons as bu = dot(tv, pv) / det etc.). */
        float sgn = det > 0.0f ? 1.0f : -1.0f, adet = det * sgn;
        float3 tv = a - v0;
        float bu = dot3(tv, pv) * sgn;
        if (bu < 0.0f || bu > adet)
            continue;
        float3 qv = cross3(tv, e1);
        float bv = dot3(u, qv) * sgn;
        if (bv < 0.0f || bu + bv > adet)
            continue;
        float lam = dot3(e2, qv) / det;
        if (lam >= 0.0f && lam < lam_max) {
            vis *= 1.0f - occ->opacity[as_uint(rec.v1.w)];
            if (vis <= 0.0f)
                return 0.0f;
        }
    }
    return vis;
}

/* The exact lists' part of light_visibility: the receiver event e_camera (S) lifted off its
 * surface along the normal at its own rest time, and the retarded emission event at t_emit
 * (light frame lv), both in S, the segment between them against the lists of `tile`. */
inline float segment_visibility(const ShadowInfo info, const FrameView lv, float3 x_light,
                                float4 e_camera, float c, const FrameView fv, float3 n_object,
                                const ShadowOccluders* occ, int tile, int fine, float t_emit)
{
    float4 e_object = object_from_camera(fv, e_camera, c);
    e_object.xyz += info.lift * n_object;
    float4 e_receiver = camera_from_object(fv, e_object, c);
    float4 e_emit = camera_from_object(lv, (float4)(x_light, t_emit), c);
    return exact_visibility(occ, tile, fine, e_receiver, e_emit, c, info.end_gap);
}

/* Visibility of light l from the receiver event e_camera (S), receiver at rest in fv with
 * unit normal n_object (facing the viewer) there. The static map holds the opaque occluders
 * at rest with the light (exact up to its texels); every other occluder is tested exactly
 * against the receiver's own photon segment (exact_visibility). */
inline float light_visibility(__global const float* maps, const ShadowInfo info,
                              __global const float4* faces, const FrameView lv, float3 x_light,
                              float4 e_camera, float c, float cos_in, const FrameView fv,
                              float3 n_object, const ShadowOccluders* occ)
{
    int n = info.face_resolution;
    float4 e_light = object_from_camera(lv, e_camera, c);
    float3 v_light = e_light.xyz - x_light;                             /* light frame */
    float dist_light = len3(v_light);
    float vis = 1.0f;
    /* Occluders all in one plane (a floor) cannot block a photon between two points on one
     * side of it: receivers on the light's side, or on the plane, skip the map. */
    bool beside_plane = false;
    if (info.static_planar) {
        float side_light = dot3(info.static_plane.xyz, x_light) - info.static_plane.w;
        float side = dot3(info.static_plane.xyz, e_light.xyz) - info.static_plane.w;
        float tol = 10.0f * info.lift;
        beside_plane = absf(side_light) > tol && (side_light > 0.0f ? side : -side) > -tol;
    }
    if (info.first_face >= 0 && n > 0 && !beside_plane) {
        float texel = 2.0f / n;
        float tan_in = minf(sqrtf_(maxf(1.0f - cos_in * cos_in, 0.0f)) / maxf(cos_in, 1e-3f), 8.0f);
        float slope = texel * (1.5f + 2.0f * tan_in) + 1e-4f;
        vis = cube_visibility(maps, info.first_face, n, faces, v_light, dist_light, slope * dist_light);
    }
    if (info.first_tile >= 0 && vis > 0.0f) {
        float t_emit = e_light.w - dist_light / c;
        int g = info.tiles_per_side;
        int k = maxi(mini((int)floorf_((t_emit - info.slice_start) / info.slice_length), info.slices - 1), 0);
        int fine;
        int tile = info.first_tile + k * 6 * g * g + cube_tile(faces, v_light, g, &fine);
        if (occ->tile_start[tile] < occ->tile_start[tile + 1])
            vis *= segment_visibility(info, lv, x_light, e_camera, c, fv, n_object, occ, tile,
                                      fine, t_emit);
    }
    return vis;
}

#endif
