/* Special relativity for the kernels; mirrors tbuffer/relativity.py (docs/conventions.md, Physics). */
#ifndef TB_RELATIVITY_H
#define TB_RELATIVITY_H
#include "tb_types.h"
#include "tb_fast.h"
#include "tb_formulas.h"

/* A v for the symmetric spatial boost matrix A of frame fv. */
inline float3 boost_apply(const FrameView fv, float3 v)
{
    return (float3)(dot3(fv.a0.xyz, v), dot3(fv.a1.xyz, v), dot3(fv.a2.xyz, v));
}

/* Backward null ray: S-direction d (unit) -> S' direction D' (tb_formulas.h). */
inline float3 ray_direction_in_frame(const FrameView fv, float3 d_camera)
{
    return TB_RAY_DIRECTION(f3, dot3, add3, fv.a0.xyz, fv.a1.xyz, fv.a2.xyz, fv.gbeta.xyz,
                            d_camera);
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
