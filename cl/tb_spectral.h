/* Relativistic Doppler colour shift and searchlight effect from precomputed tables
 * (host: tbuffer/spectral.py, DopplerTables; derivation: docs/doppler.md).
 *
 * A surface at rest in S' with reflectance rho, lit by a light of spectral intensity
 * k S(lambda) at rest in S_L, seen from the camera with Doppler factor D (= 1 / |D'|), the
 * photon from the light reaching the surface with Doppler factor D_L (frequency in S' over
 * frequency in S_L), sends the camera the spectral radiance (per unit wavelength)
 *
 *   searchlight:  w k D^5 D_L^5 rho(D lambda) S(D D_L lambda),   w = cos(theta') / r'^2
 *   shift only:   the same spectrum without D^5 D_L^5, scaled to the luminance it has at
 *                 D = D_L = 1 (only its colour changes).
 *
 * The tables hold ln XYZ of rho(D lambda) S(D D_L lambda) as a function of u = ln D and
 * v = ln (D D_L), so a light costs one or two table interpolations and three exp().
 */
#ifndef TB_SPECTRAL_H
#define TB_SPECTRAL_H
#include "tb_types.h"
#include "tb_fast.h"

typedef struct {
    float4 xyz_to_rgb[3];     /* rows of the XYZ -> linear Rec.709 matrix */
    float4 grid1;             /* 1D tables: x: -U, y: 1/h_u, z: -V, w: 1/h_v (n1 nodes each) */
    float4 grid2;             /* 2D tables: x: -U, y: 1/h_u, z: -V, w: 1/h_v (n2 x n2 nodes) */
    int n1;                   /* nodes per side of the 1D tables */
    int n2;                   /* nodes per side of the 2D tables */
    int spectra;              /* light spectra S */
    int searchlight;          /* 1: searchlight (D^5 D_L^5), 0: colour shift only */
    int light_table_row;      /* first row of the light-alone tables in table1d */
    int texture_rows;         /* -DTB_DOPPLER_TEXTURES: where material_index holds, per
                               * TriShading row, the offset of its palette map (-1: none) */
    int unused[2];
} DopplerView;

/* exp and log as plain arithmetic (relative error ~2e-7): this PoCL runs the builtins as
 * scalar library calls, which cost more than the rest of the Doppler shading together. */
inline float tb_exp(float x)
{
    float t = minf(maxf(x, -87.0f), 88.0f) * 1.44269504f;     /* log2(e) x */
    int i = (int)t;
    i -= t < (float)i ? 1 : 0;                                 /* floor */
    float y = (t - (float)i - 0.5f) * 0.693147181f;            /* |y| <= ln(2)/2 */
    float p = 1.0f + y * (1.0f + y * (0.5f + y * (0.166666667f + y * (0.0416666667f
              + y * (0.00833333333f + y * 0.00138888889f)))));
    return as_float((i + 127) << 23) * 1.41421356f * p;       /* 2^i 2^(1/2) e^y */
}

inline float tb_log(float x)                                   /* x > 0, normal */
{
    int bits = as_int(x);
    int e = ((bits >> 23) & 0xff) - 127;
    float m = as_float((bits & 0x007fffff) | 0x3f800000);     /* [1, 2) */
    if (m > 1.41421356f) {
        m *= 0.5f;
        e += 1;
    }
    float s = (m - 1.0f) / (m + 1.0f), s2 = s * s;             /* |s| <= 0.172 */
    float p = s * (2.0f + s2 * (0.666666667f + s2 * (0.4f + s2 * 0.285714286f)));
    return (float)e * 0.693147181f + p;
}

/* Linear interpolation of n rows from `base`, at fractional node x (clamped). */
TB_INLINE float3 tb_lerp_rows(__global const float4* table, int base, float x, int n)
{
    x = minf(maxf(x, 0.0f), (float)(n - 1));
    int i = mini((int)x, n - 2);
    float f = x - (float)i;
    float3 a = table[base + i].xyz, b = table[base + i + 1].xyz;
    return a + f * (b - a);
}

/* ln XYZ of rho(D lambda) S(D lambda): surface and light at rest in the same frame. */
TB_INLINE float3 tb_log_xyz_same_frame(__constant const DopplerView* dv,
                                    __global const float4* table1d, int pair, float log_d)
{
    int n1 = dv->n1;
    return tb_lerp_rows(table1d, pair * (n1 + 1), (log_d - dv->grid1.x) * dv->grid1.y, n1);
}

/* ln XYZ of rho(D lambda) S(D D_L lambda): light alone on the fine 1D grid in v, plus the
 * slowly varying reflectance remainder from the bilinear 2D table. */
TB_INLINE float3 tb_log_xyz_cross_frame(__constant const DopplerView* dv,
                                     __global const float4* table1d,
                                     __global const float4* table2d,
                                     int pair, int spectrum, float log_d, float log_ddl)
{
    int n1 = dv->n1, n2 = dv->n2;
    float3 light = tb_lerp_rows(table1d, dv->light_table_row + spectrum * n1,
                                (log_ddl - dv->grid1.z) * dv->grid1.w, n1);
    float x = minf(maxf((log_d - dv->grid2.x) * dv->grid2.y, 0.0f), (float)(n2 - 1));
    float y = minf(maxf((log_ddl - dv->grid2.z) * dv->grid2.w, 0.0f), (float)(n2 - 1));
    int i = mini((int)x, n2 - 2), j = mini((int)y, n2 - 2);
    float fx = x - (float)i, fy = y - (float)j;
    int base = (pair * n2 + i) * n2 + j;
    float3 a = table2d[base].xyz, b = table2d[base + 1].xyz;
    float3 c = table2d[base + n2].xyz, d = table2d[base + n2 + 1].xyz;
    float3 ab = a + fy * (b - a), cd = c + fy * (d - c);
    return light + ab + fx * (cd - ab);
}

/* ln XYZ of one observed term: searchlight adds ln(D^5 D_L^5) = 5 v; shift only rescales
 * to the term's luminance at rest (row n1 of the pair's 1D table). */
TB_INLINE float3 tb_doppler_log(__constant const DopplerView* dv, __global const float4* table1d,
                             int pair, float3 log_xyz, float log_ddl)
{
    if (dv->searchlight)
        return log_xyz + 5.0f * log_ddl;
    float rest_log_y = table1d[pair * (dv->n1 + 1) + dv->n1].y;
    return log_xyz + (rest_log_y - log_xyz.y);
}

/* The reflected light of a light of spectrum s at unit weight, as XYZ at the camera.
 * log_dl = ln D_L (0 for a light at rest with the surface). Same-frame terms are evaluated
 * once per pixel, outside the light loop, where the exp() builtin vectorises; cross-frame
 * ones inside it, where tb_exp is much faster on this PoCL (measured, bench/doppler_cost.py). */
TB_INLINE float3 tb_doppler_light(__constant const DopplerView* dv, __global const float4* table1d,
                               __global const float4* table2d, int material, int spectrum,
                               bool same_frame, float log_d, float log_dl)
{
    int pair = material * dv->spectra + spectrum;
    if (same_frame) {
        float3 g = tb_doppler_log(dv, table1d, pair,
                                  tb_log_xyz_same_frame(dv, table1d, pair, log_d), log_d);
        return (float3)(exp(g.x), exp(g.y), exp(g.z));
    }
    float v = log_d + log_dl;
    float3 g = tb_doppler_log(dv, table1d, pair,
                              tb_log_xyz_cross_frame(dv, table1d, table2d, pair, spectrum,
                                                     log_d, v), v);
    return (float3)(tb_exp(g.x), tb_exp(g.y), tb_exp(g.z));
}

/* The sum over a pixel's light terms, as XYZ. Same-frame terms depend only on (material,
 * spectrum, D), so consecutive ones of one spectrum (the ambient white, the lights at rest
 * with the surface) just add their weights, and one lookup serves them all. */
typedef struct {
    float3 xyz;               /* terms already looked up */
    float pending_w;          /* summed weight of the pending same-frame terms ... */
    int pending_s;            /* ... of this spectrum */
} TbDopplerSum;

/* (Passed and returned by value: private structs behind pointers keep PoCL from
 * vectorising the kernel.) */
inline TbDopplerSum tb_sum_init(float ambient)
{
    TbDopplerSum sum;
    sum.xyz = (float3)(0.0f);
    sum.pending_w = ambient;                 /* the ambient light is white: spectrum 0 */
    sum.pending_s = 0;
    return sum;
}

inline TbDopplerSum tb_sum_flush(__constant const DopplerView* dv, __global const float4* table1d,
                                 __global const float4* table2d, int material, TbDopplerSum sum,
                                 float log_d)
{
    if (sum.pending_w > 0.0f)
        sum.xyz += sum.pending_w * tb_doppler_light(dv, table1d, table2d, material,
                                                    sum.pending_s, true, log_d, 0.0f);
    sum.pending_w = 0.0f;
    return sum;
}

/* Add weight (k cos / r^2 x visibility) of a light of spectrum s. */
inline TbDopplerSum tb_sum_add(__constant const DopplerView* dv, __global const float4* table1d,
                               __global const float4* table2d, int material, TbDopplerSum sum,
                               int spectrum, bool same_frame, float weight, float log_d,
                               float log_dl)
{
    if (!same_frame) {
        sum.xyz += weight * tb_doppler_light(dv, table1d, table2d, material, spectrum, false,
                                             log_d, log_dl);
        return sum;
    }
    if (spectrum != sum.pending_s) {
        sum = tb_sum_flush(dv, table1d, table2d, material, sum, log_d);
        sum.pending_s = spectrum;
    }
    sum.pending_w += weight;
    return sum;
}

TB_INLINE float3 tb_sum_xyz(__constant const DopplerView* dv, __global const float4* table1d,
                         __global const float4* table2d, int material, TbDopplerSum sum,
                         float log_d)
{
    return tb_sum_flush(dv, table1d, table2d, material, sum, log_d).xyz;
}

TB_INLINE float3 tb_xyz_to_rgb(__constant const DopplerView* dv, float3 xyz)
{
    return (float3)(dot3(dv->xyz_to_rgb[0].xyz, xyz), dot3(dv->xyz_to_rgb[1].xyz, xyz),
                    dot3(dv->xyz_to_rgb[2].xyz, xyz));
}

#endif
