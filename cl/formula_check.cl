/* Each variant of the shared formulas (tb_formulas.h) on the host's inputs, for
 * tests/test_formulas.py, which holds every one against tbuffer/tools/reference.py: a wrong
 * sign in one variant fails the test that names it. One frame (frame[0]); `count` inputs,
 * a multiple of 16 (the lanes variant takes 16 per work-item). Arguments: inputs, then
 * scalars, then outputs. */
#include "tb_relativity.h"
#include "tb_scalar.h"
#include "tb_lanes.h"
#include "tb_precise.h"

inline S3 s3_of(float4 v) { return s3(v.x, v.y, v.z); }

/* D' of unit S directions d: float3 and S3 variants, one per work-item */
__kernel void ray_directions(__global const FrameView* frame, __global const float4* d_camera,
                             __global float4* out_float3, __global float4* out_s3)
{
    int i = get_global_id(0);
    const FrameView fv = frame[0];
    out_float3[i] = (float4)(ray_direction_in_frame(fv, d_camera[i].xyz), 0.0f);
    S3 r = s3_ray_direction(s3_of(fv.a0), s3_of(fv.a1), s3_of(fv.a2), s3_of(fv.gbeta),
                            s3_of(d_camera[i]));
    out_s3[i] = (float4)(r.x, r.y, r.z, 0.0f);
}

/* D' in double (and gamma), from the float-float beta: one per work-item */
__kernel void precise_ray_directions(__global const FrameView* frame,
                                     __global const float4* d_camera, __global real* out)
{
    int i = get_global_id(0);
    const PreciseFrame pf = precise_frame(frame[0]);
    real ox, oy, oz;
    precise_ray_direction(&pf, d_camera[i].x, d_camera[i].y, d_camera[i].z, &ox, &oy, &oz);
    out[4 * i] = ox, out[4 * i + 1] = oy, out[4 * i + 2] = oz, out[4 * i + 3] = pf.gamma;
}

/* The inverse aberration in 16 lanes, not normalised: work-item g takes inputs 16g.. */
__kernel void camera_rays(__global const FrameView* frame, __global const float* n_object,
                          int count, __global float* out)
{
    int base = get_global_id(0) * LANES;
    const FrameView fv = frame[0];
    V3 n = v3(vload16(0, n_object + base), vload16(0, n_object + count + base),
              vload16(0, n_object + 2 * count + base));
    V3 r = camera_ray_lanes(n, v3_splat(fv.bhat.xyz), v3_splat(fv.gbeta.xyz),
                            (float16)(fv.gbeta.w));
    vstore16(r.x, 0, out + base);
    vstore16(r.y, 0, out + count + base);
    vstore16(r.z, 0, out + 2 * count + base);
}

/* Events S -> S' about the frame's origin event, and back */
__kernel void events(__global const FrameView* frame, __global const float4* e_camera,
                     float c, __global float4* out_object, __global float4* out_back)
{
    int i = get_global_id(0);
    const FrameView fv = frame[0];
    float4 e_object = object_from_camera(fv, e_camera[i], c);
    out_object[i] = e_object;
    out_back[i] = camera_from_object(fv, e_object, c);
}
