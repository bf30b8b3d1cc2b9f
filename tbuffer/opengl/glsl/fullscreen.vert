/* One triangle over the whole viewport (the resolve pass), at window depth 0: the depth
 * test GL_LESS passes it where the visibility pass wrote a depth (> 0). */
void main()
{
    vec2 corner = vec2(float((gl_VertexID & 1) << 2), float((gl_VertexID & 2) << 1));
    gl_Position = vec4(corner - 1.0, -1.0, 1.0);
}
