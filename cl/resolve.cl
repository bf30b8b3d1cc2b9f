/* Stage 6: resolve and shade (host: tbuffer/pipeline/resolve.py).
 *
 * Per pixel: unpack the Time-Buffer key, rebuild the hit in the triangle's rest frame S',
 * write T (S emission time), Z (S-distance), ID, OBJ and the shaded colour.
 * A triangle of a smooth or textured object, or with a glTF base colour factor other than 1
 * (TriRecord.normal.w >= 0), reads its TriShading row: at the hit's barycentric coordinates
 * its vertex normals (normals = "smooth") and its texture coordinates; the reflectance is
 * colour * factor * texel (bilinear, repeat).
 * Lambert: cosine law in the surface's rest frame. A light at rest in frame S_L lights the
 * receiver event by the photon emitted at the retarded event (t_E = t_P - |x_P - x_L|/c in
 * S_L); that photon's displacement, transformed into S', gives the aberrated incident
 * direction and the distance the photon travelled in S'. Shadows (tb_shadow.h): the static
 * cube map of the opaque occluders at rest with the light, and the exact lists of the others
 * (the photon's own segment against each listed triangle in the triangle's rest frame).
 * With -DTB_DOPPLER=1 (scene `doppler = true`) the colour is spectral: the Doppler factors
 * of the camera (D) and of each light's photon (D_L) index precomputed tables (tb_spectral.h).
 * With -DTB_DOPPLER_TEXTURES=1 as well (a textured or base-coloured object), such a
 * triangle's reflectance is quantised to a palette (tbuffer/textures.py DopplerPalettes):
 * each of the four bilinear texels is a material of the tables, and the Doppler-shifted
 * XYZ of their materials (ambient and every light) are blended with the bilinear weights.
 * D = 1/|D'| is written to d_out in both variants (0 where nothing is visible).
 * With -DTB_FRAGMENTS=K (translucent objects) the K nearest translucent fragments of
 * raster_fragments are shaded too and composited front to back over the opaque surface;
 * the T, Z, ID, OBJ and D channels are then those of the nearest surface.
 */
#include "tb_shadow.h"
#include "tb_precise.h"
#include "tb_spectral.h"
#include "tb_scalar.h"
#include "tb_preview.h"

#ifndef TB_DOPPLER
#define TB_DOPPLER 0
#endif
#ifndef TB_FRAGMENTS
#define TB_FRAGMENTS 0
#endif
#ifndef TB_NO_PLAIN_RUNS                        /* 1: every run through shade_hit (the tests' */
#define TB_NO_PLAIN_RUNS 0                      /* reference for the plain-run path) */
#endif
#ifndef TB_RESOLVE_AHEAD                        /* runs ahead of the output lines prefetched */
#define TB_RESOLVE_AHEAD 16                     /* (0: none; 8 was too near once background
                                                 * runs read no keys: the run marks) */
#endif
#ifndef TB_DOPPLER_TEXTURES                     /* with TB_DOPPLER: textured or base-coloured */
#define TB_DOPPLER_TEXTURES 0                   /* triangles read palette maps (below) */
#endif

/* The buffers every shaded hit reads (kernel arguments, gathered to keep calls short). */
typedef struct {
    __constant const View* view;
    __global const FrameView* frames;
    __global const LightData* lights;
    __global const TriRecord* records;
    __global const TriShading* shading;
    __global const float4* color;
    __global const TextureInfo* texture_info;
    __global const float4* texels;
    __global const float* shadow_maps;          /* occluder distances (tb_shadow.h) */
    __global const ShadowInfo* shadow_info;
    __global const float4* shadow_faces;
    __constant const DopplerView* dv;
    __global const float4 *table1d, *table2d;
    __global const int* material_index;
    ShadowOccluders occluders;                  /* exact shadow lists (tb_shadow.h) */
} ShadeInputs;

/* Channels of one visible event. */
typedef struct {
    float t, z, doppler;
} HitChannels;

/* Barycentric coordinates (of vertices 1 and 2) of rest-frame point x projected onto the
 * triangle's plane. */
inline float2 barycentric(const TriRecord rec, float3 x)
{
    float3 e1 = rec.v1.xyz - rec.v0.xyz, e2 = rec.v2.xyz - rec.v0.xyz, p = x - rec.v0.xyz;
    float3 n = cross3(e1, e2);
    float inv = 1.0f / dot3(n, n);
    return (float2)(dot3(cross3(p, e2), n) * inv, dot3(cross3(e1, p), n) * inv);
}

inline int wrap_index(int i, int n)
{
    int k = i % n;
    return k < 0 ? k + n : k;
}

/* The four texels around (u, v) of a width x height image (v = 0: its bottom row), wrap
 * mode repeat: their indices, row-major (top-left, top-right, bottom-left, bottom-right),
 * and the bilinear weights (ax, ay) between texel centres. The one texture addressing of
 * the kernels: colour textures (texture_sample) and Doppler palette maps (palette_corners). */
typedef struct {
    int4 index;
    float ax, ay;
} TexelCorners;

TB_INLINE TexelCorners texel_corners(int width, int height, float u, float v)
{
    float x = u * (float)width - 0.5f, y = (1.0f - v) * (float)height - 0.5f;
    float x0 = floorf_(x), y0 = floorf_(y);
    TexelCorners t;
    t.ax = x - x0, t.ay = y - y0;
    int c0 = wrap_index((int)x0, width), c1 = wrap_index((int)x0 + 1, width);
    int r0 = wrap_index((int)y0, height), r1 = wrap_index((int)y0 + 1, height);
    t.index = (int4)(r0 * width + c0, r0 * width + c1, r1 * width + c0, r1 * width + c1);
    return t;
}

/* Texture t at (u, v), bilinear (texel_corners). */
TB_INLINE float3 texture_sample(__global const TextureInfo* info, __global const float4* texels,
                             int t, float u, float v)
{
    const TextureInfo ti = info[t];
    const TexelCorners k = texel_corners(ti.width, ti.height, u, v);
    __global const float4* img = texels + ti.first;
    float ax = k.ax, ay = k.ay;
    float3 top = (1.0f - ax) * img[k.index.x].xyz + ax * img[k.index.y].xyz;
    float3 bottom = (1.0f - ax) * img[k.index.z].xyz + ax * img[k.index.w].xyz;
    return (1.0f - ay) * top + ay * bottom;
}

/* The table materials of the four texels around (u, v) (texel_corners) of the palette map
 * at `map` in material_index (width, height, then the texels' materials, top row first)
 * and their bilinear weights; repeated materials merged into the first one. */
typedef struct {
    int4 m;
    float4 w;
} TbTexelMaterials;

inline TbTexelMaterials palette_corners(__global const int* mi, int map, float u, float v)
{
    const TexelCorners k = texel_corners(mi[map], mi[map + 1], u, v);
    float ax = k.ax, ay = k.ay;
    __global const int* img = mi + map + 2;
    TbTexelMaterials t;
    t.m = (int4)(img[k.index.x], img[k.index.y], img[k.index.z], img[k.index.w]);
    t.w = (float4)((1.0f - ax) * (1.0f - ay), ax * (1.0f - ay), (1.0f - ax) * ay, ax * ay);
    if (t.m.w == t.m.x) {
        t.w.x += t.w.w;
        t.w.w = 0.0f;
    } else if (t.m.w == t.m.y) {
        t.w.y += t.w.w;
        t.w.w = 0.0f;
    } else if (t.m.w == t.m.z) {
        t.w.z += t.w.w;
        t.w.w = 0.0f;
    }
    if (t.m.z == t.m.x) {
        t.w.x += t.w.z;
        t.w.z = 0.0f;
    } else if (t.m.z == t.m.y) {
        t.w.y += t.w.z;
        t.w.z = 0.0f;
    }
    if (t.m.y == t.m.x) {
        t.w.x += t.w.y;
        t.w.y = 0.0f;
    }
    return t;
}

/* XYZ of the four texels' sums, blended with their weights (zero weights skipped). */
TB_INLINE float3 tb_blend_xyz(__constant const DopplerView* dv, __global const float4* table1d,
                           __global const float4* table2d, const TbTexelMaterials t,
                           TbDopplerSum s0, TbDopplerSum s1, TbDopplerSum s2, TbDopplerSum s3,
                           float log_d)
{
    float3 xyz = t.w.x * tb_sum_xyz(dv, table1d, table2d, t.m.x, s0, log_d);
    if (t.w.y > 0.0f)
        xyz += t.w.y * tb_sum_xyz(dv, table1d, table2d, t.m.y, s1, log_d);
    if (t.w.z > 0.0f)
        xyz += t.w.z * tb_sum_xyz(dv, table1d, table2d, t.m.z, s2, log_d);
    if (t.w.w > 0.0f)
        xyz += t.w.w * tb_sum_xyz(dv, table1d, table2d, t.m.w, s3, log_d);
    return xyz;
}

/* The hit distance of triangle record `rec` at pixel (x, y) (tb_precise.h). pf and
 * pf_frame: the precise_frame kept from the last call and its frame (-1: none). */
inline real hit_distance(const ShadeInputs* in, const PreciseView* pv, const TriRecord* rec,
                         int x, int y, PreciseFrame* pf, int* pf_frame)
{
    int f = as_int(rec->v0.w);
    if (f != *pf_frame)
        *pf = precise_frame(in->frames[f]), *pf_frame = f;
    return precise_hit_distance(pv, pf, x, y, (const float*)rec, 1);
}

#if TB_RESOLVE_RUN != 16
#error "resolve.cl transposes a run's 16 records (run_columns)"
#endif
/* A run's TriRecords as columns: f[m][j] = float m of pixel j's record (16 floats a record),
 * so that loops over the run's pixels read a member in one vector load, not a gather
 * (gathers of the records' members were ~a tenth of resolve's samples at the bars at 0.9c;
 * the columns, with the transpose unrolled, took resolve -14% there, on the Zen 5). */
typedef union {
    float16 v[16];
    float f[16][TB_RESOLVE_RUN];
} RunColumns;

/* A TriRecord as one float16 line (run_columns' rows). */
typedef union {
    float16 v;
    TriRecord r;
} RecordLine;

/* The 16 x 16 transpose of rows[] (as float16 lines) into c: 4 rounds of 16 two-vector
 * shuffles, each swapping the off-diagonal blocks of its pairs of rows (blocks of 8, 4, 2,
 * then 1 floats). Unrolled: as a loop over the rows that tested bit d, LLVM kept it a loop
 * of branches and stores, which cost more than the gathers. */
#define TB_IDX(...) __VA_ARGS__
#define TB_SWAP_BLOCKS(a, b, d, lo, hi)                                                         \
    _Pragma("unroll")                                                                          \
    for (int p = 0; p < 8; ++p) {                     /* (rows i and i + d, bit d of i 0) */  \
        int i = p / d * 2 * d + p % d;                                                         \
        float16 x = a[i], y = a[i + d];                                                        \
        b[i] = __builtin_shufflevector(x, y, lo);                                              \
        b[i + d] = __builtin_shufflevector(x, y, hi);                                          \
    }
inline void run_columns(const float16* rows, RunColumns* c)
{
    float16 t[16];
    TB_SWAP_BLOCKS(rows, t, 8, TB_IDX(0, 1, 2, 3, 4, 5, 6, 7, 16, 17, 18, 19, 20, 21, 22, 23),
                   TB_IDX(8, 9, 10, 11, 12, 13, 14, 15, 24, 25, 26, 27, 28, 29, 30, 31))
    TB_SWAP_BLOCKS(t, c->v, 4, TB_IDX(0, 1, 2, 3, 16, 17, 18, 19, 8, 9, 10, 11, 24, 25, 26, 27),
                   TB_IDX(4, 5, 6, 7, 20, 21, 22, 23, 12, 13, 14, 15, 28, 29, 30, 31))
    TB_SWAP_BLOCKS(c->v, t, 2, TB_IDX(0, 1, 16, 17, 4, 5, 20, 21, 8, 9, 24, 25, 12, 13, 28, 29),
                   TB_IDX(2, 3, 18, 19, 6, 7, 22, 23, 10, 11, 26, 27, 14, 15, 30, 31))
    TB_SWAP_BLOCKS(t, c->v, 1, TB_IDX(0, 16, 2, 18, 4, 20, 6, 22, 8, 24, 10, 26, 12, 28, 14, 30),
                   TB_IDX(1, 17, 3, 19, 5, 21, 7, 23, 9, 25, 11, 27, 13, 29, 15, 31))
}
#undef TB_SWAP_BLOCKS
#undef TB_IDX

/* The hit distances of the TB_RESOLVE_RUN pixels from `first`, their records in `cols`,
 * all in frame pf (lanes without a hit compute one that is not used), in a loop that LLVM
 * vectorises: each pixel is a chain of double square roots and divisions, which one pixel
 * at a time leaves unoverlapped. With AVX-512 in 8 lanes (zmm, TB_RUN_LANES: tb_scalar.h):
 * LLVM 15 for skylake-avx512 would take 4. */
TB_WIDE inline void run_hit_distances(const PreciseView* view, const PreciseFrame* pf,
                                      const RunColumns* cols, int first, int W, real* s)
{
    /* local copies, which s cannot alias: their loads leave the loop */
    const PreciseView pv = *view;
    const PreciseFrame frame = *pf;
    int x0 = first % W, y0 = first / W;         /* a run crosses at most one row end */
    TB_RUN_LANES
    for (int j = 0; j < TB_RESOLVE_RUN; ++j) {
        int wrap = x0 + j >= W;
        s[j] = precise_hit_distance(&pv, &frame, x0 + j - (wrap ? W : 0), y0 + wrap,
                                    &cols->f[0][j], TB_RESOLVE_RUN);
    }
}

/* A hit's corner data: a smooth or textured triangle's TriShading row (row >= 0), and its
 * barycentric weights b0, b1, b2 and texture coordinates (u, v) at the hit (row < 0: b0 = 1). */
typedef struct {
    int row;
    TriShading corners;
    float b0, b1, b2, u, v;
} SurfacePoint;

TB_INLINE void surface_point(const ShadeInputs* in, const TriRecord* rec, float3 x_object,
                             SurfacePoint* p)
{
    p->row = as_int(rec->normal.w);
    p->b0 = 1.0f, p->b1 = 0.0f, p->b2 = 0.0f;
    p->u = 0.0f, p->v = 0.0f;
    if (p->row >= 0) {
        p->corners = in->shading[p->row];
        float2 b = barycentric(*rec, x_object);
        p->b0 = 1.0f - b.x - b.y, p->b1 = b.x, p->b2 = b.y;
        const TriShading k = p->corners;
        p->u = p->b0 * k.n0.w + p->b1 * k.n1.w + p->b2 * k.n2.w;
        p->v = p->b0 * k.tex_v.x + p->b1 * k.tex_v.y + p->b2 * k.tex_v.z;
    }
}

/* The shading variants: each defines SurfaceLight (the reflectance at a hit and the sum
 * over its lights) and the same five steps, which shade_hit runs in order:
 *   surface_reflectance  the reflectance of object obj at point p (D = 1/inv_doppler)
 *   surface_unlit        the colour of flat shading: unlit (Doppler: white light at rest)
 *   surface_light_init   starts the light sum (Doppler: with the white ambient term)
 *   surface_add_light    one light's Lambert term: cos/r^2 `geometry`, `visible`, ln D_L
 *   surface_colour       the lit colour */
#if !TB_DOPPLER
/* RGB: reflectance colour * factor * texel; irradiance summed per channel. */
typedef struct {
    float3 albedo, irradiance;
} SurfaceLight;

TB_INLINE void surface_reflectance(const ShadeInputs* in, uint obj, const SurfacePoint* p,
                                   float inv_doppler, SurfaceLight* s)
{
    s->albedo = in->color[obj].xyz;
    if (p->row >= 0) {
        s->albedo *= p->corners.material.xyz;
        int texture = as_int(p->corners.material.w);
        if (texture >= 0)
            s->albedo *= texture_sample(in->texture_info, in->texels, texture, p->u, p->v);
    }
}

TB_INLINE float3 surface_unlit(const ShadeInputs* in, const SurfaceLight* s)
{
    return s->albedo;
}

TB_INLINE void surface_light_init(const ShadeInputs* in, SurfaceLight* s)
{
    s->irradiance = (float3)(0.0f);             /* (the ambient term: surface_colour) */
}

TB_INLINE void surface_add_light(const ShadeInputs* in, SurfaceLight* s, const LightData* light,
                                 bool same_frame, float geometry, float visible, float log_dl)
{
    s->irradiance += light->intensity.xyz * geometry * visible;
}

TB_INLINE float3 surface_colour(const ShadeInputs* in, const SurfaceLight* s)
{
    return s->albedo * (in->view->ambient + s->irradiance);
}
#else
/* Spectral Doppler: the reflectance is a material of the tables; the light sum is XYZ at the
 * camera. A palette-mapped triangle (palette_reflectance) blends its four texels' materials,
 * each with a light sum of its own (sum: texel 0 or the unmapped material; sum1..3). */
typedef struct {
    int material;
    float log_d;                                /* ln D, surface frame -> camera */
    bool blend;                                 /* palette texels 1..3 weigh in */
    TbTexelMaterials tm;
    TbDopplerSum sum, sum1, sum2, sum3;
} SurfaceLight;

#if TB_DOPPLER_TEXTURES
/* A palette map's four texels around (u, v) (textured or base-coloured triangles). */
TB_INLINE void palette_reflectance(const ShadeInputs* in, const SurfacePoint* p, SurfaceLight* s)
{
    if (p->row < 0)
        return;
    int map = in->material_index[in->dv->texture_rows + p->row];
    if (map >= 0) {
        s->tm = palette_corners(in->material_index, map, p->u, p->v);
        s->material = s->tm.m.x;
        s->blend = s->tm.w.y > 0.0f || s->tm.w.z > 0.0f || s->tm.w.w > 0.0f;
    }
}
#else
inline void palette_reflectance(const ShadeInputs* in, const SurfacePoint* p, SurfaceLight* s)
{
}                                               /* (no palette maps: one material per object) */
#endif

TB_INLINE void surface_reflectance(const ShadeInputs* in, uint obj, const SurfacePoint* p,
                                   float inv_doppler, SurfaceLight* s)
{
    s->log_d = -tb_log(inv_doppler);
    s->material = in->material_index[obj];
    s->blend = false;
    palette_reflectance(in, p, s);
}

TB_INLINE float3 surface_unlit(const ShadeInputs* in, const SurfaceLight* s)
{
    if (s->blend)
        return tb_xyz_to_rgb(in->dv, tb_blend_xyz(in->dv, in->table1d, in->table2d, s->tm,
                                                  tb_sum_init(1.0f), tb_sum_init(1.0f),
                                                  tb_sum_init(1.0f), tb_sum_init(1.0f),
                                                  s->log_d));
    return tb_xyz_to_rgb(in->dv, tb_sum_xyz(in->dv, in->table1d, in->table2d, s->material,
                                            tb_sum_init(1.0f), s->log_d));
}

TB_INLINE void surface_light_init(const ShadeInputs* in, SurfaceLight* s)
{
    s->sum = tb_sum_init(in->view->ambient);    /* ambient: white, at rest with the surface */
    s->sum1 = s->sum2 = s->sum3 = s->sum;
}

TB_INLINE void surface_add_light(const ShadeInputs* in, SurfaceLight* s, const LightData* light,
                                 bool same_frame, float geometry, float visible, float log_dl)
{
    float wl = light->spectrum_scale * geometry * visible;
    int spectrum = (int)light->spectrum_index;
    s->sum = tb_sum_add(in->dv, in->table1d, in->table2d, s->material, s->sum, spectrum,
                        same_frame, wl, s->log_d, log_dl);
    if (s->blend) {
        if (s->tm.w.y > 0.0f)
            s->sum1 = tb_sum_add(in->dv, in->table1d, in->table2d, s->tm.m.y, s->sum1, spectrum,
                                 same_frame, wl, s->log_d, log_dl);
        if (s->tm.w.z > 0.0f)
            s->sum2 = tb_sum_add(in->dv, in->table1d, in->table2d, s->tm.m.z, s->sum2, spectrum,
                                 same_frame, wl, s->log_d, log_dl);
        if (s->tm.w.w > 0.0f)
            s->sum3 = tb_sum_add(in->dv, in->table1d, in->table2d, s->tm.m.w, s->sum3, spectrum,
                                 same_frame, wl, s->log_d, log_dl);
    }
}

TB_INLINE float3 surface_colour(const ShadeInputs* in, const SurfaceLight* s)
{
    if (s->blend)
        return tb_xyz_to_rgb(in->dv, tb_blend_xyz(in->dv, in->table1d, in->table2d, s->tm,
                                                  s->sum, s->sum1, s->sum2, s->sum3, s->log_d));
    float3 xyz = tb_sum_xyz(in->dv, in->table1d, in->table2d, s->material, s->sum, s->log_d);
    return tb_xyz_to_rgb(in->dv, xyz);
}
#endif

/* Colour of the hit of triangle record `rec` at pixel (x, y), at hit distance s_precise
 * (hit_distance), and its channels. */
TB_INLINE float3 shade_hit(const ShadeInputs* in, const TriRecord rec, int x, int y,
                        real s_precise, HitChannels* out)
{
    __constant const View* view = in->view;
    float c = view->c;
    float t_from = view->x_from.w;
    int f = as_int(rec.v0.w);
    const FrameView fv = in->frames[f];
    float s = (float)s_precise;

    float3 d_camera = unit3(view->p00.xyz + (float)x * view->px.xyz + (float)y * view->py.xyz);
    uint obj = as_uint(rec.v1.w);
    out->t = (float)(((real)t_from + (real)view->x_from_lo.w) - s_precise / (real)c);
    out->z = s;

    float3 dir_object = ray_direction_in_frame(fv, d_camera);
    float inv_doppler = len3(dir_object);       /* |D'| = 1 / D */
    out->doppler = 1.0f / inv_doppler;

    /* The receiver event in S, and in S'. */
    float4 e_camera = (float4)(view->x_from.xyz + s * d_camera, t_from - s / c);
    float3 x_object = fv.x_from.xyz + s * dir_object;

    SurfacePoint p;
    surface_point(in, &rec, x_object, &p);
    SurfaceLight surface;
    surface_reflectance(in, obj, &p, inv_doppler, &surface);
    if (view->shading == 0)                     /* flat */
        return surface_unlit(in, &surface);
    /* n: the geometric normal, which decides the side facing the viewer (two-sided), lifts
     * shadow receivers and (smooth triangles) which lights are in front; n_shade: the
     * normal of the cosine law, the interpolated one of a smooth triangle, turned with n. */
    float3 n = rec.normal.xyz;
    bool smooth = p.row >= 0 && p.corners.tex_v.w != 0.0f;
    float3 n_shade = smooth ? unit3(p.b0 * p.corners.n0.xyz + p.b1 * p.corners.n1.xyz
                                    + p.b2 * p.corners.n2.xyz)
                            : n;
    if (dot3(n, dir_object) > 0.0f) {
        n = -n;
        n_shade = -n_shade;
    }

    surface_light_init(in, &surface);
    for (int l = 0; l < view->lights; ++l) {
        LightData light = in->lights[l];
        int lf = (int)light.position.w;
        const FrameView lv = in->frames[lf];
        float3 to_light;                        /* receiver -> retarded light, in S' */
        float log_dl = 0.0f;                    /* ln D_L, light frame -> surface frame */
        if (lf == f) {
            to_light = light.position.xyz - x_object;
        } else {
            float3 x_light_frame = object_from_camera(lv, e_camera, c).xyz;
            float3 photon = x_light_frame - light.position.xyz;        /* in S_L */
            float4 photon_camera = camera_from_object_vec(lv, (float4)(photon, len3(photon) / c), c);
            to_light = -object_from_camera_vec(fv, photon_camera, c).xyz;
            /* photon frequency ratio = ratio of its path lengths in S' and S_L (read by the
             * Doppler variants only) */
            log_dl = 0.5f * tb_log(dot3(to_light, to_light) / dot3(photon, photon));
        }
        float dist2 = dot3(to_light, to_light);
        float cos_in = dot3(n_shade, to_light) / sqrtf_(dist2);
        /* a smooth triangle is lit only from in front of its own plane too: behind it the
         * tessellated surface shades itself (the terminator stays where the facets put it) */
        float cos_facet = dot3(n, to_light) / sqrtf_(dist2);
        if (cos_in > 0.0f && (!smooth || cos_facet > 0.0f)) {
            /* the slope bias: the shadow map holds the flat facets, so the facet's cosine */
            const ShadowInfo info = in->shadow_info[l];
            float visible = info.first_face < 0 && info.first_tile < 0 ? 1.0f  /* unshadowed */
                            : light_visibility(in->shadow_maps, info, in->shadow_faces, lv,
                                               light.position.xyz, e_camera, c, cos_facet, fv,
                                               n, &in->occluders);
            surface_add_light(in, &surface, &light, lf == f, cos_in / dist2, visible, log_dl);
        }
    }
    return surface_colour(in, &surface);
}

/* A plain run: every hit in one frame f, on a flat untextured triangle (no TriShading row),
 * flat-shaded or lit (Lambert) only by lights at rest in f, shadowed or not. Nearly every
 * run of the benchmark scenes is one. */
inline bool plain_run(const ShadeInputs* in, const ulong* keys, const RunColumns* cols, int f)
{
    int rows = -1;                              /* (the AND of the hits' TriShading rows: */
    for (int j = 0; j < TB_RESOLVE_RUN; ++j)    /* negative where every one is, -1) */
        rows &= keys[j] != 0 ? as_int(cols->f[FLOATS_TO(TriRecord, normal) + 3][j]) : -1;
    bool plain = f >= 0 && rows < 0;
    for (int l = 0; l < in->view->lights && plain; ++l)
        plain = (int)in->lights[l].position.w == f;
    return plain;
}

/* s3_dot on six floats (the same arithmetic) */
TB_INLINE float dot_floats(float ax, float ay, float az, float bx, float by, float bz)
{
    return ax * bx + ay * by + az * bz;
}

/* One texel's term of cube_visibility (tb_shadow.h): weight w where the first occluder of
 * texel (xi, yi) of the face at `map` lies beyond dist - bias. */
TB_INLINE float texel_visibility(__global const float* maps, size_t map, int n, int xi, int yi,
                                 float w, float dist, float bias)
{
    xi = maxi(mini(xi, n - 1), 0), yi = maxi(mini(yi, n - 1), 0);
    return dist <= maps[map + yi * n + xi] + bias ? w : 0.0f;
}

/* light_visibility (tb_shadow.h) for the lit hits (keys[j] != 0, cos_in[j] > 0) of a plain
 * run, light l at rest in the receivers' frame f: receiver events (ex, ey, ez, et) in S,
 * normals (nx, ny, nz) facing the viewer, flat facets' cosines cos_in. The plane test, the
 * static map and the exact lists' tile lookup run in loops over the lanes that LLVM
 * vectorises (on scalars, the same operations in the same order, so bit for bit the same;
 * lanes that skip a lookup read index 0 of its buffer); only the lanes whose tile lists hold
 * triangles take the photon-segment test, one by one. */
TB_WIDE inline void run_light_visibility(const ShadeInputs* in, const ShadowInfo* info_p, int l, int f,
                                 const ulong* restrict keys, const float* restrict cos_in,
                                 const float* restrict ex, const float* restrict ey,
                                 const float* restrict ez, const float* restrict et,
                                 const float* restrict nx, const float* restrict ny,
                                 const float* restrict nz, float* restrict visible)
{
    const ShadowInfo info = *info_p;
    __global const float* fv = (__global const float*)(in->frames + f);
    /* (floats, not S3: see below) */
    __global const float* lp = (__global const float*)(in->lights + l);
#define TB_FV(m, i) const float m##_##i = fv[FLOATS_TO(FrameView, m) + i]
    TB_FV(a0, 0); TB_FV(a0, 1); TB_FV(a0, 2); TB_FV(a1, 0); TB_FV(a1, 1); TB_FV(a1, 2);
    TB_FV(a2, 0); TB_FV(a2, 1); TB_FV(a2, 2); TB_FV(gbeta, 0); TB_FV(gbeta, 1); TB_FV(gbeta, 2);
    TB_FV(gbeta, 3); TB_FV(offset, 0); TB_FV(offset, 1); TB_FV(offset, 2); TB_FV(offset, 3);
#undef TB_FV
    const float xl0 = lp[FLOATS_TO(LightData, position)], xl1 = lp[FLOATS_TO(LightData, position) + 1];
    const float xl2 = lp[FLOATS_TO(LightData, position) + 2];
    const float c = in->view->c;
    float rx[18], ry[18], rz[18];               /* the faces' forward, right, up */
    __global const float* face_floats = (__global const float*)in->shadow_faces;
    for (int k = 0; k < 18; ++k)
        rx[k] = face_floats[4 * k], ry[k] = face_floats[4 * k + 1], rz[k] = face_floats[4 * k + 2];
    const int n = info.face_resolution, g = info.tiles_per_side;
    const bool use_map = info.first_face >= 0 && n > 0, use_lists = info.first_tile >= 0;
    const float p0 = info.static_plane.x, p1 = info.static_plane.y, p2 = info.static_plane.z;
    const float plane_w = info.static_plane.w, tol = 10.0f * info.lift;
    const float side_light = dot_floats(p0, p1, p2, xl0, xl1, xl2) - plane_w;
    const bool planar = info.static_planar && absf(side_light) > tol;
    float sx[TB_RESOLVE_RUN], sy[TB_RESOLVE_RUN], dist[TB_RESOLVE_RUN], t_emit[TB_RESOLVE_RUN];
    int face[TB_RESOLVE_RUN];
    bool lit[TB_RESOLVE_RUN], map_test[TB_RESOLVE_RUN];
    /* the light-frame direction and distance of each receiver, its cube face, the plane test
     * (on floats: S3 values here would leave <2 x float> pairs in the loop, which stop LLVM) */
    TB_RUN_LANES16
    for (int j = 0; j < TB_RESOLVE_RUN; ++j) {
        lit[j] = (keys[j] != 0) & (cos_in[j] > 0.0f);
        /* e_light = object_from_camera(lv, e_camera, c), lv = fv */
        float e0 = ex[j], e1 = ey[j], e2 = ez[j];
        float ct = c * et[j];
        float d0 = dot_floats(a0_0, a0_1, a0_2, e0, e1, e2);
        float d1 = dot_floats(a1_0, a1_1, a1_2, e0, e1, e2);
        float d2 = dot_floats(a2_0, a2_1, a2_2, e0, e1, e2);
        float xl = d0 - ct * gbeta_0 - offset_0, yl = d1 - ct * gbeta_1 - offset_1;
        float zl = d2 - ct * gbeta_2 - offset_2;
        float t_l = gbeta_3 * et[j] - dot_floats(gbeta_0, gbeta_1, gbeta_2, e0, e1, e2) / c - offset_3;
        float vx = xl - xl0, vy = yl - xl1, vz = zl - xl2;
        dist[j] = __builtin_sqrtf(dot_floats(vx, vy, vz, vx, vy, vz));
        t_emit[j] = t_l - dist[j] / c;
        float side = dot_floats(p0, p1, p2, xl, yl, zl) - plane_w;
        bool beside_plane = planar & ((side_light > 0.0f ? side : -side) > -tol);
        map_test[j] = lit[j] & use_map & !beside_plane;
        /* cube_coords */
        float ax = absf(vx), ay = absf(vy), az = absf(vz);
        int k = (ax >= ay && ax >= az) ? (vx > 0.0f ? 0 : 1)
              : (ay >= az ? (vy > 0.0f ? 2 : 3) : (vz > 0.0f ? 4 : 5));
        /* v against every face's rows, the face's picked by selects (vectorised, where
         * loading the face's rows would gather) */
        float fw = 0.0f, right = 0.0f, up = 0.0f;
#define TB_FACE(m)                                                                          \
        fw = k == m ? dot_floats(vx, vy, vz, rx[3 * m], ry[3 * m], rz[3 * m]) : fw;           \
        right = k == m ? dot_floats(vx, vy, vz, rx[3 * m + 1], ry[3 * m + 1], rz[3 * m + 1]) : right; \
        up = k == m ? dot_floats(vx, vy, vz, rx[3 * m + 2], ry[3 * m + 2], rz[3 * m + 2]) : up;
        TB_FACE(0) TB_FACE(1) TB_FACE(2) TB_FACE(3) TB_FACE(4) TB_FACE(5)   /* (unrolled: an
                                           * inner loop would keep LLVM off this one) */
#undef TB_FACE
        sx[j] = right / fw;
        sy[j] = up / fw;
        face[j] = k;
        visible[j] = 1.0f;
    }
    if (use_map) {                              /* cube_visibility */
        const float texel = 2.0f / n;
        __global const float* maps = in->shadow_maps;
        TB_RUN_LANES16
        for (int j = 0; j < TB_RESOLVE_RUN; ++j) {
            bool test = map_test[j];
            float ci = cos_in[j];
            float tan_in = minf(__builtin_sqrtf(maxf(1.0f - ci * ci, 0.0f)) / maxf(ci, 1e-3f), 8.0f);
            float slope = texel * (1.5f + 2.0f * tan_in) + 1e-4f;
            float bias = slope * dist[j];
            float px = (sx[j] + 1.0f) * 0.5f * n - 0.5f, py = (1.0f - sy[j]) * 0.5f * n - 0.5f;
            int x0 = test ? (int)floorf_(px) : 0, y0 = test ? (int)floorf_(py) : 0;
            float fx = px - x0, fy = py - y0;
            size_t map = (size_t)(info.first_face + (test ? face[j] : 0)) * n * n;
            float vis = 0.0f;
            vis += texel_visibility(maps, map, n, x0, y0, (1.0f - fx) * (1.0f - fy), dist[j], bias);
            vis += texel_visibility(maps, map, n, x0 + 1, y0, fx * (1.0f - fy), dist[j], bias);
            vis += texel_visibility(maps, map, n, x0, y0 + 1, (1.0f - fx) * fy, dist[j], bias);
            vis += texel_visibility(maps, map, n, x0 + 1, y0 + 1, fx * fy, dist[j], bias);
            visible[j] = test ? vis : 1.0f;
        }
    }
    if (!use_lists)
        return;
    /* the exact lists' tile (light_visibility, cube_tile) and whether it holds triangles */
    __global const int* tile_start = in->occluders.tile_start;
    int tile[TB_RESOLVE_RUN], fine[TB_RESOLVE_RUN];
    bool segment[TB_RESOLVE_RUN], any_segment = false;
    TB_RUN_LANES16
    for (int j = 0; j < TB_RESOLVE_RUN; ++j) {
        bool test = lit[j] & (visible[j] > 0.0f);
        int k = maxi(mini((int)floorf_((t_emit[j] - info.slice_start) / info.slice_length),
                          info.slices - 1), 0);
        int tx = maxi(mini((int)floorf_((sx[j] + 1.0f) * 0.5f * g), g - 1), 0);
        int ty = maxi(mini((int)floorf_((1.0f - sy[j]) * 0.5f * g), g - 1), 0);
        fine[j] = fine_cell(sx[j] + 1.0f) | (fine_cell(1.0f - sy[j]) << 8);
        int t = test ? info.first_tile + k * 6 * g * g + (face[j] * g + ty) * g + tx : 0;
        tile[j] = t;
        int begin = tile_start[t], end = tile_start[t + 1];
        segment[j] = test & (begin < end);
    }
    for (int j = 0; j < TB_RESOLVE_RUN; ++j)
        any_segment |= segment[j];
    if (!any_segment)
        return;
    const FrameView frame = in->frames[f];
    const float3 x_light3 = (float3)(xl0, xl1, xl2);
    for (int j = 0; j < TB_RESOLVE_RUN; ++j)
        if (segment[j])
            visible[j] *= segment_visibility(info, frame, x_light3,
                                             (float4)(ex[j], ey[j], ez[j], et[j]), c, frame,
                                             (float3)(nx[j], ny[j], nz[j]), &in->occluders,
                                             tile[j], fine[j], t_emit[j]);
}

/* The channels of a plain run's 16 pixels, IDs included (lanes without a hit compute values
 * that are not used, and hold the background's channels): shade_hit's arithmetic for that
 * case, in scalars (tb_scalar.h) and in loops over the pixels that LLVM vectorises (as
 * run_hit_distances), with the same operations in the same order, so bit for bit the same. */
typedef struct {
    float r[TB_RESOLVE_RUN], g[TB_RESOLVE_RUN], b[TB_RESOLVE_RUN];
    float t[TB_RESOLVE_RUN], z[TB_RESOLVE_RUN], doppler[TB_RESOLVE_RUN];
    uint id[TB_RESOLVE_RUN], obj[TB_RESOLVE_RUN];
} RunChannels;

/* The unit direction in S of pixel j of a run from `first` (shade_hit's d_camera), in
 * scalars for the plain runs' loops; a run crosses at most one row end. */
TB_INLINE S3 run_pixel_direction(S3 p00, S3 px, S3 py, int first, int W, int j)
{
    int x0 = first % W, y0 = first / W;
    int wrap = x0 + j >= W;
    float x = (float)(x0 + j - (wrap ? W : 0)), y = (float)(y0 + wrap);
    return s3_unit(s3(p00.x + x * px.x + y * py.x, p00.y + x * px.y + y * py.y,
                      p00.z + x * px.z + y * py.z));
}

/* The receiver events in S (shade_hit's e_camera, floats) of a plain run's pixels at
 * distances s: what the shadowed lights' run_light_visibility needs, computed only for
 * them. */
TB_WIDE inline void run_receiver_events(__constant const View* view, const float* restrict s, int first,
                                int W, float* restrict ex, float* restrict ey,
                                float* restrict ez, float* restrict et)
{
    __constant const float* vw = (__constant const float*)view;
    const S3 p00 = FIELD3(vw, View, p00), px = FIELD3(vw, View, px), py = FIELD3(vw, View, py);
    const S3 x_camera = FIELD3(vw, View, x_from);
    const float t_camera = view->x_from.w, c = view->c;
    TB_RUN_LANES16
    for (int j = 0; j < TB_RESOLVE_RUN; ++j) {
        S3 d_camera = run_pixel_direction(p00, px, py, first, W, j);
        ex[j] = x_camera.x + s[j] * d_camera.x, ey[j] = x_camera.y + s[j] * d_camera.y;
        ez[j] = x_camera.z + s[j] * d_camera.z, et[j] = t_camera - s[j] / c;
    }
}

TB_WIDE inline void shade_plain_run(const ShadeInputs* in, const ulong* keys,
                            const RunColumns* restrict cols, const real* restrict s_run,
                            int first, int W, int f, RunChannels* restrict out)
{
    __constant const View* view = in->view;
    __constant const float* vw = (__constant const float*)view;
    __global const float* fv = (__global const float*)(in->frames + f);
    const S3 p00 = FIELD3(vw, View, p00), px = FIELD3(vw, View, px), py = FIELD3(vw, View, py);
    const S3 a0 = FIELD3(fv, FrameView, a0), a1 = FIELD3(fv, FrameView, a1);
    const S3 a2 = FIELD3(fv, FrameView, a2), gbeta = FIELD3(fv, FrameView, gbeta);
    const S3 x_from = FIELD3(fv, FrameView, x_from);
    const real t_from = (real)view->x_from.w + (real)view->x_from_lo.w, c = (real)view->c;
    const int lambert = view->shading != 0;
    float xo[TB_RESOLVE_RUN], yo[TB_RESOLVE_RUN], zo[TB_RESOLVE_RUN];      /* x_object */
    float nx[TB_RESOLVE_RUN], ny[TB_RESOLVE_RUN], nz[TB_RESOLVE_RUN];      /* n, facing */
    float ir[TB_RESOLVE_RUN], ig[TB_RESOLVE_RUN], ib[TB_RESOLVE_RUN];      /* irradiance */
    float s_float[TB_RESOLVE_RUN];
    int hits[TB_RESOLVE_RUN];
    /* the double arithmetic in a loop of its own: the float loop below then runs 8 lanes
     * wide (AVX2) or 16 (AVX-512), not the 4 or 8 that a loop with doubles gets */
    TB_RUN_LANES
    for (int j = 0; j < TB_RESOLVE_RUN; ++j) {
        hits[j] = keys[j] != 0;
        out->t[j] = hits[j] ? (float)(t_from - s_run[j] / c) : -INFINITY;
        s_float[j] = (float)s_run[j];
    }
    TB_RUN_LANES16
    for (int j = 0; j < TB_RESOLVE_RUN; ++j) {
        float s = s_float[j];
        bool hit = hits[j];
        out->z[j] = hit ? s : INFINITY;
        S3 d_camera = run_pixel_direction(p00, px, py, first, W, j);
        S3 dir = s3_ray_direction(a0, a1, a2, gbeta, d_camera);
        out->doppler[j] = hit ? 1.0f / __builtin_sqrtf(s3_dot(dir, dir)) : 0.0f;
        xo[j] = x_from.x + s * dir.x, yo[j] = x_from.y + s * dir.y, zo[j] = x_from.z + s * dir.z;
        S3 n = s3(cols->f[FLOATS_TO(TriRecord, normal)][j],
                  cols->f[FLOATS_TO(TriRecord, normal) + 1][j],
                  cols->f[FLOATS_TO(TriRecord, normal) + 2][j]);
        bool flip = s3_dot(n, dir) > 0.0f;
        nx[j] = flip ? -n.x : n.x, ny[j] = flip ? -n.y : n.y, nz[j] = flip ? -n.z : n.z;
        ir[j] = ig[j] = ib[j] = 0.0f;
    }
    float ex[TB_RESOLVE_RUN], ey[TB_RESOLVE_RUN], ez[TB_RESOLVE_RUN], et[TB_RESOLVE_RUN];
    bool events = false;                        /* ex..et computed (the first shadowed light) */
    for (int l = 0; l < view->lights && lambert; ++l) {
        __global const float* light = (__global const float*)(in->lights + l);
        const S3 position = FIELD3(light, LightData, position);
        const S3 intensity = FIELD3(light, LightData, intensity);
        float cos_run[TB_RESOLVE_RUN], k_run[TB_RESOLVE_RUN], visible[TB_RESOLVE_RUN];
        TB_RUN_LANES16
        for (int j = 0; j < TB_RESOLVE_RUN; ++j) {
            S3 to_light = s3_sub(position, s3(xo[j], yo[j], zo[j]));
            float dist2 = s3_dot(to_light, to_light);
            cos_run[j] = s3_dot(s3(nx[j], ny[j], nz[j]), to_light) / __builtin_sqrtf(dist2);
            k_run[j] = cos_run[j] / dist2;
            visible[j] = 1.0f;                  /* (unshadowed) */
        }
        const ShadowInfo info = in->shadow_info[l];
        if (info.first_face >= 0 || info.first_tile >= 0) {
            if (!events)
                run_receiver_events(view, s_float, first, W, ex, ey, ez, et);
            events = true;
            run_light_visibility(in, &info, l, f, keys, cos_run, ex, ey, ez, et, nx, ny, nz,
                                 visible);
        }
        TB_RUN_LANES16
        for (int j = 0; j < TB_RESOLVE_RUN; ++j) {
            bool lit = cos_run[j] > 0.0f;
            float k = k_run[j];
            ir[j] = lit ? ir[j] + intensity.x * k * visible[j] : ir[j];
            ig[j] = lit ? ig[j] + intensity.y * k * visible[j] : ig[j];
            ib[j] = lit ? ib[j] + intensity.z * k * visible[j] : ib[j];
        }
    }
    float ambient = view->ambient;
    const float background_r = view->background.x, background_g = view->background.y;
    const float background_b = view->background.z;
    /* the lanes' albedos gathered in a loop of their own, so that the colours' loop
     * vectorises (with the gathers in it, it ran one lane at a time) */
    float albedo_r[TB_RESOLVE_RUN], albedo_g[TB_RESOLVE_RUN], albedo_b[TB_RESOLVE_RUN];
    TB_RUN_LANES16
    for (int j = 0; j < TB_RESOLVE_RUN; ++j) {
        bool hit = hits[j];
        uint obj = as_uint(cols->f[FLOATS_TO(TriRecord, v1) + 3][j]);
        out->obj[j] = hit ? obj : 0xffffffffu;
        out->id[j] = hit ? as_uint(cols->f[FLOATS_TO(TriRecord, v2) + 3][j]) : 0xffffffffu;
        __global const float* albedo = (__global const float*)(in->color + obj);
        albedo_r[j] = albedo[0], albedo_g[j] = albedo[1], albedo_b[j] = albedo[2];
    }
    TB_RUN_LANES16
    for (int j = 0; j < TB_RESOLVE_RUN; ++j) {
        bool hit = hits[j];
        float r = lambert ? albedo_r[j] * (ambient + ir[j]) : albedo_r[j];
        float g = lambert ? albedo_g[j] * (ambient + ig[j]) : albedo_g[j];
        float b = lambert ? albedo_b[j] * (ambient + ib[j]) : albedo_b[j];
        out->r[j] = hit ? r : background_r;
        out->g[j] = hit ? g : background_g;
        out->b[j] = hit ? b : background_b;
    }
}

/* vstore3 without PoCL's library call */
inline void store_rgb(float3 c, int pix, __global float* rgb)
{
    rgb[3 * pix] = c.x;
    rgb[3 * pix + 1] = c.y;
    rgb[3 * pix + 2] = c.z;
}

/* Channels of pixel pix: its colour, T, Z and D, and the IDs of the surface seen (`rec`;
 * none: background IDs). */
inline void store_pixel(int pix, float3 colour, float t, float z, float doppler, bool surface,
                        const TriRecord* rec, __global float* rgb, __global float* t_out,
                        __global float* z_out, __global uint* id_out, __global uint* obj_out,
                        __global float* d_out)
{
    store_rgb(colour, pix, rgb);
    t_out[pix] = t;
    z_out[pix] = z;
    d_out[pix] = doppler;
    id_out[pix] = surface ? as_uint(rec->v2.w) : 0xffffffffu;
    obj_out[pix] = surface ? as_uint(rec->v1.w) : 0xffffffffu;
}

/* Channels of background pixel pix. */
inline void store_background(__constant const View* view, int pix, __global float* rgb,
                             __global float* t_out, __global float* z_out, __global uint* id_out,
                             __global uint* obj_out, __global float* d_out)
{
    store_pixel(pix, view->background.xyz, -INFINITY, INFINITY, 0.0f, false, 0, rgb, t_out,
                z_out, id_out, obj_out, d_out);
}

/* The background's RGB as a run's first 16 floats hold it: r, g, b, r, g, ..., r */
inline float16 background_rgb16(__constant const View* view)
{
    float r = view->background.x, g = view->background.y, b = view->background.z;
    return (float16)(r, g, b, r, g, b, r, g, b, r, g, b, r, g, b, r);
}

/* The same for a whole run of TB_RESOLVE_RUN pixels from `first` (a multiple of 16: every
 * plane starts 64-byte aligned, resolve.py), in float16 stores. Plain stores, not streaming
 * ones: the host block is recycled and stays in the cache (on the AMD VM, streaming stores
 * of a 512x512 frame's planes took 1.7x as long, and resolve 20-25% longer). */
inline void store_background_run(__constant const View* view, int first, __global float* rgb,
                                 __global float* t_out, __global float* z_out,
                                 __global uint* id_out, __global uint* obj_out,
                                 __global float* d_out)
{
    __global float16* rgb16 = (__global float16*)(rgb + 3 * first);
    const float16 rgb0 = background_rgb16(view);
    const float16 rgb1 = TB_RGB_LINE2(rgb0), rgb2 = TB_RGB_LINE3(rgb0);   /* (tb_preview.h) */
    __global uint16* t16 = (__global uint16*)(t_out + first);
    __global uint16* z16 = (__global uint16*)(z_out + first);
    __global uint16* d16 = (__global uint16*)(d_out + first);
    __global uint16* id16 = (__global uint16*)(id_out + first);
    __global uint16* obj16 = (__global uint16*)(obj_out + first);
    const uint16 t_bg = (uint16)(0xff800000u), z_bg = (uint16)(0x7f800000u);
    const uint16 none = (uint16)(0xffffffffu);
    /* The recycled block mostly holds this run's background already (the frame before last
     * wrote it): compared bit for bit first, and stored only where it differs, so that the
     * run's lines stay clean (a store takes the line and writes it back) */
    uint16 diff = (as_uint16(*rgb16) ^ as_uint16(rgb0)) | (as_uint16(*(rgb16 + 1)) ^ as_uint16(rgb1))
                  | (as_uint16(*(rgb16 + 2)) ^ as_uint16(rgb2)) | (*t16 ^ t_bg) | (*z16 ^ z_bg)
                  | *d16 | (*id16 ^ none) | (*obj16 ^ none);
    ulong8 diff64 = as_ulong8(diff);
    ulong4 diff32 = diff64.lo | diff64.hi;
    ulong2 diff16 = diff32.lo | diff32.hi;
    if ((diff16.x | diff16.y) == 0)
        return;
    *(rgb16) = rgb0;
    *(rgb16 + 1) = rgb1;
    *(rgb16 + 2) = rgb2;
    *t16 = t_bg;
    *z16 = z_bg;
    *d16 = (uint16)(0u);
    *id16 = none;
    *obj16 = none;
}

/* Whether the host's numeric-range checks (tbuffer/checks.py check_frame_range) must look
 * at a surface pixel: T or Z not finite, or Z below range_z (twice the last frame's Z
 * bound, renderer.py); NaN fails every comparison. */
inline bool range_suspect(float t, float z, float range_z)
{
    return !(z >= range_z && z <= FLT_MAX && t >= -FLT_MAX && t <= FLT_MAX);
}

/* A plain run's channels (shade_plain_run: its background pixels' too) stored; returns
 * whether a surface pixel is range_suspect. A whole run in one loop of plain copies, which
 * LLVM vectorises (the stores of store_pixel and store_background, one pixel at a time
 * and branching on each key, were ~5% of the teapot's resolve). */
TB_WIDE inline bool store_plain_run(__constant const View* view, const ulong* restrict keys,
                            const TriRecord* restrict staged, const RunChannels* restrict run,
                            int first, int count, float range_z,
                            __global float* restrict rgb, __global float* restrict t_out,
                            __global float* restrict z_out, __global uint* restrict id_out,
                            __global uint* restrict obj_out, __global float* restrict d_out)
{
    bool suspect = false;
    if (count < TB_RESOLVE_RUN) {                /* (the image's last run) */
        for (int j = 0; j < count; ++j) {
            int pix = first + j;
            if (keys[j] == 0) {
                store_background(view, pix, rgb, t_out, z_out, id_out, obj_out, d_out);
                continue;
            }
            store_pixel(pix, (float3)(run->r[j], run->g[j], run->b[j]), run->t[j], run->z[j],
                        run->doppler[j], true, &staged[j], rgb, t_out, z_out, id_out, obj_out,
                        d_out);
            suspect |= range_suspect(run->t[j], run->z[j], range_z);
        }
        return suspect;
    }
    TB_RUN_LANES16
    for (int j = 0; j < TB_RESOLVE_RUN; ++j) {
        int pix = first + j;
        rgb[3 * pix] = run->r[j];
        rgb[3 * pix + 1] = run->g[j];
        rgb[3 * pix + 2] = run->b[j];
        t_out[pix] = run->t[j];
        z_out[pix] = run->z[j];
        d_out[pix] = run->doppler[j];
        id_out[pix] = run->id[j];
        obj_out[pix] = run->obj[j];
        suspect |= (keys[j] != 0) & range_suspect(run->t[j], run->z[j], range_z);
    }
    return suspect;
}

/* One work-item resolves a run of TB_RESOLVE_RUN consecutive pixels: most runs are all
 * background (at 1080p and a million triangles, 94% of the pixels), compared with the
 * recycled block and written where they differ, in a few vector stores; in the others each
 * pixel is shaded in turn (a plain run's 16 together). range_out: per run, 1 where a
 * surface pixel is range_suspect (background pixels never are: T -inf, Z +inf, no object),
 * so that the host scans the channels only then. preview_out: where preview_range.x is 1,
 * the run's 8-bit preview (tb_preview.h), from its RGB just stored.
 * vec_type_hint(float16): a work-item already works 16 pixels wide, in loops that the
 * compiler vectorises. Without it Intel's CPU runtime also vectorises across 16
 * work-items, which keeps each private run array as 16 x 16 values in memory (60 KB
 * private, 228 gathers, 150 scatters): teapot 512x512's resolve took ~15x PoCL's time.
 * PoCL only reports the attribute (the same machine code). */
__attribute__((vec_type_hint(float16)))
__kernel void resolve_shade(__global ulong* tbuffer, __constant const View* view,
                            __global const FrameView* frames, __global const LightData* lights,
                            __global const TriRecord* records,
                            __global const TriShading* shading, __global const float4* color,
                            __global const TextureInfo* texture_info,
                            __global const float4* texels, __global const float* shadow_maps,
                            __global const ShadowInfo* shadow_info,
                            __global const float4* shadow_faces,
                            __constant const DopplerView* dv, __global const float4* table1d,
                            __global const float4* table2d, __global const int* material_index,
                            __global const ulong* fragments, __global const float* opacity,
                            __global const int* shadow_tile_start,
                            __global const int2* shadow_tile_tris,
                            __global float* rgb, __global float* t_out, __global float* z_out,
                            __global uint* id_out, __global uint* obj_out, __global float* d_out,
                            float range_z, __global uchar* range_out,
                            __global const uint* preview_table, int4 preview_range,
                            __global uchar* preview_out)
{
    int W = view->width, n = W * view->height;
    int first = get_global_id(0) * TB_RESOLVE_RUN;
    if (first >= n)
        return;
    int count = mini(TB_RESOLVE_RUN, n - first);
#if TB_RESOLVE_AHEAD
    /* The output planes' lines of the run TB_RESOLVE_AHEAD runs on, asked for now: a
     * background run reads its lines (the compare with the recycled block), others write
     * them, and the frame before last's block is mostly out of the cache */
    if (first + (TB_RESOLVE_AHEAD + 1) * TB_RESOLVE_RUN <= n) {
        int ahead = first + TB_RESOLVE_AHEAD * TB_RESOLVE_RUN;
        for (int k = 0; k < 3; ++k)
            __builtin_prefetch(rgb + 3 * ahead + 16 * k);
        __builtin_prefetch(t_out + ahead);
        __builtin_prefetch(z_out + ahead);
        __builtin_prefetch(id_out + ahead);
        __builtin_prefetch(obj_out + ahead);
        __builtin_prefetch(d_out + ahead);
    }
#endif
    ulong keys[TB_RESOLVE_RUN], any = 0;
    __global uchar* mark = TB_RUN_MARKS(tbuffer, n) + get_global_id(0);
    bool marked = *mark != 0;
    if (!marked)                                 /* (every key 0: none read) */
        for (int j = 0; j < TB_RESOLVE_RUN; ++j)
            keys[j] = 0;
    else if (count == TB_RESOLVE_RUN)            /* (a plain vector load, not a masked one) */
        for (int j = 0; j < TB_RESOLVE_RUN; ++j)
            keys[j] = tbuffer[first + j];
    else
        for (int j = 0; j < TB_RESOLVE_RUN; ++j)  /* (past the last pixel: 0) */
            keys[j] = j < count ? tbuffer[first + j] : 0;
    for (int j = 0; j < TB_RESOLVE_RUN; ++j)
        any |= keys[j];
#if !TB_FRAGMENTS
    if (any == 0) {                              /* background: no shading inputs needed */
        range_out[get_global_id(0)] = 0;
        if (marked)
            *mark = 0;
        if (count == TB_RESOLVE_RUN) {
            store_background_run(view, first, rgb, t_out, z_out, id_out, obj_out, d_out);
            store_preview_background_run(background_rgb16(view), first, preview_table,
                                         preview_range, preview_out);
        } else {
            for (int j = 0; j < count; ++j)
                store_background(view, first + j, rgb, t_out, z_out, id_out, obj_out, d_out);
            store_preview_run(rgb, first, count, preview_table, preview_range, preview_out);
        }
        return;
    }
#endif
    /* The last reader of the Time-Buffer leaves it cleared for the next frame (host:
     * RasterStage.clear), which saves clearing the whole buffer: background runs are 0. */
    if (any != 0)
        for (int j = 0; j < count; ++j)
            tbuffer[first + j] = 0;
    if (marked)
        *mark = 0;
    /* The run's triangle records first: at a million triangles each shaded pixel's record
     * is a cache miss, and loads in a loop of their own overlap (the shading in between
     * would keep them one at a time). */
    RecordLine lines[TB_RESOLVE_RUN];           /* (no hit: triangle 0, never used) */
    for (int j = 0; j < TB_RESOLVE_RUN; ++j) {
        const TriRecord r = records[(uint)(keys[j] & 0xffffffffUL)];
        lines[j].v = (float16)(r.v0, r.v1, r.v2, r.normal);
    }
    const TriRecord* staged = &lines[0].r;
    /* ... and the next run's records are fetched into the cache while this run is shaded
     * (PoCL runs the next work-item's run right after this one) */
    if (first + 2 * TB_RESOLVE_RUN <= n)
        for (int j = 0; j < TB_RESOLVE_RUN; ++j)
            __builtin_prefetch(records + (uint)(tbuffer[first + TB_RESOLVE_RUN + j] & 0xffffffffUL));
    ShadeInputs in = {view, frames, lights, records, shading, color, texture_info, texels,
                      shadow_maps, shadow_info, shadow_faces, dv, table1d, table2d, material_index,
                      {frames, records, opacity, shadow_tile_start, shadow_tile_tris}};
    const PreciseView pv = precise_view(view);
    PreciseFrame pf;
    int pf_frame = -1;
    /* The run's hit distances together when its hits are all in one frame (nearly always) */
    real s_run[TB_RESOLVE_RUN];
    RunColumns cols;
    run_columns(&lines[0].v, &cols);
    /* run_frame: the hits' frame, -2: no hit, -1: several frames (the least and largest
     * frame of the hits, in a loop without branches: keys past `count` are 0) */
    int frame_lo = INT_MAX, frame_hi = -1;
    for (int j = 0; j < TB_RESOLVE_RUN; ++j) {
        int f = as_int(cols.f[FLOATS_TO(TriRecord, v0) + 3][j]);
        frame_lo = keys[j] != 0 ? mini(frame_lo, f) : frame_lo;
        frame_hi = keys[j] != 0 ? maxi(frame_hi, f) : frame_hi;
    }
    int run_frame = frame_hi < 0 ? -2 : frame_lo == frame_hi ? frame_lo : -1;
    if (run_frame >= 0) {
        pf = precise_frame(frames[run_frame]), pf_frame = run_frame;
        run_hit_distances(&pv, &pf, &cols, first, W, s_run);
    }
#if !TB_DOPPLER && !TB_FRAGMENTS && !TB_NO_PLAIN_RUNS
    if (plain_run(&in, keys, &cols, run_frame)) {
        RunChannels run;
        shade_plain_run(&in, keys, &cols, s_run, first, W, run_frame, &run);
        range_out[get_global_id(0)] = store_plain_run(view, keys, staged, &run, first, count,
                                                      range_z, rgb, t_out, z_out, id_out,
                                                      obj_out, d_out);
        store_preview_run(rgb, first, count, preview_table, preview_range, preview_out);
        return;
    }
#endif
    bool suspect = false;
    for (int j = 0; j < count; ++j) {
        int pix = first + j;
        ulong key = keys[j];
#if !TB_FRAGMENTS
        if (key == 0) {
            store_background(view, pix, rgb, t_out, z_out, id_out, obj_out, d_out);
            continue;
        }
#endif
        int x = pix % W, y = pix / W;
        HitChannels hit = {-INFINITY, INFINITY, 0.0f};
        TriRecord nearest;                       /* record of the nearest surface */
        bool any_surface = key != 0;
        float3 colour = view->background.xyz;
        if (any_surface) {
            nearest = staged[j];
            real s = run_frame >= 0 ? s_run[j]
                                    : hit_distance(&in, &pv, &nearest, x, y, &pf, &pf_frame);
            colour = shade_hit(&in, nearest, x, y, s, &hit);
        }
#if TB_FRAGMENTS
        /* Translucent fragments, nearest first: front-to-back "over" onto the opaque colour. */
        float3 sum = (float3)(0.0f);
        float passed = 1.0f;
        for (int k = 0; k < TB_FRAGMENTS; ++k) {
            ulong fkey = fragments[(size_t)pix * TB_FRAGMENTS + k];
            if (fkey == 0)
                break;
            const TriRecord rec = records[(uint)(fkey & 0xffffffffUL)];
            HitChannels fragment_hit;
            float3 c = shade_hit(&in, rec, x, y, hit_distance(&in, &pv, &rec, x, y, &pf, &pf_frame),
                                 &fragment_hit);
            float alpha = opacity[as_uint(rec.v1.w)];
            sum += passed * alpha * c;
            passed *= 1.0f - alpha;
            if (k == 0) {
                hit = fragment_hit;
                nearest = rec;
                any_surface = true;
            }
        }
        colour = sum + passed * colour;
#endif
        store_pixel(pix, colour, hit.t, hit.z, hit.doppler, any_surface, &nearest, rgb, t_out,
                    z_out, id_out, obj_out, d_out);
        suspect |= any_surface && range_suspect(hit.t, hit.z, range_z);
    }
    range_out[get_global_id(0)] = suspect;
    store_preview_run(rgb, first, count, preview_table, preview_range, preview_out);
}
