/* Stage 2a: per-vertex setup (host: tbuffer/pipeline/vertices.py).
 *
 * The paper's per-vertex transform, done once for each shared vertex: where the camera sees
 * it. Its position relative to the imaging event in its rest frame S' is w = v - x'_from
 * (the triangle stage forms the same difference itself: a subtraction costs less than
 * reading it back); its S direction d is the inverse aberration of w's direction, projected
 * onto the image plane, (d.right, d.up) / |d.fwd|, with c = d.fwd (< 0: behind the camera,
 * projected onto the plane behind it). The triangle stage bounds its curved image from these.
 */
#include "tb_relativity.h"
#include "tb_scalar.h"

/* Written in scalars (tb_scalar.h) so that PoCL vectorises it across work-items; the
 * arithmetic is camera_direction_from_object's (tb_relativity.h). */
__kernel void setup_vertices(__global const float4* v_object, __global const int* frame_index,
                             __constant const View* view, __global const FrameView* frames,
                             __global float4* screen, int vertices)
{
    int i = get_global_id(0);
    if (i >= vertices)
        return;
    __global const float* fv = (__global const float*)(frames + frame_index[i]);
    __constant const float* vw = (__constant const float*)view;
    __global const float* v = (__global const float*)(v_object + i);
    S3 n = s3_unit(s3_sub(s3(v[0], v[1], v[2]), FIELD3(fv, FrameView, x_from)));
    S3 b = FIELD3(fv, FrameView, bhat);
    float k = (FIELD_W(fv, FrameView, gbeta) - 1.0f) * s3_dot(n, b);
    S3 d = s3_unit(s3_sub(s3_add(n, s3_scale(k, b)), FIELD3(fv, FrameView, gbeta)));
    float c = s3_dot(d, FIELD3(vw, View, forward)), inv = 1.0f / maxf(absf(c), 1e-30f);
    __global float* out = (__global float*)(screen + i);
    out[0] = s3_dot(d, FIELD3(vw, View, right)) * inv;
    out[1] = s3_dot(d, FIELD3(vw, View, up)) * inv;
    out[2] = c;
    out[3] = 0.0f;
}
