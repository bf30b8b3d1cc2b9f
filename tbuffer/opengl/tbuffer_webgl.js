// The T-Buffer in the browser (issue 28, part 2; docs/opengl.md): the OpenGL back end's
// shaders (tbuffer/opengl/glsl, built by tbuffer.opengl.shaders.webgl_programs) on WebGL2,
// for one frame given by tbuffer.opengl.webgl.frame_payload. The same stages as
// tbuffer/opengl/renderer.py: the point path of the visibility pass (a vertex per triangle
// sets it up and draws a point over its bound; the exact test per fragment; the emission
// time in a DEPTH_COMPONENT32F buffer compared GL_GREATER), then the background and resolve
// passes, and the quad path where a bound is wider than a point (the setup by transform
// feedback, then a quad or a dilated triangle per instance). tbufferFrameSetup below is the
// per-frame setup, for a page that renders frames of its own.
"use strict";

// ID, OBJ (2^32 - 1), bits of T = -inf and Z = +inf where nothing was hit (background.frag)
const BACKGROUND_CHANNELS = new Uint32Array([0xFFFFFFFF, 0xFFFFFFFF, 0xFF800000, 0x7F800000]);

class TBufferGL {
  // options: more WebGL context attributes (the viewer keeps its drawing buffer, to read
  // the canvas back)
  constructor(canvas, options) {
    const gl = canvas.getContext("webgl2", Object.assign({antialias: false}, options));
    if (!gl) throw new Error("no WebGL2");
    if (!gl.getExtension("EXT_color_buffer_float"))
      throw new Error("no EXT_color_buffer_float (float render targets)");
    this.gl = gl;
    this.programs = {};
    this.vao = gl.createVertexArray();          // no attributes: the shaders fetch
  }

  build(programs) {
    const gl = this.gl;
    for (const [name, [vs, fs, varyings]] of Object.entries(programs)) {
      const p = gl.createProgram();
      for (const [type, src] of [[gl.VERTEX_SHADER, vs], [gl.FRAGMENT_SHADER, fs]]) {
        const s = gl.createShader(type);
        gl.shaderSource(s, src);
        gl.compileShader(s);
        if (!gl.getShaderParameter(s, gl.COMPILE_STATUS))
          throw new Error(`${name}: ${gl.getShaderInfoLog(s)}`);
        gl.attachShader(p, s);
      }
      if (varyings.length) gl.transformFeedbackVaryings(p, varyings, gl.INTERLEAVED_ATTRIBS);
      gl.linkProgram(p);
      if (!gl.getProgramParameter(p, gl.LINK_STATUS))
        throw new Error(`${name}: ${gl.getProgramInfoLog(p)}`);
      this.programs[name] = p;
    }
  }

  texture(desc) {
    const gl = this.gl, t = gl.createTexture();
    const bytes = Uint8Array.from(atob(desc.data), (c) => c.charCodeAt(0));
    gl.bindTexture(gl.TEXTURE_2D, t);
    if (desc.kind === "u32x1")
      gl.texImage2D(gl.TEXTURE_2D, 0, gl.R32UI, desc.width, desc.height, 0, gl.RED_INTEGER,
                    gl.UNSIGNED_INT, new Uint32Array(bytes.buffer));
    else
      gl.texImage2D(gl.TEXTURE_2D, 0, gl.RGBA32F, desc.width, desc.height, 0, gl.RGBA,
                    gl.FLOAT, new Float32Array(bytes.buffer));
    for (const k of [gl.TEXTURE_MIN_FILTER, gl.TEXTURE_MAG_FILTER])
      gl.texParameteri(gl.TEXTURE_2D, k, gl.NEAREST);
    return t;
  }

  target(internal, width, height) {
    const gl = this.gl, t = gl.createTexture();
    gl.bindTexture(gl.TEXTURE_2D, t);
    gl.texStorage2D(gl.TEXTURE_2D, 1, internal, width, height);
    for (const k of [gl.TEXTURE_MIN_FILTER, gl.TEXTURE_MAG_FILTER])
      gl.texParameteri(gl.TEXTURE_2D, k, gl.NEAREST);
    return t;
  }

  // Every uniform of the payload the program has, and its samplers: u_<texture name>.
  use(name, uniforms, textures) {
    const gl = this.gl, p = this.programs[name];
    gl.useProgram(p);
    for (const [u, [type, v]] of Object.entries(uniforms)) {
      const at = gl.getUniformLocation(p, u);
      if (at === null) continue;
      ({f: () => gl.uniform1f(at, v[0]), i: () => gl.uniform1i(at, v[0]),
        "2f": () => gl.uniform2fv(at, v), "3f": () => gl.uniform3fv(at, v),
        "4f": () => gl.uniform4fv(at, v), "2fv": () => gl.uniform2fv(at, v),
        "3fv": () => gl.uniform3fv(at, v), "4fv": () => gl.uniform4fv(at, v),
        "4iv": () => gl.uniform4iv(at, v)})[type]();
    }
    let unit = 0;
    for (const [t, tex] of Object.entries(textures)) {
      const at = gl.getUniformLocation(p, "u_" + t);
      if (at === null) continue;
      gl.activeTexture(gl.TEXTURE0 + unit);
      gl.bindTexture(gl.TEXTURE_2D, tex);
      gl.uniform1i(at, unit++);
    }
  }

  // The quad path (renderer.py _visibility): the setup pass into a buffer by transform
  // feedback, then one instance per triangle reading its row (SETUP_VARYINGS' layout).
  quads(n, uniforms, textures) {
    const gl = this.gl, stride = 29 * 4;
    if (!this.rows || this.rowsSize !== n * stride) {
      if (this.rows) gl.deleteBuffer(this.rows);
      this.rows = gl.createBuffer();
      gl.bindBuffer(gl.ARRAY_BUFFER, this.rows);
      gl.bufferData(gl.ARRAY_BUFFER, n * stride, gl.DYNAMIC_COPY);
      gl.bindBuffer(gl.ARRAY_BUFFER, null);
      this.rowsSize = n * stride;
    }
    this.use("setup", uniforms, textures);
    const tf = gl.createTransformFeedback();
    gl.bindTransformFeedback(gl.TRANSFORM_FEEDBACK, tf);
    gl.bindBufferBase(gl.TRANSFORM_FEEDBACK_BUFFER, 0, this.rows);
    gl.enable(gl.RASTERIZER_DISCARD);
    gl.beginTransformFeedback(gl.POINTS);
    gl.drawArrays(gl.POINTS, 0, n);
    gl.endTransformFeedback();
    gl.disable(gl.RASTERIZER_DISCARD);
    gl.bindBufferBase(gl.TRANSFORM_FEEDBACK_BUFFER, 0, null);
    gl.bindTransformFeedback(gl.TRANSFORM_FEEDBACK, null);
    gl.deleteTransformFeedback(tf);
    this.use("quads", uniforms, textures);
    const p = this.programs.quads, vao = gl.createVertexArray();
    gl.bindVertexArray(vao);
    gl.bindBuffer(gl.ARRAY_BUFFER, this.rows);
    for (const [name, size, offset] of [["a_edge0", 4, 0], ["a_edge1", 4, 16], ["a_edge2", 4, 32],
                                        ["a_den", 4, 48], ["a_box", 4, 64], ["a_num", 1, 80],
                                        ["a_corners", 4, 84], ["a_corner2", 4, 100]]) {
      const at = gl.getAttribLocation(p, name);
      if (at < 0) continue;
      gl.enableVertexAttribArray(at);
      gl.vertexAttribPointer(at, size, gl.FLOAT, false, stride, offset);
      gl.vertexAttribDivisor(at, 1);
    }
    gl.bindBuffer(gl.ARRAY_BUFFER, null);
    gl.clearBufferuiv(gl.COLOR, 0, [0, 0, 0, 0]);
    gl.clearBufferfv(gl.DEPTH, 0, [0]);
    // one cell of 6 vertices: visibility.vert's TB_TILE_GRID 1 (the box whole; the
    // desktop renderer's tile grid is not on the page yet)
    gl.drawArraysInstanced(gl.TRIANGLES, 0, 6, n);
    gl.bindVertexArray(this.vao);
    gl.deleteVertexArray(vao);
  }

  // The scene's part, once: the programs and the row textures of a payload.
  load(payload) {
    this.build(payload.programs);
    this.textures = {};
    for (const [name, desc] of Object.entries(payload.textures))
      this.textures[name] = this.texture(desc);
    this.triangles = payload.triangles;
    this.tile = payload.tile || 0;              // the tiled resolve, where the payload has it
  }

  // The frames texture (F rows of 10 RGBA texels) from tbufferFrameSetup's rows.
  setFrames(rows, count) {
    const gl = this.gl;
    if (!this.textures.frames) this.textures.frames = gl.createTexture();
    gl.bindTexture(gl.TEXTURE_2D, this.textures.frames);
    gl.texImage2D(gl.TEXTURE_2D, 0, gl.RGBA32F, 10, count, 0, gl.RGBA, gl.FLOAT, rows);
    for (const k of [gl.TEXTURE_MIN_FILTER, gl.TEXTURE_MAG_FILTER])
      gl.texParameteri(gl.TEXTURE_2D, k, gl.NEAREST);
  }

  // The render targets and framebuffers of a W x H frame, made again when the size changes.
  targets(W, H) {
    const gl = this.gl;
    if (this.size && this.size[0] === W && this.size[1] === H) return this.frame;
    if (this.frame) {
      for (const t of ["keys", "depth", "colour", "channels", "tiles"]) gl.deleteTexture(this.frame[t]);
      for (const b of ["vis", "res", "tileFb"]) gl.deleteFramebuffer(this.frame[b]);
    }
    const f = {keys: this.target(gl.RG32UI, W, H), depth: this.target(gl.DEPTH_COMPONENT32F, W, H),
               colour: this.target(gl.RGBA32F, W, H), channels: this.target(gl.RGBA32UI, W, H),
               vis: gl.createFramebuffer(), res: gl.createFramebuffer()};
    gl.bindFramebuffer(gl.FRAMEBUFFER, f.vis);
    gl.framebufferTexture2D(gl.FRAMEBUFFER, gl.COLOR_ATTACHMENT0, gl.TEXTURE_2D, f.keys, 0);
    gl.framebufferTexture2D(gl.FRAMEBUFFER, gl.DEPTH_ATTACHMENT, gl.TEXTURE_2D, f.depth, 0);
    gl.bindFramebuffer(gl.FRAMEBUFFER, f.res);
    gl.framebufferTexture2D(gl.FRAMEBUFFER, gl.COLOR_ATTACHMENT0, gl.TEXTURE_2D, f.colour, 0);
    gl.framebufferTexture2D(gl.FRAMEBUFFER, gl.COLOR_ATTACHMENT1, gl.TEXTURE_2D, f.channels, 0);
    gl.framebufferTexture2D(gl.FRAMEBUFFER, gl.DEPTH_ATTACHMENT, gl.TEXTURE_2D, f.depth, 0);
    gl.drawBuffers([gl.COLOR_ATTACHMENT0, gl.COLOR_ATTACHMENT1]);
    if (this.tile) {                            // the covered tiles (tiles.frag)
      f.columns = Math.ceil(W / this.tile);
      f.rows = Math.ceil(H / this.tile);
      f.tiles = this.target(gl.R8, f.columns, f.rows);
      f.tileFb = gl.createFramebuffer();
      gl.bindFramebuffer(gl.FRAMEBUFFER, f.tileFb);
      gl.framebufferTexture2D(gl.FRAMEBUFFER, gl.COLOR_ATTACHMENT0, gl.TEXTURE_2D, f.tiles, 0);
    }
    this.size = [W, H];
    this.frame = f;
    return f;
  }

  // One frame of the loaded scene into the targets: the visibility pass (points, or quads
  // where a bound is wider than a point), then the background and resolve passes.
  draw(uniforms, W, H, doppler) {
    const gl = this.gl, f = this.targets(W, H), textures = this.textures;
    gl.bindFramebuffer(gl.FRAMEBUFFER, f.vis);
    gl.viewport(0, 0, W, H);
    gl.depthMask(true);                         // (a clear of depth obeys the mask)
    gl.clearBufferuiv(gl.COLOR, 0, [0, 0, 0, 0]);
    gl.clearBufferfv(gl.DEPTH, 0, [0]);
    gl.bindVertexArray(this.vao);
    gl.enable(gl.DEPTH_TEST);
    gl.depthFunc(gl.GREATER);                   // the paper's inverted compare
    if (this.triangles) {
      this.use("points", uniforms, textures);
      gl.drawArrays(gl.POINTS, 0, this.triangles);
      const marker = new Uint32Array(4);
      gl.readPixels(0, 0, 1, 1, gl.RGBA_INTEGER, gl.UNSIGNED_INT, marker);
      if (marker[0] === 0xFFFFFFFF)             // a bound wider than a point
        this.quads(this.triangles, uniforms, textures);
    }
    const resolveTextures = Object.assign({keys: f.keys}, textures);
    if (this.tile) {
      gl.bindFramebuffer(gl.FRAMEBUFFER, f.tileFb);
      gl.viewport(0, 0, f.columns, f.rows);
      gl.disable(gl.DEPTH_TEST);
      this.use("tiles", uniforms, {keys: f.keys});
      gl.drawArrays(gl.TRIANGLES, 0, 3);
      gl.viewport(0, 0, W, H);
      gl.enable(gl.DEPTH_TEST);
      resolveTextures.tiles = f.tiles;
    }
    gl.bindFramebuffer(gl.FRAMEBUFFER, f.res);
    gl.depthMask(false);
    // every pixel the background's (glsl/background.frag's values), by clears: SwiftShader
    // clears in a fraction of a full-screen pass
    gl.clearBufferfv(gl.COLOR, 0, [...uniforms.u_background[1], 0]);
    gl.clearBufferuiv(gl.COLOR, 1, BACKGROUND_CHANNELS);
    const resolve = doppler ? "resolve_doppler" : "resolve";
    gl.depthFunc(gl.LESS);                      // a key written: shaded
    if (this.tile) {
      this.use(resolve + "_tiles", uniforms, resolveTextures);
      gl.drawArrays(gl.TRIANGLES, 0, 6 * f.columns * f.rows);
    } else {
      this.use(resolve, uniforms, resolveTextures);
      gl.drawArrays(gl.TRIANGLES, 0, 3);
    }
  }

  // The drawn frame: {colour: Float32Array (rgb, D), channels: Uint32Array (ID, OBJ, bits
  // of T and Z)}, W x H x 4 each, row 0 the image's top row. colourOnly: no channels.
  read(colourOnly) {
    const gl = this.gl, [W, H] = this.size;
    gl.bindFramebuffer(gl.FRAMEBUFFER, this.frame.res);
    const out = {colour: new Float32Array(W * H * 4)};
    gl.readBuffer(gl.COLOR_ATTACHMENT0);
    gl.readPixels(0, 0, W, H, gl.RGBA, gl.FLOAT, out.colour);
    if (!colourOnly) {
      out.channels = new Uint32Array(W * H * 4);
      gl.readBuffer(gl.COLOR_ATTACHMENT1);
      gl.readPixels(0, 0, W, H, gl.RGBA_INTEGER, gl.UNSIGNED_INT, out.channels);
    }
    return out;
  }

  // One frame of a payload (tbuffer.opengl.webgl.frame_payload), read back.
  render(payload) {
    this.load(payload);
    this.draw(payload.uniforms, payload.width, payload.height, payload.doppler);
    return this.read(false);
  }

  // The drawn frame's 8-bit preview on the canvas (glsl/display.frag; needs the payload's
  // "display" program): scale 2^stops, Reinhard or clipping.
  show(scale, reinhard) {
    const gl = this.gl, [W, H] = this.size;
    if (gl.canvas.width !== W || gl.canvas.height !== H) [gl.canvas.width, gl.canvas.height] = [W, H];
    gl.bindFramebuffer(gl.FRAMEBUFFER, null);
    gl.viewport(0, 0, W, H);
    gl.disable(gl.DEPTH_TEST);
    this.use("display", {u_scale: ["f", [scale]], u_reinhard: ["i", [reinhard ? 1 : 0]],
                         u_size: ["2f", [W, H]]}, {colour: this.frame.colour});
    gl.drawArrays(gl.TRIANGLES, 0, 3);
  }
}

// (base64 of an array's bytes, for a test driver)
function tbufferBase64(array) {
  const bytes = new Uint8Array(array.buffer);
  let s = "";
  for (let i = 0; i < bytes.length; i += 0x8000)
    s += String.fromCharCode.apply(null, bytes.subarray(i, i + 0x8000));
  return btoa(s);
}

// The per-frame setup in the page (tbuffer/pipeline/frame_setup.py pack_frames and the view
// uniforms of tbuffer/opengl/renderer.py view_uniform_values), so that orbiting, flying,
// scrubbing time and changing beta need no round trip: in double (JavaScript numbers),
// rounded to float32 as the host does. view: {c, camera: {position, look_at, up, fov,
// width, height, time}, frames: [{beta, origin, origin_time}]} (frame 0 the camera's).
// Returns {frames: Float32Array (F rows of 10 RGBA texels, renderer.py FRAME_MEMBERS),
// uniforms: the payload's view uniforms, u_x_from and u_t_from}.
function tbufferFrameSetup(view) {
  const f32 = Math.fround;
  const dot = (a, b) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
  const cross = (a, b) => [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2],
                           a[0] * b[1] - a[1] * b[0]];
  const unit = (a) => { const n = Math.sqrt(dot(a, a)); return a.map((v) => v / n); };
  const cam = view.camera, c = view.c, t_from = cam.time;
  const forward = unit(cam.look_at.map((v, i) => v - cam.position[i]));
  const right = unit(cross(forward, cam.up)), up = cross(right, forward);
  const th = Math.tan(cam.fov * Math.PI / 180 / 2), W = cam.width, H = cam.height, a = W / H;
  const p00 = forward.map((v, i) => v + (1 / W - 1) * th * a * right[i] + (1 - 1 / H) * th * up[i]);
  const vec = (v) => ["3f", v.map(f32)];
  const t_hi = f32(t_from);
  const uniforms = {
    u_p00: vec(p00), u_px: vec(right.map((v) => v * (2 * th * a / W))),
    u_py: vec(up.map((v) => v * (-2 * th / H))), u_size: ["2f", [W, H]],
    u_sample: ["2f", [0.5, 0.5]], u_forward: vec(forward), u_right: vec(right), u_up: vec(up),
    u_tan: ["2f", [f32(th * a), f32(th)]],
    u_x_from: ["4f", [...cam.position, t_from].map(f32)],
    u_t_from: ["2f", [t_hi, f32(t_from - t_hi)]],
  };
  const rows = new Float32Array(view.frames.length * 40);
  view.frames.forEach((fr, k) => {
    const b = fr.beta, speed2 = dot(b, b), speed = Math.sqrt(speed2);
    const g = 1 / Math.sqrt(1 - speed2);
    const A = [0, 1, 2].map((i) => [0, 1, 2].map((j) =>
      (i === j ? 1 : 0) + (speed2 > 0 ? (g - 1) / speed2 * b[i] * b[j] : 0)));
    // the imaging event in the frame's rest coordinates, about its origin event
    const o = fr.origin || [0, 0, 0], ot = fr.origin_time || 0;
    const x = cam.position.map((v, i) => v - o[i]), t = t_from - ot, xb = dot(x, b);
    const kk = speed2 > 0 ? (g - 1) / speed2 * xb : 0;
    const x_obj = x.map((v, i) => v + (kk - g * c * t) * b[i]);
    const t_obj = g * (t - xb / c);
    const offset = (fr.origin || fr.origin_time) ?
      [...[0, 1, 2].map((i) => dot(A[i], o) - g * c * b[i] * ot), -g * dot(b, o) / c + g * ot]
      : [0, 0, 0, 0];
    const x_from = [...x_obj, t_obj];
    const texels = [x_from, [...A[0], 0], [...A[1], 0], [...A[2], 0], [...b.map((v) => g * v), g],
                    [...b.map((v) => (speed > 0 ? v / speed : 0)), speed], offset,
                    x_from.map((v) => v - f32(v)), [...b, 0], [...b.map((v) => v - f32(v)), 0]];
    texels.forEach((tx, m) => rows.set(tx.map(f32), k * 40 + m * 4));
  });
  return {frames: rows, uniforms};
}
