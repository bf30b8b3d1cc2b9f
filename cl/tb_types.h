/* Parameter structs and constants shared by the T-Buffer kernels and the host: the only
 * place a layout or a shared constant is written. tbuffer/pipeline/layouts.py derives the
 * numpy dtypes from the structs here (the host fills records by member name), and
 * tbuffer/pipeline/constants.py reads every `#define NAME number`; tests/test_layouts.py
 * checks every sizeof and offsetof on the device (cl/layout_check.cl). Vector members come
 * first or in groups of four scalars, so no member straddles a 16-byte line. A float4 that
 * holds a point or vector says what its w holds. */
#ifndef TB_TYPES_H
#define TB_TYPES_H

/* The camera and the imaging event, in the camera frame S. */
typedef struct {
    float4 p00, px, py;       /* pixel direction p(x, y) = p00 + x px + y py (unnormalised),
                               * through the point `sample` of pixel (x, y) */
    float4 forward, right, up;/* orthonormal camera axes */
    float4 x_from;            /* xyz: camera position, w: imaging time t_from */
    float4 x_from_lo;         /* x_from - (float)x_from: with x_from, the event as float-float
                               * (beside x_from: a frame's new imaging event is one 32-byte
                               * upload, DeviceBuffers.upload_rows) */
    float tan_half_fov_x;     /* tan(fov/2) * aspect */
    float tan_half_fov_y;     /* tan(fov/2) */
    float c;                  /* speed of light (scene units per time unit) */
    float ambient;            /* ambient light added to every lit surface */
    float4 background;        /* rgb of pixels where nothing is visible, w unused */
    int width, height;        /* image size in pixels */
    int tiles_x, tiles_y;     /* raster tiles per row and column */
    int lights, frames;       /* LightData and FrameView entries */
    int shading;              /* 0: flat (unlit object colour), 1: lambert */
    int triangles;            /* triangles of the scene */
    float4 sample;            /* xy: where in its pixel p(x, y) points ((0, 0): the pixel's
                               * top-left corner, (0.5, 0.5): its centre; render.spp passes
                               * shift the grid, tbuffer.camera.subpixel_offsets), zw unused */
} View;

/* One inertial frame S' seen from the imaging event. */
typedef struct {
    float4 x_from;            /* xyz: x'_from, w: t'_from (the imaging event in S') */
    float4 x_from_lo;         /* low parts of x_from (float-float, for tb_precise.h; beside
                               * x_from: what changes with the imaging event, 32 bytes) */
    float4 a0, a1, a2;        /* rows of A = I + (gamma - 1) b b^T, b = beta / |beta| */
    float4 gbeta;             /* xyz: gamma * beta, w: gamma */
    float4 bhat;              /* xyz: b (zero at rest), w: |beta|, or -1: frame left out */
    float4 beta_hi, beta_lo;  /* beta as float-float */
    float4 offset;            /* M (origin, origin_time): the frame's origin event under the
                               * linear boost; rest coordinates are M e - offset (docs/scenes.md) */
} FrameView;

/* What resolve reads of the triangle it shades, in one 64-byte line (a shaded pixel costs
 * one cache miss at a million triangles, not seven). Vertices in the triangle's rest frame. */
typedef struct {
    float4 v0;                /* xyz: vertex 0, w: frame index (int bits) */
    float4 v1;                /* xyz: vertex 1, w: object index (uint bits) */
    float4 v2;                /* xyz: vertex 2, w: primitive ID (uint bits) */
    float4 normal;            /* xyz: unit geometric normal (winding v0 v1 v2), w: its
                               * TriShading index (int bits), -1: flat (shaded by xyz) */
} TriRecord;

/* Per-corner shading data of a triangle of a smooth or textured object, read only for those
 * (tbuffer/geometry.py corner_normals, corner_uv): interpolated at the hit. */
typedef struct {
    float4 n0, n1, n2;        /* xyz: unit normal at vertex 0, 1, 2 in the rest frame, on
                               * the side of the geometric normal (normalised after
                               * interpolation); w: texture u at that vertex */
    float4 tex_v;             /* xyz: texture v at vertex 0, 1, 2; w: 1 smooth (interpolate
                               * the normals), 0 flat (the geometric normal) */
    float4 material;          /* xyz: base colour factor (a glTF material's, else 1), which
                               * multiplies the object's colour; w: its texture's index
                               * (int bits), -1: none */
} TriShading;

/* One texture of the texel buffer (tbuffer/textures.py): float4 texels (rgb linear, w
 * unused), row-major from the image's top row. */
typedef struct {
    int first;                /* index of its top-left texel in the texel buffer */
    int width, height;        /* texels per row, rows */
    int unused;
} TextureInfo;

/* Per-triangle flags (tbuffer/pipeline/renderer.py triangle_flags). */
#define TB_TRANSLUCENT 1     /* drawn by the A-Buffer pass, not the opaque one */
#define TB_CULL_BACK 2       /* opaque, on a closed outward-wound surface */

/* Triangles per work-item of the triangle and binning stages (tbuffer/pipeline/triangles.py
 * LANES): the lanes of float16 in the triangle stage. */
#define LANES 16
#define CLUSTER 64           /* triangles per cluster (tbuffer/pipeline/clusters.py) */

/* Raster tiles are TILE_W x TILE_H pixels (TILE_H: the Renderer's tile_height, passed as
 * -DTILE_H); raster.cl works on float16 rows. Binning cuts a tile's list into chunks of at
 * most CHUNK triangles, one raster work-item each (cl/binning.cl scan_tiles). */
#define TILE_W 16
#define CHUNK 64
/* Binning walks a box of more than 64 tiles in blocks of TILE_BLOCK x TILE_BLOCK tiles
 * (cl/binning.cl, the block table of tbuffer/pipeline/binning.py). */
#define TILE_BLOCK 4

/* Pixels per work-item of resolve (cl/resolve.cl, tbuffer/pipeline/resolve.py). */
#define TB_RESOLVE_RUN 16

/* The Time-Buffer's run marks, after the keys of its `pixels` pixels (the buffer's size:
 * tbuffer/pipeline/raster.py tbuffer_bytes): one byte per run of TB_RESOLVE_RUN pixels, set
 * by each writer of a key in the run (a plain store of 1: every writer stores the same) and
 * zeroed, with the run's keys, by resolve, which reads no keys of an unmarked run (most runs
 * are background, and their keys were ~a fifth of the bytes it read). 0: every key 0. */
#define TB_RUN_MARKS(tbuffer, pixels) ((__global uchar*)((__global ulong*)(tbuffer) + (pixels)))

/* What the triangle stage made of a candidate (its `binned` byte). */
#define TB_DROPPED 0         /* covers no pixel centre, faces away, or its frame is left out */
#define TB_BINNED 1          /* setup[i] and tile_box[k] (tiles x_lo, y_lo, x_hi, y_hi) */
#define TB_ONE_PIXEL 2       /* its key stored in the Time-Buffer by the triangle stage */
#define TB_FEW_PIXELS 3      /* a box of 2 to 16 pixel samples (FEW_SAMPLES, cl/triangles.cl),
                              * some covered: their keys likewise */
/* cluster_candidates[c]: the number of cluster c's candidates, plus TB_CLUSTER_BINNED where
 * some are binned (binning reads only those clusters). */
#define TB_CLUSTER_BINNED 0x10000

/* What raster reads first of a triangle, in one 16-byte load. */
typedef struct {
    float num;                /* n.(v0' - x'_from): hit distance s = num r / den */
    uint columns;             /* first and last pixel column of its conservative box, in
                               * TB_COLUMN_BITS each (bits 0.., TB_COLUMN_BITS..), and
                               * TB_ROWS_TRANSLUCENT: drawn by the A-Buffer pass, not the
                               * opaque one */
    float first_row;          /* first and last pixel row of its conservative box */
    float last_row;           /* (raster rows outside skip the triangle) */
} TriRows;
#define TB_COLUMN_BITS 15     /* columns up to 32767 (scene.MAX_IMAGE_SIZE 32768) */
#define TB_ROWS_TRANSLUCENT 0x80000000

/* One triangle seen from the imaging event: every test is `a x + b y + c + e r` in the
 * pixel (x, y), with r = |p(x, y)|. */
typedef struct {
    float4 edge[3];           /* edge functions: all >= 0 or all <= 0 inside the image */
    float4 den;               /* n.(A p) + gamma r (n.beta): s = num r / den */
    TriRows rows;             /* 16-byte aligned (it follows float4s): one load in raster */
} TriSetup;

/* A point light at rest in its own frame. */
typedef struct {
    float4 position;          /* xyz: position in the light's frame, w: frame index */
    float4 intensity;         /* rgb intensity (radiant intensity in scene units), w unused */
    float spectrum_scale;     /* Doppler shading (tb_spectral.h): scale k of its spectrum */
    float spectrum_index;     /* ... and the spectrum's index in the tables (a whole number) */
    float unused[2];
} LightData;

/* Shadows of one light (tbuffer/pipeline/shadows.py).
 * - static map: a cube map of six N x N faces of Time-Buffer keys (the first occluder along
 *   each forward null ray) of the opaque occluders at rest with the light;
 * - exact lists: every other occluder (moving relative to the light, or translucent) binned
 *   into G x G tiles per cube face of light directions and K slices of emission time; each
 *   receiver tests its own photon segment against the triangles of its tile and slice, in
 *   each triangle's rest frame. */
typedef struct {
    int first_face;           /* first face of the static map in the light's frame (-1: none) */
    int first_tile;           /* first tile of the exact lists (-1: none) */
    int tiles_per_side;       /* exact-list tiles per cube face side G */
    int face_resolution;      /* static map face resolution N */
    float lift;               /* receiver lift along its normal (scene units, as raytrace_ref's */
    float end_gap;            /* epsilon) and end gap before the light (the same) */
    float slice_start;        /* light-frame emission time where slice 0 starts */
    float slice_length;       /* emission-time length of a slice */
    int slices;               /* emission-time slices K (the lists hold K * 6 * G * G tiles,
                                 slice-major) */
    int static_planar;        /* 1: the static map's occluders all lie in static_plane */
    int unused[2];
    float4 static_plane;      /* xyz: unit normal, w: offset (n . x = w), light's rest frame */
} ShadowInfo;

#endif
