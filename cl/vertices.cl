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

__kernel void setup_vertices(__global const float4* v_object, __global const int* frame_index,
                             __constant const View* view, __global const FrameView* frames,
                             __global float4* screen, int vertices)
{
    int i = get_global_id(0);
    if (i >= vertices)
        return;
    const FrameView fv = frames[frame_index[i]];
    float3 w = v_object[i].xyz - fv.x_from.xyz;
    float3 d = camera_direction_from_object(fv, unit3(w));
    float c = dot3(d, view->forward.xyz), inv = 1.0f / maxf(absf(c), 1e-30f);
    screen[i] = (float4)(dot3(d, view->right.xyz) * inv, dot3(d, view->up.xyz) * inv, c, 0.0f);
}
