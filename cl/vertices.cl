/* Stage 2a: per-vertex setup (host: tbuffer/pipeline/vertices.py).
 *
 * The paper's per-vertex transform, done once for each shared vertex: its position relative
 * to the imaging event in its rest frame S' (w = v - x'_from, what the triangle stage's
 * edge functions are built from) and the S direction in which the camera sees it (inverse
 * aberration of w's direction), from which the triangle stage bounds its curved image.
 */
#include "tb_relativity.h"

__kernel void setup_vertices(__global const float4* v_object, __global const int* frame_index,
                             __constant const View* view, __global const FrameView* frames,
                             __global float4* w_object, __global float4* d_camera, int vertices)
{
    int i = get_global_id(0);
    if (i >= vertices)
        return;
    const FrameView fv = frames[frame_index[i]];
    float3 w = v_object[i].xyz - fv.x_from.xyz;
    w_object[i] = (float4)(w, 0.0f);
    d_camera[i] = (float4)(camera_direction_from_object(fv, unit3(w)), 0.0f);
}
