/* Shared by the OpenGL back end's shaders. Written to the WebGL2 subset (GLSL ES 3.00: data
 * in textures, no SSBOs, no image atomics, no geometry shaders), so the browser can take
 * the same text with its own header. The host (tbuffer/opengl/shaders.py) prepends the
 * version line, the defines (TB_TEX_WIDTH, TB_FRAMES, ...) and cl/tb_formulas.h, whose
 * macros are the one definition of the ray formulas shared with the OpenCL kernels. */
precision highp float;
precision highp int;
precision highp sampler2D;
precision highp usampler2D;

/* The pixel directions p(x, y) = p00 + x px + y py (unnormalised) of the View struct
 * (cl/tb_types.h), through the pixel centres. */
uniform vec3 u_p00, u_px, u_py;
uniform vec2 u_size;            /* width, height in pixels */

/* The textures of float4 rows (TB_ROWS) and their texels (TB_FETCH): samplers and texelFetch,
 * as WebGL2 has them; on desktop GL (TB_IMAGES, GLSL 4.30: the resolve pass and setup.comp)
 * read-only RGBA32F images and imageLoad, the same texels in fewer of llvmpipe's
 * instructions (no sampler's level and border work at each lane's coordinate). */
#ifdef TB_IMAGES
#define TB_ROWS layout(rgba32f) readonly uniform highp image2D
#define TB_FETCH(rows, coord) imageLoad(rows, coord)
#else
#define TB_ROWS uniform highp sampler2D
#define TB_FETCH(rows, coord) texelFetch(rows, coord, 0)
#endif

/* Per frame a row of the FrameView (cl/tb_types.h): x_from (w: t'_from), a0, a1, a2 (rows
 * of A), gbeta (w: gamma), bhat (w: |beta|, < 0: left out), offset, x_from_lo, beta_hi,
 * beta_lo (float-float, for the double hit distance of resolve.frag). */
TB_ROWS u_frames;

/* Rows of float4s (triangle records, colours, shading rows, texels), TB_TEX_WIDTH a
 * texture row: row i at (i % TB_TEX_WIDTH, i / TB_TEX_WIDTH) (a macro: GLSL ES has no
 * image parameters). */
#define row_at(rows, i) TB_FETCH(rows, ivec2((i) % TB_TEX_WIDTH, (i) / TB_TEX_WIDTH))

struct Frame {
    vec3 x_from;
    float t_from;
    vec3 a0, a1, a2, gbeta, bhat;
    float gamma, speed;
    vec4 offset;
};

Frame frame_at(int f)
{
    Frame fv;
    vec4 x = TB_FETCH(u_frames, ivec2(0, f)), g = TB_FETCH(u_frames, ivec2(4, f));
    vec4 b = TB_FETCH(u_frames, ivec2(5, f));
    fv.x_from = x.xyz, fv.t_from = x.w;
    fv.a0 = TB_FETCH(u_frames, ivec2(1, f)).xyz;
    fv.a1 = TB_FETCH(u_frames, ivec2(2, f)).xyz;
    fv.a2 = TB_FETCH(u_frames, ivec2(3, f)).xyz;
    fv.gbeta = g.xyz, fv.gamma = g.w, fv.bhat = b.xyz, fv.speed = b.w;
    fv.offset = TB_FETCH(u_frames, ivec2(6, f));
    return fv;
}

/* The 3-vector operations the formulas of cl/tb_formulas.h are written over (functions, not
 * operators, as there: the same order of operations as the kernels' dot3 and f3). */
float tb_dot(vec3 a, vec3 b) { return a.x * b.x + a.y * b.y + a.z * b.z; }
vec3 tb_make(float x, float y, float z) { return vec3(x, y, z); }
vec3 tb_add(vec3 a, vec3 b) { return a + b; }
vec3 tb_sub(vec3 a, vec3 b) { return a - b; }
vec3 tb_scale(float k, vec3 a) { return k * a; }
/* cross3 of cl/tb_fast.h, written out */
vec3 tb_cross(vec3 a, vec3 b)
{
    return vec3(a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x);
}

/* Backward null ray: S direction d (unit) -> S' direction D' (TB_RAY_DIRECTION). */
vec3 ray_direction_in_frame(Frame fv, vec3 d_camera)
{
    return TB_RAY_DIRECTION(tb_make, tb_dot, tb_add, fv.a0, fv.a1, fv.a2, fv.gbeta, d_camera);
}

/* Inverse aberration, not normalised (TB_CAMERA_RAY): the S direction of the backward ray
 * whose S' direction is the unit n_object. */
vec3 camera_ray(vec3 n_object, vec3 bhat, vec3 gbeta, float gamma)
{
    return TB_CAMERA_RAY(tb_dot, tb_add, tb_sub, tb_scale, n_object, bhat, gbeta, gamma);
}

/* A v for the symmetric spatial boost A of frame fv. */
vec3 boost_apply(Frame fv, vec3 v)
{
    return vec3(tb_dot(fv.a0, v), tb_dot(fv.a1, v), tb_dot(fv.a2, v));
}

/* Lorentz transformation of a displacement (xyz, w = t) from S to S' (paper eq. 1) and
 * back (eq. 2), as cl/tb_relativity.h. */
vec4 object_from_camera_vec(Frame fv, vec4 e_camera, float c)
{
    vec3 x = boost_apply(fv, e_camera.xyz) - (c * e_camera.w) * fv.gbeta;
    float t = fv.gamma * e_camera.w - tb_dot(fv.gbeta, e_camera.xyz) / c;
    return vec4(x, t);
}

vec4 camera_from_object_vec(Frame fv, vec4 e_object, float c)
{
    vec3 x = boost_apply(fv, e_object.xyz) + (c * e_object.w) * fv.gbeta;
    float t = fv.gamma * e_object.w + tb_dot(fv.gbeta, e_object.xyz) / c;
    return vec4(x, t);
}

/* Events: the same about the frame's origin event (FrameView.offset). */
vec4 object_from_camera(Frame fv, vec4 e_camera, float c)
{
    return object_from_camera_vec(fv, e_camera, c) - fv.offset;
}

/* The T-Buffer's order of hit distances s as 32 bits (S_HI - clamp(bits(s))): the larger,
 * the smaller s and the later the emission time t = t_from - s/c, exact and one-to-one for
 * 2^-62 <= s <= 2^62. visibility.frag's depth (the inverted compare) and resolve.frag's
 * choice between a drawn key and a merged hit. */
#define S_LO 0x20800000u    /* bits of 2^-62 */
#define S_HI 0x5E800000u    /* bits of 2^62 */
uint hit_order(uint bits) { return S_HI - clamp(bits, S_LO, S_HI); }

/* a x + b y + c + e r at pixel (x, y), in raster.cl's order of operations (form16) */
float pixel_form(vec4 f, float x, float y, float r)
{
    return f.x * x + (f.y * y + f.z) + f.w * r;
}

/* The exact test of cl/raster.cl at the pixel (x, y), r = |p(x, y)|: whether the backward
 * light ray meets the flat triangle in front of the camera (three edge signs, the hit
 * distance s = num r / den > 0), and s. The fragment stage's (visibility.frag) and the
 * desktop's trim of small boxes (setup.comp), which must agree bit for bit. */
bool exact_hit(vec4 edge0, vec4 edge1, vec4 edge2, vec4 den, float num, float x, float y,
               float r, out float s)
{
    float e0 = pixel_form(edge0, x, y, r), e1 = pixel_form(edge1, x, y, r);
    float e2 = pixel_form(edge2, x, y, r);
    s = num * r / pixel_form(den, x, y, r);
    return e0 >= 0.0 && e1 >= 0.0 && e2 >= 0.0 && s > 0.0;
}

/* r = |p(x, y)| at the pixel (x, y), as raster.cl's row_r */
float pixel_r(float x, float y)
{
    vec3 row = u_p00 + y * u_py;
    float dx = row.x + x * u_px.x, dy = row.y + x * u_px.y, dz = row.z + x * u_px.z;
    return sqrt(dx * dx + dy * dy + dz * dz);
}
