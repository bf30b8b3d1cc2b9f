/* Parameter structs shared by the T-Buffer kernels and tbuffer/frame_setup.py.
 * Every member is a float4 or int4 so the host can fill them as flat 16-byte rows. */
#ifndef TB_TYPES_H
#define TB_TYPES_H

/* The camera and the imaging event, in the camera frame S. */
typedef struct {
    float4 p00, px, py;       /* pixel direction p(x, y) = p00 + x px + y py (unnormalised) */
    float4 forward, right, up;/* orthonormal camera axes */
    float4 x_from;            /* xyz: camera position, w: imaging time t_from */
    float4 lens;              /* x: tan(fov/2) * aspect, y: tan(fov/2), z: c, w: ambient */
    float4 background;        /* rgb of pixels where nothing is visible */
    int4 size;                /* width, height, tiles_x, tiles_y */
    int4 counts;              /* x: lights, y: frames, z: shading (0 flat, 1 lambert), w: triangles */
    float4 x_from_lo;         /* x_from - (float)x_from: with x_from, the event as float-float */
} View;

/* One inertial frame S' seen from the imaging event. */
typedef struct {
    float4 x_from;            /* xyz: x'_from, w: t'_from (the imaging event in S') */
    float4 a0, a1, a2;        /* rows of A = I + (gamma - 1) b b^T, b = beta / |beta| */
    float4 gbeta;             /* xyz: gamma * beta, w: gamma */
    float4 bhat;              /* xyz: b (zero at rest), w: |beta|, or -1: frame left out */
    float4 x_from_lo;         /* low parts of x_from (float-float, for tb_precise.h) */
    float4 beta_hi, beta_lo;  /* beta as float-float */
} FrameView;

/* What resolve reads of the triangle it shades, in one 64-byte line (a shaded pixel costs
 * one cache miss at a million triangles, not seven). Vertices in the triangle's rest frame. */
typedef struct {
    float4 v0;                /* xyz: vertex 0, w: frame index (int bits) */
    float4 v1;                /* xyz: vertex 1, w: object index (uint bits) */
    float4 v2;                /* xyz: vertex 2, w: primitive ID (uint bits) */
    float4 normal;            /* xyz: unit geometric normal (winding v0 v1 v2), w unused */
} TriRecord;

/* Per-triangle flags (tbuffer/pipeline/renderer.py triangle_flags). */
#define TB_TRANSLUCENT 1     /* drawn by the A-Buffer pass, not the opaque one */
#define TB_CULL_BACK 2       /* opaque, on a closed outward-wound surface */

/* One triangle seen from the imaging event: every test is `a x + b y + c + e r` in the
 * pixel (x, y), with r = |p(x, y)|. */
typedef struct {
    float4 edge[3];           /* edge functions: all >= 0 or all <= 0 inside the image */
    float4 den;               /* n.(A p) + gamma r (n.beta): s = num r / den */
    float4 misc;              /* x: num = n.(v0' - x'_from), y: 1 if translucent,
                                 zw: first and last pixel row of its conservative box */
} TriSetup;

/* A point light at rest in its own frame. */
typedef struct {
    float4 position;          /* xyz: position in the light's frame, w: frame index */
    float4 intensity;         /* rgb intensity (radiant intensity in scene units), w unused */
    float4 spectrum;          /* Doppler shading: x: scale k, y: spectrum index (tb_spectral.h) */
} LightData;

/* Shadows of one light (tbuffer/pipeline/shadows.py).
 * - static map: a cube map of six N x N faces of Time-Buffer keys (the first occluder along
 *   each forward null ray) of the opaque occluders at rest with the light;
 * - exact lists: every other occluder (moving relative to the light, or translucent) binned
 *   into G x G tiles per cube face of light directions and K slices of emission time; each
 *   receiver tests its own photon segment against the triangles of its tile and slice, in
 *   each triangle's rest frame. */
typedef struct {
    int4 maps;                /* x: first face of the static map in the light's frame (-1: none),
                                 y: first tile of the exact lists (-1: none),
                                 z: tiles per face side G, w: static face resolution N */
    float4 exact;             /* x: receiver lift along its normal, y: end gap before the light
                                 (both scene units, as raytrace_ref's epsilon), z: light-frame
                                 emission time where slice 0 starts, w: slice length */
    int4 slices;              /* x: emission-time slices K (the lists hold K * 6 * G * G
                                 tiles, slice-major), yzw: unused */
} ShadowInfo;

#endif
