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

/* The pixel directions p(x, y) = p00 + x px + y py of a View, in double. */
typedef struct {
    real p00x, p00y, p00z, pxx, pxy, pxz, pyx, pyy, pyz;
} PreciseView;

inline PreciseView precise_view(__constant const View* view)
{
    PreciseView pv = {view->p00.x, view->p00.y, view->p00.z, view->px.x, view->px.y,
                      view->px.z, view->py.x, view->py.y, view->py.z};
    return pv;
}

/* D' = A d + gamma beta (TB_RAY_DIRECTION, tb_formulas.h) in double, in the form
 * d + k beta + gamma beta, k = (gamma - 1)(d.beta) / |beta|^2: from beta itself (as
 * float-float), not from the float boost rows. In scalars, so that loops over pixels of it
 * vectorise. */
__attribute__((always_inline))
inline void precise_ray_direction(const PreciseFrame* pf, real dx, real dy, real dz,
                                  real* ox, real* oy, real* oz)
{
    real bx = pf->beta.x, by = pf->beta.y, bz = pf->beta.z, speed2 = pf->speed2;
    real gamma = pf->gamma;
    real k = speed2 > 0.0 ? (gamma - 1.0) * (dx * bx + dy * by + dz * bz) / speed2 : 0.0;
    *ox = dx + k * bx + gamma * bx, *oy = dy + k * by + gamma * by;
    *oz = dz + k * bz + gamma * bz;
}

/* S-distance from the imaging event along pixel (x, y)'s backward ray to the plane of the
 * triangle at rest in frame pf whose vertices are v[k * stride] for k = 0..2, 4..6 and
 * 8..10 (a TriRecord's first floats: stride 1; a run's records as columns, resolve.cl
 * RunColumns: the run's length). Written in scalars, so that a loop over pixels of it
 * vectorises (resolve.cl run_hit_distances). */
__attribute__((always_inline))          /* (inlined, so that the run's loop vectorises) */
inline real precise_hit_distance(const PreciseView* pv, const PreciseFrame* pf, int x, int y,
                                 const float* v, int stride)
{
    real dx = pv->p00x + (real)x * pv->pxx + (real)y * pv->pyx;
    real dy = pv->p00y + (real)x * pv->pxy + (real)y * pv->pyy;
    real dz = pv->p00z + (real)x * pv->pxz + (real)y * pv->pyz;
    real len = sqrtr(dx * dx + dy * dy + dz * dz);
    dx = dx / len, dy = dy / len, dz = dz / len;
    real ox, oy, oz;
    precise_ray_direction(pf, dx, dy, dz, &ox, &oy, &oz);
    real ax = v[0], ay = v[stride], az = v[2 * stride];
    real e1x = (real)v[4 * stride] - ax, e1y = (real)v[5 * stride] - ay;
    real e1z = (real)v[6 * stride] - az;
    real e2x = (real)v[8 * stride] - ax, e2y = (real)v[9 * stride] - ay;
    real e2z = (real)v[10 * stride] - az;
    real nx = e1y * e2z - e1z * e2y, ny = e1z * e2x - e1x * e2z, nz = e1x * e2y - e1y * e2x;
    real wx = ax - pf->x_from.x, wy = ay - pf->x_from.y, wz = az - pf->x_from.z;
    return (nx * wx + ny * wy + nz * wz) / (nx * ox + ny * oy + nz * oz);
}

#endif
