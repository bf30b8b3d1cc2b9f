/* LANES (16) values at a time in float16 lanes, for the kernels where a work-item takes 16
 * clusters, vertices or triangles (PoCL does not vectorise those across work-items by
 * itself: docs/ARCHITECTURE.md, PoCL notes). Leaves FP_CONTRACT off. */
#ifndef TB_LANES_H
#define TB_LANES_H
#include "tb_types.h"
#include "tb_fast.h"
#include "tb_scalar.h"

typedef union {
    float16 v;
    float s[LANES];
} FloatLanes;
typedef union {
    int16 v;
    int s[LANES];
} IntLanes;

/* 16 triples */
typedef struct {
    float16 x, y, z;
} V3;

inline V3 v3(float16 x, float16 y, float16 z)
{
    V3 r = {x, y, z};
    return r;
}
inline V3 v3_splat(float3 a) { return v3((float16)(a.x), (float16)(a.y), (float16)(a.z)); }
inline V3 v3_add(V3 a, V3 b) { return v3(a.x + b.x, a.y + b.y, a.z + b.z); }
inline V3 v3_sub(V3 a, V3 b) { return v3(a.x - b.x, a.y - b.y, a.z - b.z); }
inline V3 v3_scale(float16 k, V3 a) { return v3(k * a.x, k * a.y, k * a.z); }
inline V3 v3_neg(V3 a) { return v3(-a.x, -a.y, -a.z); }
inline V3 v3_select(int16 m, V3 a, V3 b) { return v3(m ? a.x : b.x, m ? a.y : b.y, m ? a.z : b.z); }
inline float16 max16(float16 a, float16 b) { return a > b ? a : b; }
#define LANE_INDEX ((int16)(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15))
inline float16 min16(float16 a, float16 b) { return a < b ? a : b; }

/* Products contracted as tb_fast.h's dot3, cross3 and dist2_2 are in the program (their
 * definitions come before any FP_CONTRACT OFF), which the triangle setup used before it
 * ran on float16: the same edge functions, bit for bit. */
#pragma OPENCL FP_CONTRACT ON
inline float16 v3_dot(V3 a, V3 b) { return a.x * b.x + a.y * b.y + a.z * b.z; }
inline V3 v3_cross(V3 a, V3 b)
{
    return v3(a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x);
}
inline float16 dist2_16(float16 ax, float16 ay, float16 bx, float16 by)
{
    float16 dx = ax - bx, dy = ay - by;
    return dx * dx + dy * dy;
}
#pragma OPENCL FP_CONTRACT OFF

/* The inverse aberration (tb_formulas.h) in 16 lanes, not normalised: the S direction of
 * the S' direction n_object is this over its length. */
inline V3 camera_ray_lanes(V3 n_object, V3 bhat, V3 gbeta, float16 gamma)
{
    return TB_CAMERA_RAY(v3_dot, v3_add, v3_sub, v3_scale, n_object, bhat, gbeta, gamma);
}

/* base[index.s[j]] in lane j, from private arrays: one 16-wide gather where the device has
 * AVX-512 (PoCL on such a CPU; LLVM turns the scalar loop into 8-wide gathers, whose two
 * halves, stored and read back as one vector, stall the load), else the scalar loop (and
 * with -DTB_PORTABLE=1: tbuffer/pipeline/opencl.py ProgramCache; its default: tb_scalar.h). */
inline float16 gather16(const float* base, int16 index)
{
#if defined(__AVX512F__) && !TB_PORTABLE
    return __builtin_ia32_gathersiv16sf((float16)(0.0f), base, index, (ushort)0xffff, 4);
#elif defined(__AVX2__) && !TB_PORTABLE
    float8 all = as_float8((int8)(-1));          /* (AVX2: two 8-wide gathers, in registers) */
    float8 lo = __builtin_ia32_gatherd_ps256((float8)(0.0f), base, index.lo, all, 4);
    float8 hi = __builtin_ia32_gatherd_ps256((float8)(0.0f), base, index.hi, all, 4);
    return __builtin_shufflevector(lo, hi, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15);
#else
    FloatLanes out;
    IntLanes at = {index};
    for (int j = 0; j < LANES; ++j)
        out.s[j] = base[at.s[j]];
    return out.v;
#endif
}

/* 1 / x and 1 / sqrt(x) in every lane, for bounds that carry a relative margin of 1e-4 or
 * more (the triangle boxes): the AVX-512 estimates (relative error < 2^-14) refined by one
 * Newton step (then within a few ulp) where the device has them, exact elsewhere. A
 * division or PoCL's sqrt call takes ~16 cycles of a core's one divider per 16 lanes. */
inline float16 recip16(float16 x)
{
#if defined(__AVX512F__) && !TB_PORTABLE
    float16 y = __builtin_ia32_rcp14ps512_mask(x, (float16)(0.0f), (ushort)0xffff);
    return y * (2.0f - x * y);
#else
    return 1.0f / x;
#endif
}
inline float16 rsqrt16(float16 x)
{
#if defined(__AVX512F__) && !TB_PORTABLE
    float16 y = __builtin_ia32_rsqrt14ps512_mask(x, (float16)(0.0f), (ushort)0xffff);
    return y * (1.5f - (0.5f * x) * (y * y));
#else
    return 1.0f / sqrt(x);
#endif
}

/* Bit j set where lane j of m is true (-1; comparisons' results): AVX-512's compare into a
 * mask register where the device has it, else lane by lane. */
inline uint lane_mask(int16 m)
{
#if defined(__AVX512F__) && !TB_PORTABLE
    return (uint)__builtin_ia32_cmpd512_mask(m, (int16)(0), 4, (ushort)0xffff);  /* != 0 */
#elif defined(__AVX2__) && !TB_PORTABLE
    int16 t = m != 0;                            /* (AVX2: the sign bits of two halves) */
    return (uint)__builtin_ia32_movmskps256(as_float8(t.lo))
           | ((uint)__builtin_ia32_movmskps256(as_float8(t.hi)) << 8);
#else
    IntLanes l = {m};
    uint mask = 0;
    for (int j = 0; j < LANES; ++j)
        mask |= (uint)(l.s[j] & 1) << j;
    return mask;
#endif
}

/* Appends the lanes of v whose bit is set in mask to out[0..], lowest lane first; returns
 * how many (AVX-512's compress store where the device has it). */
inline int append_lanes(int* out, int16 v, uint mask)
{
#if defined(__AVX512F__) && !TB_PORTABLE
    __builtin_ia32_compressstoresi512_mask((int16*)out, v, (ushort)mask);
    return __builtin_popcount(mask);
#else
    IntLanes l = {v};
    int k = 0;
    for (; mask != 0; mask &= mask - 1)
        out[k++] = l.s[__builtin_ctz(mask)];
    return k;
#endif
}

/* The least of the 16 lanes, by halves in registers (a vector stored and read back lane by
 * lane waits for the store). */
inline float min_lanes(float16 v)
{
    float8 a = v.lo < v.hi ? v.lo : v.hi;
    float4 b = a.lo < a.hi ? a.lo : a.hi;
    float2 c = b.lo < b.hi ? b.lo : b.hi;
    return minf(c.x, c.y);
}
inline float max_lanes(float16 v) { return -min_lanes(-v); }

/* Pairs (x, y) in lanes: pairs[2 i], pairs[2 i + 1] of the float array hold x and y of
 * element i (pair_lanes writes 16 elements, gather_pairs reads 16 at the given indices):
 * two 8-wide 64-bit gathers where the device has AVX-512, half the loads of two 16-wide
 * ones, else the scalar loop. */
inline void pair_lanes(float16 x, float16 y, float16* pairs)
{
    pairs[0] = __builtin_shufflevector(x, y, 0, 16, 1, 17, 2, 18, 3, 19, 4, 20, 5, 21, 6, 22, 7, 23);
    pairs[1] = __builtin_shufflevector(x, y, 8, 24, 9, 25, 10, 26, 11, 27, 12, 28, 13, 29, 14, 30, 15, 31);
}
inline void gather_pairs(const float* pairs, int16 index, float16* x, float16* y)
{
#if defined(__AVX512F__) && !TB_PORTABLE
    long8 lo = __builtin_ia32_gathersiv8di((long8)(0), pairs, index.lo, (uchar)0xff, 8);
    long8 hi = __builtin_ia32_gathersiv8di((long8)(0), pairs, index.hi, (uchar)0xff, 8);
    float16 a = as_float16(lo), b = as_float16(hi);
    *x = __builtin_shufflevector(a, b, 0, 2, 4, 6, 8, 10, 12, 14, 16, 18, 20, 22, 24, 26, 28, 30);
    *y = __builtin_shufflevector(a, b, 1, 3, 5, 7, 9, 11, 13, 15, 17, 19, 21, 23, 25, 27, 29, 31);
#elif defined(__AVX2__) && !TB_PORTABLE
    *x = gather16(pairs, 2 * index);             /* (AVX2: 8-wide gathers of x, then y) */
    *y = gather16(pairs + 1, 2 * index);
#else
    FloatLanes fx, fy;
    IntLanes at = {index};
    for (int j = 0; j < LANES; ++j) {
        fx.s[j] = pairs[2 * at.s[j]];
        fy.s[j] = pairs[2 * at.s[j] + 1];
    }
    *x = fx.v, *y = fy.v;
#endif
}

/* Four values of each of 16 lanes as the lanes' int4s (lane[j] = (r0, r1, r2, r3) of lane
 * j), transposed in registers by shuffles: a lane's record is then whole vector stores,
 * not sixteen scalar loads from a vector just stored. */
typedef union {
    int16 v[4];
    int4 lane[LANES];
} LaneQuads;

inline void quad_lanes(int16 r0, int16 r1, int16 r2, int16 r3, LaneQuads* q)
{
    int16 a = __builtin_shufflevector(r0, r1, 0, 16, 1, 17, 2, 18, 3, 19, 4, 20, 5, 21, 6, 22, 7, 23);
    int16 b = __builtin_shufflevector(r2, r3, 0, 16, 1, 17, 2, 18, 3, 19, 4, 20, 5, 21, 6, 22, 7, 23);
    int16 c = __builtin_shufflevector(r0, r1, 8, 24, 9, 25, 10, 26, 11, 27, 12, 28, 13, 29, 14, 30, 15, 31);
    int16 d = __builtin_shufflevector(r2, r3, 8, 24, 9, 25, 10, 26, 11, 27, 12, 28, 13, 29, 14, 30, 15, 31);
    q->v[0] = __builtin_shufflevector(a, b, 0, 1, 16, 17, 2, 3, 18, 19, 4, 5, 20, 21, 6, 7, 22, 23);
    q->v[1] = __builtin_shufflevector(a, b, 8, 9, 24, 25, 10, 11, 26, 27, 12, 13, 28, 29, 14, 15, 30, 31);
    q->v[2] = __builtin_shufflevector(c, d, 0, 1, 16, 17, 2, 3, 18, 19, 4, 5, 20, 21, 6, 7, 22, 23);
    q->v[3] = __builtin_shufflevector(c, d, 8, 9, 24, 25, 10, 11, 26, 27, 12, 13, 28, 29, 14, 15, 30, 31);
}

/* Lanes 0..15 of the four components of the 16 float4 records from p (64-byte aligned):
 * four vector loads, deinterleaved (out[c].s[j] = p[j].s[c]). (PoCL's vload16 is a
 * library call.) */
inline void load_records4(__global const float4* p, FloatLanes* out)
{
    __global const float16* q = (__global const float16*)p;
    float16 q0 = q[0], q1 = q[1], q2 = q[2], q3 = q[3];
    float16 xy0 = __builtin_shufflevector(q0, q1, 0, 4, 8, 12, 16, 20, 24, 28, 1, 5, 9, 13, 17, 21, 25, 29);
    float16 xy1 = __builtin_shufflevector(q2, q3, 0, 4, 8, 12, 16, 20, 24, 28, 1, 5, 9, 13, 17, 21, 25, 29);
    float16 zw0 = __builtin_shufflevector(q0, q1, 2, 6, 10, 14, 18, 22, 26, 30, 3, 7, 11, 15, 19, 23, 27, 31);
    float16 zw1 = __builtin_shufflevector(q2, q3, 2, 6, 10, 14, 18, 22, 26, 30, 3, 7, 11, 15, 19, 23, 27, 31);
    out[0].v = __builtin_shufflevector(xy0, xy1, 0, 1, 2, 3, 4, 5, 6, 7, 16, 17, 18, 19, 20, 21, 22, 23);
    out[1].v = __builtin_shufflevector(xy0, xy1, 8, 9, 10, 11, 12, 13, 14, 15, 24, 25, 26, 27, 28, 29, 30, 31);
    out[2].v = __builtin_shufflevector(zw0, zw1, 0, 1, 2, 3, 4, 5, 6, 7, 16, 17, 18, 19, 20, 21, 22, 23);
    out[3].v = __builtin_shufflevector(zw0, zw1, 8, 9, 10, 11, 12, 13, 14, 15, 24, 25, 26, 27, 28, 29, 30, 31);
}

/* Members at[0..n-1] (float indices into FrameView) of the frames of 16 lanes: `uniform` >= 0
 * broadcasts that frame (one frame for every lane, nearly always), else lane j reads
 * frame.s[j]. */
inline void frame_fields(__global const FrameView* frames, IntLanes frame, int uniform,
                         const int* at, int n, FloatLanes* out)
{
    if (uniform >= 0) {
        __global const float* fv = (__global const float*)(frames + uniform);
        for (int k = 0; k < n; ++k)
            out[k].v = (float16)(fv[at[k]]);
    } else {
        for (int j = 0; j < LANES; ++j) {
            __global const float* fv = (__global const float*)(frames + frame.s[j]);
            for (int k = 0; k < n; ++k)
                out[k].s[j] = fv[at[k]];
        }
    }
}

#endif
