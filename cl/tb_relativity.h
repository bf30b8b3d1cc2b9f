/* Special relativity for the kernels; mirrors tbuffer/relativity.py (docs/conventions.md, Physics). */
#ifndef TB_RELATIVITY_H
#define TB_RELATIVITY_H
#include "tb_types.h"
#include "tb_fast.h"

/* A v for the symmetric spatial boost matrix A of frame fv. */
inline float3 boost_apply(const FrameView fv, float3 v)
{
    return (float3)(dot3(fv.a0.xyz, v), dot3(fv.a1.xyz, v), dot3(fv.a2.xyz, v));
}

/* Backward null ray: S-direction d (unit) -> S' direction D' = A d + gamma beta.
 * |D'| = gamma (1 + d.beta) = 1 / Doppler factor; a hit at parameter s is at S-distance s. */
inline float3 ray_direction_in_frame(const FrameView fv, float3 d_camera)
{
    return boost_apply(fv, d_camera) + fv.gbeta.xyz;
}

/* Inverse aberration: unit S' direction of a backward ray -> unit S direction. */
inline float3 camera_direction_from_object(const FrameView fv, float3 n_object)
{
    float gamma = fv.gbeta.w;
    float3 b = fv.bhat.xyz;
    return unit3(n_object + (gamma - 1.0f) * dot3(n_object, b) * b - fv.gbeta.xyz);
}

/* Lorentz transformation of a displacement or 4-direction (xyz, w = t) from S to S' (eq. 1). */
inline float4 object_from_camera_vec(const FrameView fv, float4 e_camera, float c)
{
    float3 x = boost_apply(fv, e_camera.xyz) - (c * e_camera.w) * fv.gbeta.xyz;
    float t = fv.gbeta.w * e_camera.w - dot3(fv.gbeta.xyz, e_camera.xyz) / c;
    return (float4)(x, t);
}

/* The inverse, S' -> S (eq. 2): beta -> -beta. */
inline float4 camera_from_object_vec(const FrameView fv, float4 e_object, float c)
{
    float3 x = boost_apply(fv, e_object.xyz) + (c * e_object.w) * fv.gbeta.xyz;
    float t = fv.gbeta.w * e_object.w + dot3(fv.gbeta.xyz, e_object.xyz) / c;
    return (float4)(x, t);
}

/* Events: the same about the frame's origin event (FrameView.offset, zero by default). */
inline float4 object_from_camera(const FrameView fv, float4 e_camera, float c)
{
    return object_from_camera_vec(fv, e_camera, c) - fv.offset;
}

inline float4 camera_from_object(const FrameView fv, float4 e_object, float c)
{
    return camera_from_object_vec(fv, e_object + fv.offset, c);
}

#endif
