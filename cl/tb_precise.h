/* The hit distance s of a known pixel and triangle, recomputed in double precision.
 *
 * The raster keys are float32, which only has to pick the right triangle. Its distance is
 * ill-conditioned when |D'| = 1/D is small (approaching at 0.99c, |D'| ~ 0.07: gamma d + gamma
 * beta cancels), so T and Z are recomputed here from the float-float imaging event, the
 * float-float beta and the triangle's own vertices. Without fp64 this falls back to float. */
#ifndef TB_PRECISE_H
#define TB_PRECISE_H
#include "tb_types.h"

#ifdef cl_khr_fp64
#pragma OPENCL EXTENSION cl_khr_fp64 : enable
typedef double real;
typedef double3 real3;
#define TO_REAL3(v) ((double3)((double)(v).x, (double)(v).y, (double)(v).z))
#else
typedef float real;
typedef float3 real3;
#define TO_REAL3(v) (v)
#endif

/* sqrt as an LLVM intrinsic (PoCL's builtin is a library call; both correctly rounded) */
#ifdef cl_khr_fp64
inline real sqrtr(real x) { return __builtin_sqrt(x); }
#else
inline real sqrtr(real x) { return __builtin_sqrtf(x); }
#endif
inline real dot3r(real3 a, real3 b) { return a.x * b.x + a.y * b.y + a.z * b.z; }

inline real3 cross3r(real3 a, real3 b)
{
    return (real3)(a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x);
}

inline real3 real3_of(float4 hi, float4 lo)
{
    return TO_REAL3(hi.xyz) + TO_REAL3(lo.xyz);
}

/* What the hit distance needs of a frame, in double: beta, |beta|^2, gamma, x'_from
 * (precise_frame: the same for every pixel of the frame, so kept between pixels). */
typedef struct {
    real3 beta, x_from;
    real speed2, gamma;
} PreciseFrame;

inline PreciseFrame precise_frame(const FrameView fv)
{
    PreciseFrame pf;
    pf.beta = real3_of(fv.beta_hi, fv.beta_lo);
    pf.speed2 = dot3r(pf.beta, pf.beta);
    pf.gamma = 1.0 / sqrtr(1.0 - pf.speed2);
    pf.x_from = real3_of(fv.x_from, fv.x_from_lo);
    return pf;
}

/* S-distance from the imaging event along pixel (x, y)'s backward ray to the plane of the
 * triangle (v0, v1, v2) at rest in frame pf. */
inline real precise_hit_distance(__constant const View* view, const PreciseFrame* pf, int x,
                                 int y, float3 v0, float3 v1, float3 v2)
{
    real3 d = TO_REAL3(view->p00.xyz) + (real)x * TO_REAL3(view->px.xyz) +
              (real)y * TO_REAL3(view->py.xyz);
    d = d / sqrtr(dot3r(d, d));
    real3 beta = pf->beta;
    real speed2 = pf->speed2, gamma = pf->gamma;
    real k = speed2 > 0.0 ? (gamma - 1.0) * dot3r(d, beta) / speed2 : 0.0;
    real3 d_object = d + k * beta + gamma * beta;            /* D' = A d + gamma beta */
    real3 a = TO_REAL3(v0), e1 = TO_REAL3(v1) - a, e2 = TO_REAL3(v2) - a;
    real3 n = cross3r(e1, e2);
    real3 w0 = a - pf->x_from;
    return dot3r(n, w0) / dot3r(n, d_object);
}

#endif
