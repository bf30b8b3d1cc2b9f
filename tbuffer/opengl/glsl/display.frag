/* The viewer's in-browser mode: the 8-bit preview of the resolve pass's colour on the
 * page's canvas, as tbuffer/image.py preview_rgb8 makes the PNG of `tbuffer render`
 * (non-finite values 0, times 2^stops, Reinhard L/(1+L) on luminance where asked, the
 * sRGB curve of clipped values). The canvas's row 0 is the image's bottom row. */
uniform sampler2D u_colour;
uniform float u_scale;          /* 2^stops */
uniform int u_reinhard;

layout(location = 0) out vec4 o_rgb;

float finite_or_zero(float x)
{
    return (isnan(x) || isinf(x)) ? 0.0 : x;
}

float srgb_encode(float x)
{
    x = clamp(x, 0.0, 1.0);
    return x <= 0.0031308 ? 12.92 * x : 1.055 * pow(x, 1.0 / 2.4) - 0.055;
}

void main()
{
    ivec2 p = ivec2(gl_FragCoord.xy);
    vec3 c = texelFetch(u_colour, ivec2(p.x, int(u_size.y) - 1 - p.y), 0).rgb;
    vec3 rgb = vec3(finite_or_zero(c.r), finite_or_zero(c.g), finite_or_zero(c.b)) * u_scale;
    if (u_reinhard != 0) {
        float lum = dot(rgb, vec3(0.2126, 0.7152, 0.0722));
        rgb *= lum > 0.0 ? 1.0 / (1.0 + lum) : 1.0;
    }
    o_rgb = vec4(srgb_encode(rgb.r), srgb_encode(rgb.g), srgb_encode(rgb.b), 1.0);
}
