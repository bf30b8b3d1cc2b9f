/* The resolve pass's other half: every pixel where nothing was written gets the
 * background's channels, as cl/resolve.cl store_background (the host draws it over every
 * pixel before the shaded pass; the page clears its targets to the same values). */
uniform vec3 u_background;

layout(location = 0) out vec4 o_colour;     /* rgb, w: D = 0 */
layout(location = 1) out uvec4 o_channels;  /* ID, OBJ (2^32 - 1), T = -inf, Z = +inf */

void main()
{
    o_colour = vec4(u_background, 0.0);
    o_channels = uvec4(0xFFFFFFFFu, 0xFFFFFFFFu, 0xFF800000u, 0x7F800000u);
}
