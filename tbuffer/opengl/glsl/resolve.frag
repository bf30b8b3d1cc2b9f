/* The resolve pass (cl/resolve.cl shade_hit, RGB variant): per pixel, the visibility pass's
 * key (triangle, s) gives the hit in the triangle's rest frame S'; its colour is flat or
 * Lambert (cosine law in S', each light's photon from its retarded event, aberrated into
 * S'), with smooth normals, base colour factors and bilinear textures. */
uniform usampler2D u_keys;      /* the visibility pass's output */
#ifdef TB_MERGED
/* the compacted point path on llvmpipe (renderer.py _merge_hits): per pixel the best of the
 * hits merged on the host instead of drawn, as a key (triangle + 1, bits of s; 0: none);
 * under TB_IMAGES an image on unit TB_MERGED (llvmpipe loads it in fewer instructions) */
#ifdef TB_IMAGES
layout(rg32ui, binding = TB_MERGED) readonly uniform highp uimage2D u_merged;
#define merged_at(pixel) imageLoad(u_merged, pixel).xy
#else
uniform highp usampler2D u_merged;
#define merged_at(pixel) texelFetch(u_merged, pixel, 0).xy
#endif
#endif
TB_ROWS u_records;              /* as visibility.vert's */
TB_ROWS u_colors;               /* a row per object: its colour */
TB_ROWS u_shading;              /* 5 rows per TriShading row (cl/tb_types.h): n0, n1, n2
                                 * (w: texture u), tex_v (w: 1 smooth), material (xyz: base
                                 * colour factor, w: texture index, -1: none) */
TB_ROWS u_texels;               /* every texture's texels, top row first */
uniform ivec4 u_texture_info[TB_TEXTURES];  /* first texel, width, height */
uniform vec4 u_light_position[TB_LIGHTS];   /* xyz: in the light's frame, w: frame */
uniform vec3 u_light_intensity[TB_LIGHTS];
uniform int u_lights;
uniform vec4 u_x_from;          /* the imaging event in S */
uniform float u_c, u_ambient;
uniform int u_lambert;
uniform highp usampler2D u_prim_ids;   /* a row per triangle: its primitive ID */
uniform vec2 u_t_from;          /* the imaging time as float-float (hi, lo) */

layout(location = 0) out vec4 o_colour;     /* rgb, w: the Doppler factor D */
layout(location = 1) out uvec4 o_channels;  /* ID, OBJ, bits of T, bits of Z */
#ifdef TB_RANGE_SCREEN
/* Desktop GL (a storage buffer, not in WebGL2): the screening for the host's numeric-range
 * checks (tbuffer/checks.py check_frame_range, as cl/resolve.cl's range_out): 1 where some
 * pixel must be looked at; the host clears it */
layout(std430, binding = 0) buffer RangeScreen { uint range_suspect; };
/* a shader that writes memory would run before the depth test, on every pixel, unless told */
layout(early_fragment_tests) in;
uniform float u_range_z;        /* twice the last frame's Z bound (+inf: every pixel) */
#endif

#ifndef TB_FP64
#define TB_FP64 0
#endif
/* What the scene uses, when the host knows it (GLRenderer: true or false, a program per
 * set): llvmpipe runs both sides of a branch on its 8 or 16 lanes, so a feature no
 * triangle has costs every pixel unless the compiler drops it. Left undefined (the page):
 * decided per pixel. */
#ifndef TB_LAMBERT
#define TB_LAMBERT (u_lambert != 0)
#endif
#ifndef TB_SHADING                  /* false: no triangle has a TriShading row */
#define TB_SHADING true
#endif
#ifndef TB_TEXTURED                 /* false: no TriShading row has a texture */
#define TB_TEXTURED true
#endif
#ifndef TB_ONE_FRAME                /* true: every light and triangle in one frame */
#define TB_ONE_FRAME false
#endif
#ifndef TB_DOPPLER                  /* 1: spectral Doppler colour (tb_spectral.glsl, which */
#define TB_DOPPLER 0                /* the host puts before this file) */
#endif
uniform vec2 u_light_spectrum[TB_LIGHTS];   /* Doppler: scale k, spectrum index per light */
#if TB_FP64
/* The hit distance recomputed in double, as cl/tb_precise.h precise_hit_distance: the
 * float-float imaging event and beta of frame f and the triangle's own vertices (the
 * float distance of the visibility pass only had to pick the triangle; it is
 * ill-conditioned where |D'| = 1/D is small). Desktop GL only (WebGL2 has no double). */
double precise_hit_distance(int f, vec3 v0, vec3 v1, vec3 v2, float x, float y)
{
    dvec3 beta = dvec3(TB_FETCH(u_frames, ivec2(8, f)).xyz)
               + dvec3(TB_FETCH(u_frames, ivec2(9, f)).xyz);
    dvec3 x_from = dvec3(TB_FETCH(u_frames, ivec2(0, f)).xyz)
                 + dvec3(TB_FETCH(u_frames, ivec2(7, f)).xyz);
    double speed2 = dot(beta, beta);
    double gamma = 1.0LF / sqrt(1.0LF - speed2);
    dvec3 d = dvec3(u_p00) + double(x) * dvec3(u_px) + double(y) * dvec3(u_py);
    d = d / sqrt(dot(d, d));
    double k = speed2 > 0.0LF ? (gamma - 1.0LF) * dot(d, beta) / speed2 : 0.0LF;
    dvec3 o = d + k * beta + gamma * beta;
    dvec3 a = dvec3(v0);
    dvec3 n = cross(dvec3(v1) - a, dvec3(v2) - a);
    return dot(n, a - x_from) / dot(n, o);
}
#endif

/* Barycentric coordinates (of vertices 1 and 2) of point x projected onto the plane. */
vec2 barycentric(vec3 v0, vec3 v1, vec3 v2, vec3 x)
{
    vec3 e1 = v1 - v0, e2 = v2 - v0, p = x - v0;
    vec3 n = tb_cross(e1, e2);
    float inv = 1.0 / tb_dot(n, n);
    return vec2(tb_dot(tb_cross(p, e2), n) * inv, tb_dot(tb_cross(e1, p), n) * inv);
}

/* i mod n in [0, n) (GLSL leaves % of a negative operand undefined) */
int wrap_index(int i, int n)
{
    return i >= 0 ? i % n : n - 1 - (-i - 1) % n;
}

/* Texture t at (u, v) (v = 0: its bottom row), bilinear, repeat (texture_sample). */
vec3 texture_sample(int t, float u, float v)
{
    ivec4 info = u_texture_info[t];
    int width = info.y, height = info.z;
    float x = u * float(width) - 0.5, y = (1.0 - v) * float(height) - 0.5;
    float x0 = floor(x), y0 = floor(y);
    float ax = x - x0, ay = y - y0;
    int c0 = wrap_index(int(x0), width), c1 = wrap_index(int(x0) + 1, width);
    int r0 = wrap_index(int(y0), height), r1 = wrap_index(int(y0) + 1, height);
    int first = info.x;
    vec3 top = (1.0 - ax) * row_at(u_texels, first + r0 * width + c0).xyz
             + ax * row_at(u_texels, first + r0 * width + c1).xyz;
    vec3 bottom = (1.0 - ax) * row_at(u_texels, first + r1 * width + c0).xyz
                + ax * row_at(u_texels, first + r1 * width + c1).xyz;
    return (1.0 - ay) * top + ay * bottom;
}

void main()
{
    /* (only covered pixels run: the depth test passes where a key was written) */
    ivec2 pixel = ivec2(gl_FragCoord.xy);
    uvec2 key = texelFetch(u_keys, pixel, 0).xy;
#ifdef TB_MERGED
    /* (a pixel with a merged hit has a depth too) the drawn key or the merged hit, as the
     * depth test would have kept them had the hit's triangle been drawn too: the larger
     * hit_order, of equal ones the larger triangle (drawn first) */
    uvec2 hit = merged_at(pixel);
    uint key_order = hit_order(key.y), hit_at = hit_order(hit.y);
    if (hit.x != 0u && (key.x == 0u || hit_at > key_order || (hit_at == key_order && hit.x > key.x)))
        key = hit;
#endif
    int tri = int(key.x) - 1;
    float x = float(pixel.x), y = float(pixel.y);
    vec4 r0 = row_at(u_records, 4 * tri), r1 = row_at(u_records, 4 * tri + 1);
    vec4 r2 = row_at(u_records, 4 * tri + 2), rn = row_at(u_records, 4 * tri + 3);
    int f = int(r0.w);
    Frame fv = frame_at(f);
    float c = u_c;
#if TB_FP64
    double s_precise = precise_hit_distance(f, r0.xyz, r1.xyz, r2.xyz, x, y);
    float s = float(s_precise);
    float t = float(double(u_t_from.x) + double(u_t_from.y) - s_precise / double(c));
#else
    float s = uintBitsToFloat(key.y);
    float t = u_t_from.x - s / c;
#endif
    uint prim = texelFetch(u_prim_ids, ivec2(tri % TB_TEX_WIDTH, tri / TB_TEX_WIDTH), 0).x;
    o_channels = uvec4(prim, uint(r1.w), floatBitsToUint(t), floatBitsToUint(s));
#ifdef TB_RANGE_SCREEN
    /* cl/resolve.cl range_suspect: T or Z not finite, or Z below u_range_z (by the bits:
     * a compiler may assume no NaN) */
    uint exponent = 0x7F800000u;
    if ((floatBitsToUint(t) & exponent) == exponent || (floatBitsToUint(s) & exponent) == exponent ||
        s < u_range_z)
        range_suspect = 1u;
#endif

    vec3 p = u_p00 + x * u_px + y * u_py;
    vec3 d_camera = p * (1.0 / sqrt(tb_dot(p, p)));
    vec3 dir_object = ray_direction_in_frame(fv, d_camera);
    float inv_doppler = sqrt(tb_dot(dir_object, dir_object));     /* |D'| = 1 / D */

    /* the receiver event in S, and its point in S' */
    vec4 e_camera = vec4(u_x_from.xyz + s * d_camera, u_x_from.w - s / c);
    vec3 x_object = fv.x_from + s * dir_object;

    /* surface point: a smooth or textured triangle's corner data at the hit */
    int row = int(rn.w);
    vec3 albedo = row_at(u_colors, int(r1.w)).xyz;
    bool smooth_normals = false;
    vec3 n = rn.xyz, n_shade = n;
    if (TB_SHADING && row >= 0) {
        vec4 k0 = row_at(u_shading, 5 * row), k1 = row_at(u_shading, 5 * row + 1);
        vec4 k2 = row_at(u_shading, 5 * row + 2), kv = row_at(u_shading, 5 * row + 3);
        vec4 material = row_at(u_shading, 5 * row + 4);
        vec2 b = barycentric(r0.xyz, r1.xyz, r2.xyz, x_object);
        float b0 = 1.0 - b.x - b.y, b1 = b.x, b2 = b.y;
        float u = b0 * k0.w + b1 * k1.w + b2 * k2.w;
        float v = b0 * kv.x + b1 * kv.y + b2 * kv.z;
        albedo *= material.xyz;
        int texture_index = int(material.w);
        if (TB_TEXTURED && texture_index >= 0)
            albedo *= texture_sample(texture_index, u, v);
        smooth_normals = kv.w != 0.0;
        if (smooth_normals) {
            vec3 m = b0 * k0.xyz + b1 * k1.xyz + b2 * k2.xyz;
            n_shade = m * (1.0 / sqrt(tb_dot(m, m)));
        }
    }
#if TB_DOPPLER
    /* the reflectance is the object's table material; the light sum is XYZ at the camera */
    float log_d = -log(inv_doppler);                    /* ln D, surface frame -> camera */
    int material_id = int(row_at(u_material, int(r1.w)).x);
    TbDopplerSum sum = tb_sum_init(TB_LAMBERT ? u_ambient : 1.0);   /* flat: white */
    vec3 colour = vec3(0.0);
#else
    vec3 colour = albedo;
#endif
    if (TB_LAMBERT) {
        /* two-sided: the side facing the viewer */
        if (tb_dot(n, dir_object) > 0.0) {
            n = -n;
            n_shade = -n_shade;
        }
        vec3 irradiance = vec3(0.0);
        for (int l = 0; l < u_lights; ++l) {
            vec4 light = u_light_position[l];
            int lf = int(light.w);
            vec3 to_light;                      /* receiver -> retarded light, in S' */
            float log_dl = 0.0;                 /* ln D_L, light frame -> surface frame */
            if (TB_ONE_FRAME || lf == f) {
                to_light = light.xyz - x_object;
            } else {
                Frame lv = frame_at(lf);
                vec3 photon = object_from_camera(lv, e_camera, c).xyz - light.xyz;   /* S_L */
                vec4 photon_camera = camera_from_object_vec(
                    lv, vec4(photon, sqrt(tb_dot(photon, photon)) / c), c);
                to_light = -object_from_camera_vec(fv, photon_camera, c).xyz;
                /* photon frequency ratio = ratio of its path lengths in S' and S_L */
                log_dl = 0.5 * log(tb_dot(to_light, to_light) / tb_dot(photon, photon));
            }
            float dist2 = tb_dot(to_light, to_light);
            float cos_in = tb_dot(n_shade, to_light) / sqrt(dist2);
            /* a smooth triangle is lit only from in front of its own plane too */
            float cos_facet = tb_dot(n, to_light) / sqrt(dist2);
            if (cos_in > 0.0 && (!smooth_normals || cos_facet > 0.0)) {
#if TB_DOPPLER
                sum = tb_sum_add(material_id, sum, int(u_light_spectrum[l].y),
                                 TB_ONE_FRAME || lf == f,
                                 u_light_spectrum[l].x * (cos_in / dist2), log_d, log_dl);
#else
                irradiance += u_light_intensity[l] * (cos_in / dist2);
#endif
            }
        }
        colour = albedo * (u_ambient + irradiance);
    }
#if TB_DOPPLER
    colour = tb_xyz_to_rgb(tb_sum_flush(material_id, sum, log_d).xyz);
#endif
    o_colour = vec4(colour, 1.0 / inv_doppler);
}
