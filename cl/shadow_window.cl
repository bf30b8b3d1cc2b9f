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
#include "tb_scalar.h"

#ifndef TB_FRAGMENTS
#define TB_FRAGMENTS 0
#endif

/* Order-preserving float -> int: a < b (floats, no NaN) iff ordered(a) < ordered(b). */
inline int ordered(float f)
{
    int i = as_int(f);
    return i >= 0 ? i : i ^ 0x7fffffff;
}

/* A frame's rest-frame map (object_from_camera, tb_relativity.h) as floats: the rows of
 * its boost, gbeta and offset (S3 or float3 values would keep LLVM off the row loop). */
typedef struct {
    float a0x, a0y, a0z, a1x, a1y, a1z, a2x, a2y, a2z, gx, gy, gz, gamma, ox, oy, oz, ot;
} FloatFrame;

inline FloatFrame float_frame(__global const FrameView* frame)
{
    __global const float* f = (__global const float*)frame;
#define TB_AT(m, i) f[FLOATS_TO(FrameView, m) + i]
    FloatFrame r = {TB_AT(a0, 0), TB_AT(a0, 1), TB_AT(a0, 2), TB_AT(a1, 0), TB_AT(a1, 1),
                    TB_AT(a1, 2), TB_AT(a2, 0), TB_AT(a2, 1), TB_AT(a2, 2), TB_AT(gbeta, 0),
                    TB_AT(gbeta, 1), TB_AT(gbeta, 2), TB_AT(gbeta, 3), TB_AT(offset, 0),
                    TB_AT(offset, 1), TB_AT(offset, 2), TB_AT(offset, 3)};
#undef TB_AT
    return r;
}

/* s3_dot on six floats (the same arithmetic) */
inline float dot_floats(float ax, float ay, float az, float bx, float by, float bz)
{
    return ax * bx + ay * by + az * bz;
}

/* The light-frame emission time (t_emit) and reception time (t_light) of the photon that
 * lights the receiver at distance s along the unit camera ray d, light at rest in lf at
 * x_light: object_from_camera and len3 written out on floats, the same operations in the
 * same order. */
inline void photon_times(const FloatFrame* lf, float xl, float yl, float zl, float ex0,
                         float ey0, float ez0, float t_from, float c, float dx, float dy,
                         float dz, float s, float* t_emit, float* t_light)
{
    float e0 = ex0 + s * dx, e1 = ey0 + s * dy, e2 = ez0 + s * dz, et = t_from - s / c;
    float ct = c * et;
    float d0 = dot_floats(lf->a0x, lf->a0y, lf->a0z, e0, e1, e2);
    float d1 = dot_floats(lf->a1x, lf->a1y, lf->a1z, e0, e1, e2);
    float d2 = dot_floats(lf->a2x, lf->a2y, lf->a2z, e0, e1, e2);
    float x = d0 - ct * lf->gx, y = d1 - ct * lf->gy, z = d2 - ct * lf->gz;
    x = x - lf->ox, y = y - lf->oy, z = z - lf->oz;
    float t = lf->gamma * et - dot_floats(lf->gx, lf->gy, lf->gz, e0, e1, e2) / c;
    t = t - lf->ot;
    float vx = x - xl, vy = y - yl, vz = z - zl;
    *t_emit = t - __builtin_sqrtf(dot_floats(vx, vy, vz, vx, vy, vz)) / c;
    *t_light = t;
}

/* One work-item per image row; the row's pixels in a loop that LLVM vectorises (on floats,
 * the minima and maxima on ordered() ints, which order as the floats do), 16 lanes wide on
 * AVX-512 (TB_WIDE, TB_RUN_LANES16: LLVM took 4). */
TB_WIDE __kernel void shadow_window(__global const ulong* tbuffer, __constant const View* view,
                            __global const FrameView* frames, __global const LightData* lights,
                            __global const ulong* fragments, __global int* window)
{
    int y = get_global_id(0);
    int W = view->width;
    if (y >= view->height)
        return;
    const float c = view->c, t_from = view->x_from.w;
    const float ex0 = view->x_from.x, ey0 = view->x_from.y, ez0 = view->x_from.z;
    const float p0x = view->p00.x, p0y = view->p00.y, p0z = view->p00.z;
    const float pxx = view->px.x, pxy = view->px.y, pxz = view->px.z;
    const float pyx = view->py.x, pyy = view->py.y, pyz = view->py.z;
    const float fy = (float)y;
    for (int l = 0; l < view->lights; ++l) {
        __global const float* light = (__global const float*)(lights + l);
        const float xl = light[FLOATS_TO(LightData, position)];
        const float yl = light[FLOATS_TO(LightData, position) + 1];
        const float zl = light[FLOATS_TO(LightData, position) + 2];
        const FloatFrame lf = float_frame(frames + (int)FIELD_W(light, LightData, position));
        int lo = INT_MAX, mid = INT_MIN, hi = INT_MIN;
        TB_RUN_LANES16
        for (int x = 0; x < W; ++x) {
            int pix = y * W + x;
            float fx = (float)x;
            /* d = unit3(p00 + x px + y py) */
            float vx = p0x + fx * pxx + fy * pyx, vy = p0y + fx * pxy + fy * pyy;
            float vz = p0z + fx * pxz + fy * pyz;
            float k = 1.0f / __builtin_sqrtf(dot_floats(vx, vy, vz, vx, vy, vz));
            float dx = k * vx, dy = k * vy, dz = k * vz;
            ulong key = tbuffer[pix];
            float t_emit, t_light;
            photon_times(&lf, xl, yl, zl, ex0, ey0, ez0, t_from, c, dx, dy, dz,
                         as_float(~(uint)(key >> 32)), &t_emit, &t_light);
            bool hit = key != 0;
            lo = mini(lo, hit ? ordered(t_emit) : INT_MAX);
            mid = maxi(mid, hit ? ordered(t_emit) : INT_MIN);
            hi = maxi(hi, hit ? ordered(t_light) : INT_MIN);
#if TB_FRAGMENTS
            for (int f = 0; f < TB_FRAGMENTS; ++f) {
                ulong fkey = fragments[(size_t)pix * TB_FRAGMENTS + f];
                if (fkey == 0)
                    break;
                photon_times(&lf, xl, yl, zl, ex0, ey0, ez0, t_from, c, dx, dy, dz,
                             as_float(~(uint)(fkey >> 32)), &t_emit, &t_light);
                lo = mini(lo, ordered(t_emit));
                mid = maxi(mid, ordered(t_emit));
                hi = maxi(hi, ordered(t_light));
            }
#endif
        }
        if (lo <= hi) {
            atomic_min(&window[4 * l], lo);
            atomic_max(&window[4 * l + 1], mid);
            atomic_max(&window[4 * l + 2], hi);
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
