/* Time window of the exact shadow lists (host: tbuffer/pipeline/shadows.py).
 *
 * For every light: the earliest and latest light-frame emission times and the latest
 * light-frame reception time of the photons that light the visible receivers (the opaque surface of each
 * pixel and its translucent fragments). Every occluder event a photon segment can meet lies
 * between the earliest emission and the latest reception. One work-item per image row reduces
 * its row, then one atomic_min or atomic_max per value on order-preserving int encodings of
 * the floats: the host reads back 4 ints per light, never the Time-Buffer.
 */
#include "tb_shadow.h"

#ifndef TB_FRAGMENTS
#define TB_FRAGMENTS 0
#endif

/* Order-preserving float -> int: a < b (floats, no NaN) iff ordered(a) < ordered(b). */
inline int ordered(float f)
{
    int i = as_int(f);
    return i >= 0 ? i : i ^ 0x7fffffff;
}

inline void widen(__constant const View* view, const FrameView lv, float3 x_light, float c,
                  float3 d, float s, float* lo, float* mid, float* hi)
{
    float4 e_camera = (float4)(view->x_from.xyz + s * d, view->x_from.w - s / c);
    float4 e_light = object_from_camera(lv, e_camera, c);
    float t_emit = e_light.w - len3(e_light.xyz - x_light) / c;
    *lo = minf(*lo, t_emit);
    *mid = maxf(*mid, t_emit);
    *hi = maxf(*hi, e_light.w);
}

__kernel void shadow_window(__global const ulong* tbuffer, __constant const View* view,
                            __global const FrameView* frames, __global const LightData* lights,
                            __global const ulong* fragments, __global int* window)
{
    int y = get_global_id(0);
    int W = view->width;
    if (y >= view->height)
        return;
    float c = view->c;
    for (int l = 0; l < view->lights; ++l) {
        LightData light = lights[l];
        const FrameView lv = frames[(int)light.position.w];
        float lo = INFINITY, mid = -INFINITY, hi = -INFINITY;
        for (int x = 0; x < W; ++x) {
            int pix = y * W + x;
            float3 d = unit3(view->p00.xyz + (float)x * view->px.xyz + (float)y * view->py.xyz);
            ulong key = tbuffer[pix];
            if (key != 0)
                widen(view, lv, light.position.xyz, c, d, as_float(~(uint)(key >> 32)), &lo, &mid, &hi);
            for (int k = 0; k < TB_FRAGMENTS; ++k) {
                ulong fkey = fragments[(size_t)pix * TB_FRAGMENTS + k];
                if (fkey == 0)
                    break;
                widen(view, lv, light.position.xyz, c, d, as_float(~(uint)(fkey >> 32)), &lo, &mid, &hi);
            }
        }
        if (lo <= hi) {
            atomic_min(&window[4 * l], ordered(lo));
            atomic_max(&window[4 * l + 1], ordered(mid));
            atomic_max(&window[4 * l + 2], ordered(hi));
        }
    }
}

/* Which exact-list tiles hold receivers: one bit per (slice, face, tile) of each light whose
 * ShadowInfo has lists (tb_shadow.h: the tile a receiver looks up), set with atomic_or.
 * The host bins occluders only into tiles that some receiver reads. resolve.cl finds a
 * receiver from its precise hit distance, this kernel from the key's: so the tiles of
 * directions within 1e-4 rad and the slices of times within 1e-4 slice are marked too (this
 * crosses cube edges where a tile dilation on the host would not). */
inline void mark(__global const ShadowInfo* info, __global const float4* faces,
                 const FrameView lv, float3 x_light, float c, float4 e_camera,
                 __global uint* bits)
{
    float4 e_light = object_from_camera(lv, e_camera, c);
    float3 v_light = e_light.xyz - x_light;
    float dist = len3(v_light);
    float t_emit = e_light.w - dist / c;
    int g = info->tiles_per_side;
    float k_real = (t_emit - info->slice_start) / info->slice_length;
    int k0 = maxi(mini((int)floorf_(k_real - 1e-4f), info->slices - 1), 0);
    int k1 = maxi(mini((int)floorf_(k_real + 1e-4f), info->slices - 1), 0);
    /* Away from tile and slice borders (the common case) only the receiver's own tile. */
    float3 a = (float3)(absf(v_light.x), absf(v_light.y), absf(v_light.z));
    float major = maxf(a.x, maxf(a.y, a.z));
    float3 w = v_light / major;                 /* the major axis is +-1, the others in [-1, 1] */
    float3 f = (w + 1.0f) * 0.5f * g;
    float3 frac = f - (float3)(floorf_(f.x), floorf_(f.y), floorf_(f.z));
    float lim = 2e-4f * g;
    bool near_border = k0 != k1 ||
        (a.x != major && (frac.x < lim || frac.x > 1.0f - lim || absf(w.x) > 1.0f - 2e-4f)) ||
        (a.y != major && (frac.y < lim || frac.y > 1.0f - lim || absf(w.y) > 1.0f - 2e-4f)) ||
        (a.z != major && (frac.z < lim || frac.z > 1.0f - lim || absf(w.z) > 1.0f - 2e-4f));
    float h = 1e-4f * dist;
    for (int k = k0; k <= k1; ++k)
        for (int j = 0; j < (near_border ? 7 : 1); ++j) {
            float3 v = v_light;
            if (j > 0) {
                float step = (j & 1) ? h : -h;
                v += (float3)(j <= 2 ? step : 0.0f, (j == 3 || j == 4) ? step : 0.0f,
                              j >= 5 ? step : 0.0f);
            }
            int fine;
            int tile = info->first_tile + k * 6 * g * g + cube_tile(faces, v, g, &fine);
            uint bit = 1u << (tile & 31);
            if (!(bits[tile >> 5] & bit))       /* most are set already: read before the atomic */
                atomic_or(&bits[tile >> 5], bit);
        }
}

__kernel void shadow_occupancy(__global const ulong* tbuffer, __constant const View* view,
                               __global const FrameView* frames, __global const LightData* lights,
                               __global const ulong* fragments, __global const ShadowInfo* info,
                               __global const float4* faces, __global uint* bits)
{
    int pix = get_global_id(0);
    int W = view->width;
    if (pix >= W * view->height)
        return;
    int x = pix % W, y = pix / W;
    float c = view->c;
    float3 d = unit3(view->p00.xyz + (float)x * view->px.xyz + (float)y * view->py.xyz);
    for (int l = 0; l < view->lights; ++l) {
        if (info[l].first_tile < 0)
            continue;
        LightData light = lights[l];
        const FrameView lv = frames[(int)light.position.w];
        for (int k = -1; k < TB_FRAGMENTS; ++k) {
            ulong key = k < 0 ? tbuffer[pix] : fragments[(size_t)pix * TB_FRAGMENTS + k];
            if (key == 0) {
                if (k < 0)
                    continue;
                break;
            }
            float s = as_float(~(uint)(key >> 32));
            float4 e_camera = (float4)(view->x_from.xyz + s * d, view->x_from.w - s / c);
            mark(&info[l], faces, lv, light.position.xyz, c, e_camera, bits);
        }
    }
}
