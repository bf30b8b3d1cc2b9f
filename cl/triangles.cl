/* Stage 2b: per-vertex and per-triangle setup (host: tbuffer/pipeline/triangles.py).
 *
 * A work-item takes a visible cluster (cl/clusters.cl) and first transforms the cluster's
 * own vertices (the paper's per-vertex transform; a cluster's triangles index a list of the
 * vertices they use, tbuffer/pipeline/clusters.py cluster_vertices), in its private memory.
 * Then the triangles whose conservative box holds a pixel centre become candidates: the box
 * of the pixel centres a triangle's curved screen image may cover comes from its vertices'
 * S directions and a bound on the curvature of the edges' images, and most triangles at a
 * million have none.
 * The candidates go to the cluster's slots of the pass's list (CLUSTER slots per cluster,
 * their number in cluster_candidates), which binning reads, and are set up, in their own
 * rest frame S', relative to the imaging event x'_from:
 *  - the three edge functions and the hit-distance denominator as `a x + b y + c + e r`
 *    in the pixel (x, y) (docs/ARCHITECTURE.md, One frame); back faces of closed surfaces
 *    are dropped here;
 *  - for a triangle with one to FEW_SAMPLES pixel centres in its box (nearly every
 *    candidate at a million triangles and 1080p, most of the teapot's at 512x512), their
 *    Time-Buffer keys, stored here (atom_max): it skips binning and raster.
 * Every step takes LANES = 16 vertices or triangles at a time, one per lane of float16 (PoCL does not
 * vectorise this kernel across work-items by itself: docs/ARCHITECTURE.md, PoCL notes).
 * Every triangle runs every test, without early exits; the stores, lane by lane, come last.
 */
#pragma OPENCL FP_CONTRACT OFF   /* the one-pixel keys must be raster.cl's, bit for bit */
#pragma OPENCL EXTENSION cl_khr_int64_base_atomics : enable
#pragma OPENCL EXTENSION cl_khr_int64_extended_atomics : enable
#include "tb_types.h"
#include "tb_lanes.h"
#include "tb_keys.h"

#ifndef TILE_H
#error "TILE_H: the host passes the tile height (-DTILE_H, tbuffer/pipeline/frame_setup.py)"
#endif
#define PIXEL_EPS 0.01f      /* pixels of margin around a triangle's conservative box */
#define MISS_EPS 0.002f      /* pixels of margin of select_lanes' single-sample miss test */
#ifndef FEW_SAMPLES         /* the most pixel samples of a box whose keys the setup stores (1:
                              * one-sample boxes only; the tests compare the images) */
#if defined(__AVX512F__) && !TB_PORTABLE
#define FEW_SAMPLES 32       /* (16 lanes at a time there, FEW_LANES: the teapot's frame 0.93x
                              * of 16's, binning and raster's work a third; 24: 0.97x of 32's) */
#else
#define FEW_SAMPLES 16       /* (on AVX2 32 cost the setup as much as it saved) */
#endif
#endif
#if FEW_SAMPLES > 32
#error "FEW_SAMPLES: a box's covered samples are the bits of an int"
#endif
#ifndef TB_CELL_TEST
#define TB_CELL_TEST 1       /* 0: no cell_test (the tests compare the candidates) */
#endif

/* A cluster's candidates, member by member in blocks of LANES (the setup reads whole
 * lanes: a vector load each), room for a whole cluster; face: the three indices into the
 * cluster's vertices (cluster_vertices in tbuffer/pipeline/clusters.py). */
#define KEPT_BLOCKS (CLUSTER / LANES)
typedef struct {
    IntLanes tri[KEPT_BLOCKS], face[KEPT_BLOCKS];
    FloatLanes x_lo[KEPT_BLOCKS], x_hi[KEPT_BLOCKS], y_lo[KEPT_BLOCKS], y_hi[KEPT_BLOCKS];
} Kept;

/* A cluster's vertices (at most 3 CLUSTER), in blocks of LANES: in its rest frame S' (x, y,
 * z) and where the camera sees them (x_pixel, y_pixel as pairs: pair_lanes, and c:
 * transform_vertices). */
#define VERTEX_BLOCKS (3 * CLUSTER / LANES)
typedef struct {
    float16 xy[2 * VERTEX_BLOCKS];           /* x, y as pairs (pair_lanes) */
    FloatLanes z[VERTEX_BLOCKS];
    float16 pixel[2 * VERTEX_BLOCKS];
    FloatLanes c[VERTEX_BLOCKS];
    float c_min;                             /* the least c of the cluster's vertices */
    float x_min, x_max, y_min, y_max;        /* the box of their x_pixel, y_pixel */
} ClusterVertices;

/* cross(w_a, w_b), the normal of the plane through x'_from and an edge, computed as
 * cross(w_lo, v_hi - v_lo): far from x'_from the w are long and nearly parallel, and their
 * cross product loses most of its digits, the short edge v_hi - v_lo does not. lo/hi order
 * the ends by position, so the two triangles on an edge compute the same vector and their
 * edge functions are exact negatives (no cracks). */
inline V3 edge_normal(V3 wa, V3 wb, V3 va, V3 vb)
{
    int16 swap = (va.x > vb.x) | ((va.x == vb.x) & ((va.y > vb.y) | ((va.y == vb.y) & (va.z > vb.z))));
    V3 n = v3_cross(v3_select(swap, wb, wa), v3_select(swap, v3_sub(va, vb), v3_sub(vb, va)));
    return v3_select(swap, v3_neg(n), n);
}

/* a x + b y + c + e r in the pixel (x, y), r = |p(x, y)|, of 16 triangles */
typedef struct {
    float16 a, b, c, e;
} PixelForms;

/* The box samples' lanes (setup_candidates): all 16 where the device has AVX-512 (a
 * comparison's mask is a k register there), else halves of 8 (on AVX2 a 16-lane
 * comparison's mask goes through bytes, an 8-lane one stays a register, as in raster.cl's
 * triangle_hits). The same arithmetic in every lane either way. */
#if defined(__AVX512F__) && !TB_PORTABLE
#define FEW_LANES 16
typedef float16 FewFloat;
typedef int16 FewInt;
#define FEW_PART(v, h) (v)                       /* the part of a 16-lane value: all of it */
#define FEW_SET(dst, h, value) ((dst) = (value))
#define as_few_int as_int16
#else
#define FEW_LANES 8
typedef float8 FewFloat;
typedef int8 FewInt;
#define FEW_PART(v, h) ((h) ? (v).hi : (v).lo)
#define FEW_SET(dst, h, value) ((h) ? ((dst).hi = (value)) : ((dst).lo = (value)))
#define as_few_int as_int8
#endif
#define FEW_PARTS (LANES / FEW_LANES)

/* The same forms of FEW_LANES of the triangles (part h of PixelForms' lanes) */
typedef struct {
    FewFloat a, b, c, e;
} FewForms;

inline FewForms forms_part(const PixelForms* f, int h)
{
    FewForms part = {FEW_PART(f->a, h), FEW_PART(f->b, h), FEW_PART(f->c, h), FEW_PART(f->e, h)};
    return part;
}

/* a x + b y + c + e r at one pixel per lane, in raster.cl's order of operations (form8) */
inline FewFloat form_at(const FewForms* f, FewFloat x, FewFloat y, FewFloat r)
{
    return f->a * x + (f->b * y + f->c) + f->e * r;
}

/* The S' frames of 16 triangles (the FrameView members the setup reads). */
typedef struct {
    V3 x_from, a0, a1, a2, gbeta;
    float16 gamma, speed;     /* gbeta.w, bhat.w (< 0: frame left out) */
} FrameLanes;

/* The frames of 16 triangles (frame_fields). */
inline FrameLanes frame_lanes(__global const FrameView* frames, IntLanes frame, int uniform)
{
    FloatLanes fr[17];
    const int at[17] = {FLOATS_TO(FrameView, x_from), FLOATS_TO(FrameView, x_from) + 1,
                        FLOATS_TO(FrameView, x_from) + 2, FLOATS_TO(FrameView, a0),
                        FLOATS_TO(FrameView, a0) + 1, FLOATS_TO(FrameView, a0) + 2,
                        FLOATS_TO(FrameView, a1), FLOATS_TO(FrameView, a1) + 1,
                        FLOATS_TO(FrameView, a1) + 2, FLOATS_TO(FrameView, a2),
                        FLOATS_TO(FrameView, a2) + 1, FLOATS_TO(FrameView, a2) + 2,
                        FLOATS_TO(FrameView, gbeta), FLOATS_TO(FrameView, gbeta) + 1,
                        FLOATS_TO(FrameView, gbeta) + 2, FLOATS_TO(FrameView, gbeta) + 3,
                        FLOATS_TO(FrameView, bhat) + 3};
    frame_fields(frames, frame, uniform, at, 17, fr);
    FrameLanes fl = {v3(fr[0].v, fr[1].v, fr[2].v), v3(fr[3].v, fr[4].v, fr[5].v),
                     v3(fr[6].v, fr[7].v, fr[8].v), v3(fr[9].v, fr[10].v, fr[11].v),
                     v3(fr[12].v, fr[13].v, fr[14].v), fr[15].v, fr[16].v};
    return fl;
}

/* Coefficients of M.(A p) + e r with p = p00 + x px + y py, times sign (+-1). */
inline PixelForms pixel_forms(__constant const View* view, const FrameLanes* fv, V3 m,
                              float16 sign)
{
    V3 am = v3(v3_dot(fv->a0, m), v3_dot(fv->a1, m), v3_dot(fv->a2, m));    /* A m */
    PixelForms f = {sign * v3_dot(v3_splat(view->px.xyz), am), sign * v3_dot(v3_splat(view->py.xyz), am),
                    sign * v3_dot(v3_splat(view->p00.xyz), am), sign * v3_dot(fv->gbeta, m)};
    return f;
}

/* p[3 i], p[3 i + 1] (and p[3 i + 2] with `third`) lane j: vertex i's pair in `pairs`
 * (pair_lanes) (and its value in `third`), of the triangle whose face (three 8-bit indices
 * into the cluster's vertices) is face.s[j], by gathers (tb_lanes.h): the vertices' images
 * (ClusterVertices pixel, c) or their rest-frame positions (xy, z). */
inline void gather_corners(IntLanes face, const float16* pairs, const FloatLanes* third,
                           FloatLanes* p)
{
    for (int i = 0; i < 3; ++i) {
        int16 at = (face.v >> (8 * i)) & 0xff;
        gather_pairs((const float*)pairs, at, &p[3 * i].v, &p[3 * i + 1].v);
        if (third)                              /* (a constant at every call) */
            p[3 * i + 2].v = gather16((const float*)third, at);
    }
}

/* Pixels per unit of the image plane along x and y (the projection of transform_vertices),
 * and the smaller and larger of the two (square pixels: nearly alike; the smaller converts
 * distances back to the image plane, the larger margins out). */
inline void image_scale(__constant const View* view, float* to_x, float* to_y)
{
    *to_x = 0.5f * (float)view->width / view->tan_half_fov_x;
    *to_y = 0.5f * (float)view->height / view->tan_half_fov_y;
}
inline void image_scale_range(__constant const View* view, float* lo, float* hi)
{
    float to_x, to_y;
    image_scale(view, &to_x, &to_y);
    *lo = minf(to_x, to_y), *hi = maxf(to_x, to_y);
}

/* How far (an angle, radians) an edge's curved image may stray from the geodesic between
 * its ends' images: kappa l^2 / 4 for an edge of angle^2 l2 (kappa = beta gamma, the
 * curvature bound of select_lanes), plus `rounding` and 2e-6 gamma^2 for the float
 * directions' rounding. select_lanes' box, its miss test and cell_reach take it alike. */
#define EDGE_BOW(kappa, l2, gamma, rounding) \
    (0.25f * (kappa) * (l2) * 1.0001f + (rounding) + 2e-6f * (gamma) * (gamma))

/* The paper's per-vertex transform, once per vertex of a visible cluster (first .. first +
 * count - 1 of `points`, first a multiple of LANES): where the camera sees it. Its position relative to the imaging
 * event in its rest frame S' is w = v - x'_from; its S direction d is the inverse
 * aberration of w's direction (camera_ray_lanes: TB_CAMERA_RAY, tb_formulas.h), projected
 * onto the image plane: (sx, sy) = (d.right, d.up) / |d.fwd|, c = d.fwd (< 0: behind the
 * camera, projected onto the plane behind it), and (sx, sy) in pixels (x_pixel, y_pixel: the
 * pixel index whose sample it is, fractional). The triangles' boxes come from these. */
inline void transform_vertices(int first, int count, int frame, __global const float4* points,
                               __constant const View* view, __global const FrameView* frames,
                               ClusterVertices* cv)
{
    const int at[10] = {FLOATS_TO(FrameView, x_from), FLOATS_TO(FrameView, x_from) + 1,
                        FLOATS_TO(FrameView, x_from) + 2, FLOATS_TO(FrameView, bhat),
                        FLOATS_TO(FrameView, bhat) + 1, FLOATS_TO(FrameView, bhat) + 2,
                        FLOATS_TO(FrameView, gbeta), FLOATS_TO(FrameView, gbeta) + 1,
                        FLOATS_TO(FrameView, gbeta) + 2, FLOATS_TO(FrameView, gbeta) + 3};
    V3 forward = v3_splat(view->forward.xyz), right = v3_splat(view->right.xyz);
    V3 up = v3_splat(view->up.xyz);
    /* pixel indices: x = (sx / tan_x + 1) W / 2 - sample.x, y = (1 - sy / tan_y) H / 2 -
     * sample.y (samples at index + view->sample, the pixel centres unless a render.spp pass
     * shifts them) */
    float to_x, to_y;
    image_scale(view, &to_x, &to_y);
    float x_centre = 0.5f * (float)view->width - view->sample.x;
    float y_centre = 0.5f * (float)view->height - view->sample.y;
    float16 c_min = (float16)(INFINITY), x_min = c_min, y_min = c_min, x_max = -c_min, y_max = -c_min;
    int16 lane = LANE_INDEX;
    FloatLanes fr[10];
    IntLanes vertex_frame = {(int16)(frame)};
    if (frame >= 0)                          /* the cluster's one frame (nearly always) */
        frame_fields(frames, vertex_frame, frame, at, 10, fr);
    for (int b = 0; b * LANES < count; ++b) {
        /* 16 points (lanes past `count` hold the list's padding: never gathered) */
        FloatLanes p[4];
        load_records4(points + first + b * LANES, p);
        if (frame < 0) {
            vertex_frame.v = as_int16(p[3].v);
            frame_fields(frames, vertex_frame, frame, at, 10, fr);
        }
        V3 x_from = v3(fr[0].v, fr[1].v, fr[2].v), bhat = v3(fr[3].v, fr[4].v, fr[5].v);
        V3 gbeta = v3(fr[6].v, fr[7].v, fr[8].v);
        V3 w = v3_sub(v3(p[0].v, p[1].v, p[2].v), x_from);
        V3 n = v3_scale(rsqrt16(v3_dot(w, w)), w);
        V3 e = camera_ray_lanes(n, bhat, gbeta, fr[9].v);       /* d = e / |e| */
        float16 e_forward = v3_dot(e, forward), c = e_forward * rsqrt16(v3_dot(e, e));
        float16 inv = recip16(max16(max16(e_forward, -e_forward), (float16)(1e-30f)));  /* |.| */
        pair_lanes(p[0].v, p[1].v, cv->xy + 2 * b);
        cv->z[b] = p[2];
        float16 x_pixel = v3_dot(e, right) * inv * to_x + x_centre;
        float16 y_pixel = y_centre - v3_dot(e, up) * inv * to_y;
        pair_lanes(x_pixel, y_pixel, cv->pixel + 2 * b);
        cv->c[b].v = c;
        int16 valid = b * LANES + lane < count;
        c_min = valid ? min16(c_min, c) : c_min;
        x_min = valid ? min16(x_min, x_pixel) : x_min;
        x_max = valid ? max16(x_max, x_pixel) : x_max;
        y_min = valid ? min16(y_min, y_pixel) : y_min;
        y_max = valid ? max16(y_max, y_pixel) : y_max;
    }
    cv->c_min = min_lanes(c_min);
    cv->x_min = min_lanes(x_min), cv->x_max = max_lanes(x_max);
    cv->y_min = min_lanes(y_min), cv->y_max = max_lanes(y_max);
}

/* The hit distance s of the pixel samples (x, y) (whole numbers) of FEW_LANES triangles
 * (forms: their three edges and the denominator, forms_part) with raster.cl's arithmetic
 * (row_r, triangle_hits), or 0 where the edge functions leave it outside. */
inline FewFloat sample_distance(__constant const View* view, const FewForms* forms,
                                FewFloat num, FewFloat x, FewFloat y)
{
    FewFloat row_x = view->p00.x + y * view->py.x, row_y = view->p00.y + y * view->py.y;
    FewFloat row_z = view->p00.z + y * view->py.z;
    FewFloat dx = row_x + x * view->px.x, dy = row_y + x * view->px.y, dz = row_z + x * view->px.z;
    FewFloat r = sqrt(dx * dx + dy * dy + dz * dz);         /* as raster.cl's row_r */
    FewInt inside = (form_at(&forms[0], x, y, r) >= 0.0f) & (form_at(&forms[1], x, y, r) >= 0.0f) &
                    (form_at(&forms[2], x, y, r) >= 0.0f);
    FewFloat s = num * r / form_at(&forms[3], x, y, r);
    return inside ? s : (FewFloat)(0.0f);
}

/* The largest of FEW_LANES lanes, with swizzles only (PoCL's vector max is a call). */
inline float max_few_lane(FewFloat v)
{
#if FEW_LANES == 16
    float8 a8 = v.lo > v.hi ? v.lo : v.hi;
#else
    float8 a8 = v;
#endif
    float4 a = a8.lo > a8.hi ? a8.lo : a8.hi;
    float2 b = a.lo > a.hi ? a.lo : a.hi;
    return b.x > b.y ? b.x : b.y;
}

/* The full setup of a cluster's candidates first .. first + LANES - 1 of `count` (lanes
 * past the last one are set up but never stored), read from `kept`; candidate k is
 * slot base + k of the pass's list. frame_of_cluster, flags_of_cluster >= 0: the
 * cluster's one frame, its triangles' one set of flags. Returns whether any is binned. */
inline bool setup_candidates(int first, int count, int base, const Kept* kept,
                             const ClusterVertices* cv, int frame_of_cluster,
                             int flags_of_cluster, __global const int* frame_index,
                             __global const uchar* flags, __constant const View* view,
                             __global const FrameView* frames, __global TriSetup* setup,
                             __global int4* tile_box, __global ulong* tile_masks,
                             __global uchar* binned, __global volatile ulong* tbuffer,
                             int cull_back)
{
    int b = first / LANES;
    IntLanes tri = kept->tri[b], flag, frame;
    FloatLanes v[9], fx_lo = kept->x_lo[b], fx_hi = kept->x_hi[b];
    FloatLanes fy_lo = kept->y_lo[b], fy_hi = kept->y_hi[b];
    if (flags_of_cluster >= 0)
        flag.v = (int16)(flags_of_cluster);
    else
        for (int j = 0; j < LANES; ++j)
            flag.s[j] = flags[tri.s[j]];
    if (frame_of_cluster < 0)
        for (int j = 0; j < LANES; ++j)
            frame.s[j] = frame_index[tri.s[j]];
    gather_corners(kept->face[b], cv->xy, cv->z, v);       /* the vertices in S' */
    V3 v0 = v3(v[0].v, v[1].v, v[2].v), v1 = v3(v[3].v, v[4].v, v[5].v), v2 = v3(v[6].v, v[7].v, v[8].v);
    FrameLanes fv = frame_lanes(frames, frame, frame_of_cluster);

    V3 w0 = v3_sub(v0, fv.x_from), w1 = v3_sub(v1, fv.x_from), w2 = v3_sub(v2, fv.x_from);
    V3 normal = v3_cross(v3_sub(v1, v0), v3_sub(v2, v0));
    float16 num = v3_dot(normal, w0);
    int16 lane = LANE_INDEX;
    int16 cull = cull_back ? ((flag.v & TB_CULL_BACK) != 0) : (int16)(0);
    /* Dropped: edge-on or not finite; or the back face of a closed surface: the ray's path
     * in S' is the straight line from x'_from, so sign(num) = sign(n . D') at every hit
     * (s > 0), and num > 0 faces away from the ray. (select_lanes kept the rest.) */
    int16 keep = (first + lane < count) & (num != 0.0f) & (num - num == 0.0f) &
                 ~(cull & (num > 0.0f));

    /* Edge functions, oriented so that all three are >= 0 exactly where the backward ray
     * meets the triangle in front of the camera: then D' = sum c_i w_i with c_i = E_i / num
     * >= 0. Negation is exact, so a shared edge still gives exactly opposite values. */
    float16 orient = num > 0.0f ? (float16)(1.0f) : (float16)(-1.0f);
    PixelForms e0 = pixel_forms(view, &fv, edge_normal(w1, w2, v1, v2), orient);
    PixelForms e1 = pixel_forms(view, &fv, edge_normal(w2, w0, v2, v0), orient);
    PixelForms e2 = pixel_forms(view, &fv, edge_normal(w0, w1, v0, v1), orient);
    PixelForms den = pixel_forms(view, &fv, normal, (float16)(1.0f));

    /* One pixel sample in the box (most triangles at a million): its key, with raster.cl's
     * arithmetic, stored in the Time-Buffer here; the triangle skips binning and raster.
     * Two to FEW_SAMPLES samples (a box of w x h samples, w h <= FEW_SAMPLES: nearly every
     * triangle at a million and 1080p, whose boxes are up to 4 x 4) likewise, each covered
     * sample's key. Translucent triangles are binned. */
    int16 opaque = (flag.v & TB_TRANSLUCENT) == 0;
    int16 one_pixel = (fx_lo.v == fx_hi.v) & (fy_lo.v == fy_hi.v) & opaque;
    float16 box_w = fx_hi.v - fx_lo.v + 1.0f, box_samples = box_w * (fy_hi.v - fy_lo.v + 1.0f);
    int16 few = keep & ~one_pixel & opaque & (box_samples <= (float)FEW_SAMPLES);
    /* The box's samples FEW_LANES lanes at a time: sample q of a few-pixel box is (q mod w,
     * q div w) from its corner (q = 0: the corner, every lane's); bit q of `hits`: covered,
     * keys[q] its key's high word. q div w as floor((q + 1/2) / w): (q + 1/2) / w lies at
     * least 1 / (2 FEW_SAMPLES) from a whole number, far beyond the product's rounding.
     * (Packing the boxes' samples 16 to a vector whatever box each is from, half as many
     * vectors at the teapot, cost the kernel 1.06x: the 21 permutes a vector.) */
    FloatLanes s;
    IntLanes keys[FEW_SAMPLES], hits;
    uint few_lanes = lane_mask(few);
    float16 inv_w = 1.0f / box_w;
    for (int h = 0; h < FEW_PARTS; ++h) {
        FewForms forms[4] = {forms_part(&e0, h), forms_part(&e1, h), forms_part(&e2, h),
                             forms_part(&den, h)};
        FewFloat num_h = FEW_PART(num, h), x_lo = FEW_PART(fx_lo.v, h);
        FewFloat y_lo = FEW_PART(fy_lo.v, h);
        FewFloat s_h = sample_distance(view, forms, num_h, x_lo, y_lo);
        FewInt few_h = FEW_PART(few, h), bits = few_h & (s_h > 0.0f) ? (FewInt)(1) : (FewInt)(0);
        FewFloat w_h = FEW_PART(box_w, h), samples_h = FEW_PART(box_samples, h);
        FewFloat inv_w_h = FEW_PART(inv_w, h);
        int samples = (few_lanes >> (FEW_LANES * h)) & ((1u << FEW_LANES) - 1u) ?
                      (int)max_few_lane(few_h ? samples_h : (FewFloat)(0.0f)) : 0;
        for (int q = 1; q < samples; ++q) {
            FewFloat dy = __builtin_elementwise_floor(((float)q + 0.5f) * inv_w_h);
            FewFloat s_q = sample_distance(view, forms, num_h, x_lo + ((float)q - dy * w_h), y_lo + dy);
            FEW_SET(keys[q].v, h, ~as_few_int(s_q));
            bits |= few_h & ((float)q < samples_h) & (s_q > 0.0f) ? (FewInt)((int)(1u << q)) : (FewInt)(0);
        }
        FEW_SET(s.v, h, s_h);
        FEW_SET(hits.v, h, bits);
    }
    keys[0].v = ~as_int16(s.v);
    IntLanes state = {(keep & one_pixel & (s.v > 0.0f)) ? (int16)(TB_ONE_PIXEL)
                      : (few & (hits.v != 0)) ? (int16)(TB_FEW_PIXELS)
                      : (keep & ~one_pixel & ~few) ? (int16)(TB_BINNED) : (int16)(TB_DROPPED)};

    /* The stores: the states of the block's slots in one vector store (the slots past
     * `count` are the cluster's own and never read), then lane by lane the keys and the
     * binned triangles' rows. Those are laid out first as each lane's int4s (quad_lanes,
     * in registers), so that a lane's TriSetup is five 16-byte stores. */
    *(__global uchar16*)(binned + base + first) = __builtin_convertvector(state.v, uchar16);
    int16 px_lo = __builtin_convertvector(fx_lo.v, int16), px_hi = __builtin_convertvector(fx_hi.v, int16);
    int16 py_lo = __builtin_convertvector(fy_lo.v, int16), py_hi = __builtin_convertvector(fy_hi.v, int16);
    int W = view->width;
    IntLanes pixel = {py_lo * W + px_lo}, width = {px_hi - px_lo + 1};
    uint valid = (1u << mini(LANES, count - first)) - 1u;       /* (count - first >= 1) */
    __global uchar* marks = TB_RUN_MARKS(tbuffer, W * view->height);
    /* The keys' atom_max (the teapot at 512x512: 35k a frame, a third of them leaving the
     * key there) is ~a quarter of this kernel; the locked instruction itself, not the lines'
     * misses: a second atom_max on each, its line then hot, cost the kernel 1.20x; plain
     * stores instead 0.80x, a plain max 0.90x (one PoCL thread: 0.87x, 0.97x). Not kept
     * (Zen 5, PoCL 3.1, interleaved, load 0.8-3): prefetchw of the boxes' rows at select_lanes
     * (1.03x) or at the block's start (0.99x), plain loads first to skip the atom_max that
     * would leave the key, by a branch each (1.07x) or by gathers (1.3x), a first
     * compare-and-swap against 0 (1.27x). */
    for (uint keyed = lane_mask(state.v == TB_ONE_PIXEL) & valid; keyed != 0; keyed &= keyed - 1) {
        int j = __builtin_ctz(keyed);
        atom_max(&tbuffer[pixel.s[j]], time_key(s.s[j], (uint)tri.s[j]));
        mark_runs(marks, pixel.s[j], pixel.s[j]);
    }
    /* a few-pixel box's covered samples, bit q of hits (w of them a row): sample q lies
     * q div w rows and q mod w columns from the corner, q div w as (q m) >> 16 with
     * m = ceil(2^16 / w), exact for q, w <= 32 */
    for (uint keyed = lane_mask(state.v == TB_FEW_PIXELS) & valid; keyed != 0; keyed &= keyed - 1) {
        int j = __builtin_ctz(keyed), w = width.s[j], at = pixel.s[j];
        uint m = (65535u + (uint)w) / (uint)w;
        for (uint left = (uint)hits.s[j]; left != 0; left &= left - 1) {
            int q = __builtin_ctz(left), dy = (int)(((uint)q * m) >> 16);
            int pix = at + dy * W + (q - dy * w);
            atom_max(&tbuffer[pix], ((ulong)(uint)keys[q].s[j] << 32) | (ulong)(uint)tri.s[j]);
            mark_runs(marks, pix, pix);
        }
    }
    /* only binned triangles are read again (none in most blocks at a million triangles) */
    uint binned_lanes = lane_mask(state.v == TB_BINNED) & valid;
    if (binned_lanes == 0)
        return false;
    int16 columns = px_lo | (px_hi << TB_COLUMN_BITS) |
                    ((flag.v & TB_TRANSLUCENT) != 0 ? (int16)(TB_ROWS_TRANSLUCENT) : (int16)(0));
    LaneQuads rows[5], tiles;                  /* TriSetup (TriRows last); a tile box */
    quad_lanes(as_int16(e0.a), as_int16(e0.b), as_int16(e0.c), as_int16(e0.e), &rows[0]);
    quad_lanes(as_int16(e1.a), as_int16(e1.b), as_int16(e1.c), as_int16(e1.e), &rows[1]);
    quad_lanes(as_int16(e2.a), as_int16(e2.b), as_int16(e2.c), as_int16(e2.e), &rows[2]);
    quad_lanes(as_int16(den.a), as_int16(den.b), as_int16(den.c), as_int16(den.e), &rows[3]);
    quad_lanes(as_int16(num), columns, as_int16(fy_lo.v), as_int16(fy_hi.v), &rows[4]);
    quad_lanes(px_lo / TILE_W, py_lo / TILE_H, px_hi / TILE_W, py_hi / TILE_H, &tiles);
    for (uint kept = binned_lanes; kept != 0; kept &= kept - 1) {
        int j = __builtin_ctz(kept);
        tile_box[base + first + j] = tiles.lane[j];
        __global int4* out = (__global int4*)(setup + tri.s[j]);
        for (int m = 0; m < 5; ++m)
            out[m] = rows[m].lane[j];
    }
    return true;
}

/* Triangles tri.s[0 .. valid - 1] (faces `face`) of the cluster whose vertices are `cv`
 * (the other lanes are never kept): appends the kept ones (and their boxes) to `kept` at
 * *n. */
inline void select_lanes(IntLanes tri, IntLanes face, int valid, int frame,
                         const ClusterVertices* cv, __global const int* frame_index,
                         __constant const View* view, __global const FrameView* frames,
                         Kept* kept, int* n)
{
    int T = view->triangles;
    FloatLanes p[9], speed, gamma;
    /* A cluster wholly in front (every vertex's c >= c_cluster > 0.5, nearly always) takes
     * c_cluster for its triangles' c: they are then on one side and never behind, and
     * their c_min and margins only err on the large side; bounded is the same either way
     * unless h > 0.45 (a gamma above ~450), and then the box only grows to the screen. */
    if (cv->c_min > 0.5f) {
        gather_corners(face, cv->pixel, 0, p);
        p[2].v = p[5].v = p[8].v = (float16)(cv->c_min);
    } else {
        gather_corners(face, cv->pixel, cv->c, p);
    }
    if (frame >= 0) {
        speed.v = (float16)(frames[frame].bhat.w);
        gamma.v = (float16)(frames[frame].gbeta.w);
    } else {
        for (int j = 0; j < LANES; ++j) {
            __global const FrameView* fv = frames + frame_index[clamp(tri.s[j], 0, T - 1)];
            speed.s[j] = fv->bhat.w;
            gamma.s[j] = fv->gbeta.w;
        }
    }
    int16 lane = LANE_INDEX;
    /* a lane past the end, or its frame left out */
    int16 keep = (lane < valid) & ~(speed.v < 0.0f);

    /* Conservative screen box of the curved image. Aberration maps the great circles of the
     * edges (seen from x'_from in S') to circles of geodesic curvature <= beta gamma in S, so
     * each edge's image lies within h = kappa l^2 / 4 of the geodesic between its vertices'
     * directions d_i (l: their angle). The pinhole maps geodesics to straight lines and
     * stretches angles by at most 1 / cos^2 of the off-axis angle, so the box of the
     * projected d_i (transform_vertices), widened by h / cos^2, holds the image. Triangles too large or too
     * close to the camera plane for that bound take the whole screen (binning's per-tile
     * edge test still prunes); small ones wholly behind the camera are dropped. */
    float16 c0 = p[2].v, c1 = p[5].v, c2 = p[8].v;
    int16 one_side = ((c0 > 0.0f) & (c1 > 0.0f) & (c2 > 0.0f)) | ((c0 < 0.0f) & (c1 < 0.0f) & (c2 < 0.0f));
    /* the pinhole stretches angles, so the projected distance bounds the angle l */
    float W = (float)view->width, H = (float)view->height, to_pixels_lo, to_pixels_hi;
    image_scale_range(view, &to_pixels_lo, &to_pixels_hi);
    float16 l2_pixels = max16(max16(dist2_16(p[0].v, p[1].v, p[3].v, p[4].v), dist2_16(p[3].v, p[4].v, p[6].v, p[7].v)),
                              dist2_16(p[6].v, p[7].v, p[0].v, p[1].v));
    float16 l2 = l2_pixels * (1.0f / (to_pixels_lo * to_pixels_lo));
    float16 kappa = speed.v * gamma.v;
    float16 h = EDGE_BOW(kappa, l2, gamma.v, 1e-5f);
    float16 c_min = min16(min16(c0, c1), c2) - h;
    int16 small = one_side & (l2 < 0.04f) & (kappa * kappa * l2 < 1.0f);
    keep &= ~(small & (max16(max16(c0, c1), c2) < -h));                    /* behind */
    int16 bounded = small & (c_min > 0.05f);
    float16 margin = (h * recip16(c_min * c_min) * 1.001f + 1e-6f) * to_pixels_hi;
    /* in pixel indices; unbounded: the screen */
    float16 x_lo = bounded ? min16(min16(p[0].v, p[3].v), p[6].v) - margin : (float16)(0.0f);
    float16 x_hi = bounded ? max16(max16(p[0].v, p[3].v), p[6].v) + margin : (float16)(W - 1.0f);
    float16 y_lo = bounded ? min16(min16(p[1].v, p[4].v), p[7].v) - margin : (float16)(0.0f);
    float16 y_hi = bounded ? max16(max16(p[1].v, p[4].v), p[7].v) + margin : (float16)(H - 1.0f);
    /* The pixel samples inside the box (with PIXEL_EPS of margin for the rounding of the
     * projection); none, or off screen (NaN fails too): dropped. */
    FloatLanes fx_lo = {__builtin_elementwise_ceil(max16(x_lo - PIXEL_EPS, (float16)(0.0f)))};
    FloatLanes fx_hi = {__builtin_elementwise_floor(min16(x_hi + PIXEL_EPS, (float16)(W - 1.0f)))};
    FloatLanes fy_lo = {__builtin_elementwise_ceil(max16(y_lo - PIXEL_EPS, (float16)(0.0f)))};
    FloatLanes fy_hi = {__builtin_elementwise_floor(min16(y_hi + PIXEL_EPS, (float16)(H - 1.0f)))};
    /* A box with one pixel sample P (most at a million triangles, and most of those miss
     * it): dropped here when P lies clearly outside the triangle. Each curved edge lies
     * within `reach` of the straight edge between its vertices' images, so the image lies
     * within `reach` of that straight triangle, and P farther than `reach` beyond an edge's
     * line, on the side away from the third vertex, is not covered. Only where that side is
     * sure: |twice the area| above 2 MISS_EPS times the longest edge. reach is the box's
     * margin without its blanket 1e-5 of rounding, plus MISS_EPS: the vertex images and
     * the setup's edge functions start from the same w = v - x'_from, and sphere grids at
     * beta 0 to 0.999 showed no covered sample dropped with MISS_EPS = 0 (the rounding
     * there is below 1e-3 pixels); the box keeps the wider margin. */
    float16 ax = p[0].v, ay = p[1].v, bx = p[3].v, by = p[4].v, cx = p[6].v, cy = p[7].v;
    float16 area2 = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax);
    float16 side = area2 > 0.0f ? (float16)(1.0f) : (float16)(-1.0f);
    float16 px = fx_lo.v, py = fy_lo.v;
    float16 e_ab = side * ((bx - ax) * (py - ay) - (by - ay) * (px - ax));   /* < 0: beyond */
    float16 e_bc = side * ((cx - bx) * (py - by) - (cy - by) * (px - bx));
    float16 e_ca = side * ((ax - cx) * (py - cy) - (ay - cy) * (px - cx));
    float16 h_edges = EDGE_BOW(kappa, l2, gamma.v, 1e-6f);
    float16 reach = (h_edges * recip16(c_min * c_min) * 1.001f + 1e-6f) * to_pixels_hi + MISS_EPS;
    float16 reach2 = reach * reach;
    int16 beyond = ((e_ab < 0.0f) & (e_ab * e_ab > reach2 * dist2_16(ax, ay, bx, by))) |
                   ((e_bc < 0.0f) & (e_bc * e_bc > reach2 * dist2_16(bx, by, cx, cy))) |
                   ((e_ca < 0.0f) & (e_ca * e_ca > reach2 * dist2_16(cx, cy, ax, ay)));
    int16 sure = area2 * area2 > (4.0f * MISS_EPS * MISS_EPS) * l2_pixels;
    int16 missed = bounded & (fx_lo.v == fx_hi.v) & (fy_lo.v == fy_hi.v) & sure & beyond;
    /* the kept lanes, as a bit mask, then their values, lowest lane first */
    uint mask = lane_mask(keep & (fx_lo.v <= fx_hi.v) & (fy_lo.v <= fy_hi.v) & ~missed);
    int kept_lanes = __builtin_popcount(mask);  /* (PoCL's popcount and clz are library calls) */
    for (int k = *n; mask != 0; ++k, mask &= mask - 1) {
        int j = __builtin_ctz(mask), b = k / LANES, i = k % LANES;
        kept->tri[b].s[i] = tri.s[j], kept->face[b].s[i] = face.s[j];
        kept->x_lo[b].s[i] = fx_lo.s[j], kept->x_hi[b].s[i] = fx_hi.s[j];
        kept->y_lo[b].s[i] = fy_lo.s[j], kept->y_hi[b].s[i] = fy_hi.s[j];
    }
    *n += kept_lanes;
}

/* How far inside one pixel column or row a triangle's vertex images must lie for cell_test
 * (pixels), or -1 where the cluster cannot take the test. Every triangle of a cluster
 * wholly in front in one frame, whose vertex images span a box of diagonal l, is small and
 * bounded in select_lanes with a margin at most that of an edge of length l (h grows with
 * l, c_min falls), so a triangle whose three vertex images lie more than that margin +
 * PIXEL_EPS (and some rounding) inside one pixel column or row has a box without a pixel
 * sample. */
inline float cell_reach(const ClusterVertices* cv, int frame, __constant const View* view,
                        __global const FrameView* frames)
{
    if (frame < 0 || !(cv->c_min > 0.5f) || frames[frame].bhat.w < 0.0f)
        return -1.0f;
    float speed = frames[frame].bhat.w, gamma = frames[frame].gbeta.w;
    float to_pixels_lo, to_pixels_hi;
    image_scale_range(view, &to_pixels_lo, &to_pixels_hi);
    float dx = cv->x_max - cv->x_min, dy = cv->y_max - cv->y_min;
    float l2 = (dx * dx + dy * dy) / (to_pixels_lo * to_pixels_lo);
    float kappa = speed * gamma;
    float h = EDGE_BOW(kappa, l2, gamma, 1e-5f);
    float c_min = cv->c_min - h;
    if (!(l2 < 0.04f && kappa * kappa * l2 < 1.0f && c_min > 0.05f))
        return -1.0f;
    float margin = (h / (c_min * c_min) * 1.001f + 1e-6f) * to_pixels_hi;
    return (margin + PIXEL_EPS) * 1.01f + 1e-4f;
}

/* The lanes whose range lo .. hi lies inside one pixel column (or row) k, more than `reach`
 * from both its ends: k + reach < lo and hi < k + 1 - reach. */
inline int16 inside_one_cell(float16 lo, float16 hi, float reach)
{
    float16 k = __builtin_elementwise_floor(lo);
    return (__builtin_elementwise_floor(hi) == k) & (lo - k > reach) & (k + 1.0f - hi > reach);
}

/* The triangles of a block (first: its first, faces `face`) whose vertex images lie more
 * than `reach` inside one pixel column or row have no pixel sample in their box
 * (cell_reach); the others are appended to tri and face at *n, for select_lanes. */
inline void cell_test(int first, IntLanes face, int T, float reach, const ClusterVertices* cv,
                      int* tri_out, int* face_out, int* n)
{
    FloatLanes p[9];
    gather_corners(face, cv->pixel, 0, p);
    float16 x_lo = min16(min16(p[0].v, p[3].v), p[6].v), x_hi = max16(max16(p[0].v, p[3].v), p[6].v);
    float16 y_lo = min16(min16(p[1].v, p[4].v), p[7].v), y_hi = max16(max16(p[1].v, p[4].v), p[7].v);
    int16 empty = inside_one_cell(x_lo, x_hi, reach) | inside_one_cell(y_lo, y_hi, reach);
    int16 lane = LANE_INDEX;
    uint mask = lane_mask((first + lane < T) & ~empty);
    append_lanes(tri_out + *n, first + lane, mask);
    *n += append_lanes(face_out + *n, face.v, mask);
}

/* Stage 2b: a work-item takes a visible cluster (a culled one is skipped whole, here and by
 * every later stage) and transforms its vertices; its triangles whose conservative box
 * holds a pixel centre are its candidates (select_lanes needs only the vertices'
 * directions, and most triangles at a million cover no pixel centre); the full setup then
 * runs on the candidates, LANES at a time. They fill the first of the cluster's CLUSTER
 * slots of the pass's list, their number goes to cluster_candidates (0: culled or none),
 * and binning reads only those: no shared counter (one atomic per cluster on a line both
 * cores wrote cost ~4% of the frame at 1.31M triangles). */
__kernel void setup_triangles(__global const int4* cluster_lists, __global const float4* points,
                              __global const uint* faces, __global const int* frame_index,
                              __global const uchar* flags,
                              __global const uchar* cluster_visible,
                              __global const int* cluster_frame, __constant const View* view,
                              __global const FrameView* frames, __global int* candidates,
                              __global int* cluster_candidates, __global TriSetup* setup,
                              __global int4* tile_box, __global ulong* tile_masks,
                              __global uchar* binned, __global volatile ulong* tbuffer,
                              int cull_back)
{
    int cluster = get_global_id(0), first = cluster * CLUSTER, T = view->triangles;
    if (first >= T)
        return;
    if (!cluster_visible[cluster]) {
        cluster_candidates[cluster] = 0;
        return;
    }
    int frame = cluster_frame[cluster];
    ClusterVertices cv;
    int4 list = cluster_lists[cluster];    /* its vertices (first, count), its flags or -1 */
    transform_vertices(list.x, list.y, frame, points, view, frames, &cv);
    /* zeroed: the last block's lanes past the last candidate are triangle 0 of vertex 0 (set
     * up but never stored), written in vector stores long before they are read (vector
     * loads of scalar stores still in flight stall) */
    Kept kept = {};
    int n = 0, last = mini(first + CLUSTER, T);
    __global const int16* face_blocks = (__global const int16*)faces;  /* padded to whole clusters */
    int16 lane = LANE_INDEX;
    float reach = TB_CELL_TEST ? cell_reach(&cv, frame, view, frames) : -1.0f;
    if (reach > 0.0f) {
        /* the cell test first (most triangles at a million), select on the rest */
        IntLanes left_tri[KEPT_BLOCKS] = {}, left_face[KEPT_BLOCKS] = {};  /* (past `left`: 0) */
        int left = 0;
        for (int block = first; block < last; block += LANES) {
            IntLanes face = {face_blocks[block / LANES]};
            cell_test(block, face, T, reach, &cv, left_tri[0].s, left_face[0].s, &left);
        }
        for (int k = 0; k < left; k += LANES)
            select_lanes(left_tri[k / LANES], left_face[k / LANES], left - k, frame, &cv,
                         frame_index, view, frames, &kept, &n);
    } else {
        for (int block = first; block < last; block += LANES) {
            IntLanes tri = {block + lane}, face = {face_blocks[block / LANES]};
            select_lanes(tri, face, last - block, frame, &cv, frame_index, view, frames, &kept, &n);
        }
    }
    int base = first;                      /* the cluster's slots */
    for (int k = 0; k < n; ++k)
        candidates[base + k] = kept.tri[k / LANES].s[k % LANES];
    bool any_binned = false;
    for (int block = 0; block < n; block += LANES)
        any_binned |= setup_candidates(block, n, base, &kept, &cv, frame, list.z, frame_index,
                                       flags, view, frames, setup, tile_box, tile_masks,
                                       binned, tbuffer, cull_back);
    cluster_candidates[cluster] = n | (any_binned ? TB_CLUSTER_BINNED : 0);
}
