/* Scalar triples for the kernels that PoCL should vectorise across work-items.
 *
 * PoCL runs a work-group as a loop over its work-items and leaves vectorising that loop to
 * LLVM's loop vectoriser, which (LLVM 14) gives up on a loop where any value has a vector
 * type: a float4 load, a float3 sum, even `p->v.x` (clang loads the whole float4); so does
 * its vectorising of a loop inside a work-item. So resolve's plain runs read struct members
 * as floats (FIELD3) and compute on S3, a struct of three floats that LLVM splits into
 * scalars. Every function does the arithmetic of its float3 namesake in tb_fast.h in the
 * same order, so results are bit-identical to the vector code. (The lane kernels use
 * FLOATS_TO only: they run on explicit float16.)
 */
#ifndef TB_SCALAR_H
#define TB_SCALAR_H
#include "tb_formulas.h"

/* Where the device has AVX-512: TB_WIDE functions may use zmm (LLVM 15 for skylake-avx512
 * prefers 256 bits), and TB_RUN_LANES16 / TB_RUN_LANES vectorise the next loop 16 floats or
 * 8 doubles wide (resolve.cl's runs of 16 pixels, shadow_window.cl's rows); the same
 * operations per lane, so bit for bit the same. Elsewhere and with TB_PORTABLE: nothing.
 * (Zen 5, interleaved in one process: a run's float loops 16 wide took resolve -10% at the
 * bars at 0.9c and -5% at the teapot; a run's hit distances 8 wide, resolve 0.85x.) */
#ifndef TB_PORTABLE
#define TB_PORTABLE 0
#endif
#if defined(__AVX512F__) && !TB_PORTABLE
#define TB_WIDE __attribute__((min_vector_width(512)))
#define TB_RUN_LANES _Pragma("clang loop vectorize_width(8)")
#define TB_RUN_LANES16 _Pragma("clang loop vectorize_width(16)")
#else
#define TB_WIDE
#define TB_RUN_LANES
#define TB_RUN_LANES16
#endif

typedef struct {
    float x, y, z;
} S3;

inline S3 s3(float x, float y, float z)
{
    S3 r = {x, y, z};
    return r;
}
inline S3 s3_add(S3 a, S3 b) { return s3(a.x + b.x, a.y + b.y, a.z + b.z); }
inline S3 s3_sub(S3 a, S3 b) { return s3(a.x - b.x, a.y - b.y, a.z - b.z); }
inline S3 s3_scale(float k, S3 a) { return s3(k * a.x, k * a.y, k * a.z); }
inline float s3_dot(S3 a, S3 b) { return a.x * b.x + a.y * b.y + a.z * b.z; }
inline S3 s3_unit(S3 v) { return s3_scale(1.0f / __builtin_sqrtf(s3_dot(v, v)), v); }
/* ray_direction_in_frame (tb_relativity.h) on S3, from the boost rows a0..a2 */
inline S3 s3_ray_direction(S3 a0, S3 a1, S3 a2, S3 gbeta, S3 d_camera)
{
    return TB_RAY_DIRECTION(s3, s3_dot, s3_add, a0, a1, a2, gbeta, d_camera);
}

/* Index in floats of struct member m of T, and the xyz of a float4 member of the record
 * at float pointer p (any address space). */
#define FLOATS_TO(T, m) (__builtin_offsetof(T, m) / sizeof(float))
#define FIELD3(p, T, m) s3((p)[FLOATS_TO(T, m)], (p)[FLOATS_TO(T, m) + 1], (p)[FLOATS_TO(T, m) + 2])
#define FIELD_W(p, T, m) ((p)[FLOATS_TO(T, m) + 3])

#endif
