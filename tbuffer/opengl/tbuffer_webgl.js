// The T-Buffer in the browser (issue 28, part 2; docs/opengl.md): the OpenGL back end's
// shaders (tbuffer/opengl/glsl, built by tbuffer.opengl.shaders.webgl_programs) on WebGL2,
// for one frame given by tbuffer.opengl.webgl.frame_payload. The same stages as
// tbuffer/opengl/renderer.py: the point path of the visibility pass (each kept triangle a
// point over its bound, set up here in the script, tbufferSetupRows, as tb_setup.glsl does;
// the exact test per fragment; the emission time in a DEPTH_COMPONENT32F buffer compared
// GL_GREATER; here in the script too, tbufferVisibility, its keys and depth uploaded),
// then the background (clears) and the resolve over the covered tiles, and
// the quad path where a bound is wider than a point (the setup by transform feedback, then
// a quad or a dilated triangle per instance). tbufferFrameSetup below is the per-frame
// setup, for a page that renders frames of its own.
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
    // a canvas that keeps its drawing buffer lets show() redraw the changed tiles only
    this.preserved = !!gl.getContextAttributes().preserveDrawingBuffer;
    // A CPU WebGL (SwiftShader, llvmpipe) pays per point and per fragment far more than the
    // script's setup and exact test cost; a GPU's rasterizer does not: there the setup and
    // the visibility pass stay in the shaders, the paper's hardware T-Buffer.
    const info = gl.getExtension("WEBGL_debug_renderer_info");
    this.rasterizer = String(gl.getParameter(info ? info.UNMASKED_RENDERER_WEBGL : gl.RENDERER));
    this.softwareGL = /swiftshader|llvmpipe|softpipe|software/i.test(this.rasterizer);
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
    const bytes = tbufferBytes(desc.data);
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

  // A frame's R8 tile texture (one byte a tile: 255 marked) from marks.
  writeTiles(texture, marks) {
    const gl = this.gl, f = this.frame;
    gl.bindTexture(gl.TEXTURE_2D, texture);
    gl.pixelStorei(gl.UNPACK_ALIGNMENT, 1);
    gl.texSubImage2D(gl.TEXTURE_2D, 0, 0, 0, f.columns, f.rows, gl.RED, gl.UNSIGNED_BYTE, marks);
    gl.pixelStorei(gl.UNPACK_ALIGNMENT, 4);
  }

  // The two triangles of each marked tile (resolve_tiles.vert, display_tiles.vert: vertices
  // 6k to 6k + 5 are tile k's), by a list of those tiles' vertices: SwiftShader's vertex
  // stage costs ~0.6 us a vertex, and an unmarked tile's six would only collapse.
  drawTiles(marks) {
    const gl = this.gl;
    if (!this.tileIndices || this.tileIndices.length < 6 * marks.length) {
      this.tileIndices = new Uint32Array(6 * marks.length);
      this.tileIndexBuffer = this.tileIndexBuffer || gl.createBuffer();
    }
    const list = this.tileIndices;
    let n = 0;
    for (let k = 0; k < marks.length; k++)
      if (marks[k]) for (let j = 0; j < 6; j++) list[n++] = 6 * k + j;
    if (!n) return;
    gl.bindVertexArray(this.vao);
    gl.bindBuffer(gl.ELEMENT_ARRAY_BUFFER, this.tileIndexBuffer);
    gl.bufferData(gl.ELEMENT_ARRAY_BUFFER, list.subarray(0, n), gl.STREAM_DRAW);
    gl.drawElements(gl.TRIANGLES, n, gl.UNSIGNED_INT, 0);
  }

  // Every uniform of the payload the program has, and its samplers: u_<texture name>.
  // (Each program's locations are looked up once, and a uniform is set only where its
  // value changed since the program last had it: each WebGL call costs the page and the
  // GPU process a few microseconds, and most of the payload's uniforms never change.)
  use(name, uniforms, textures) {
    const gl = this.gl, p = this.programs[name];
    gl.useProgram(p);
    const at = p.tbLocations || (p.tbLocations = new Map()), last = p.tbValues || (p.tbValues = new Map());
    const location = (u) => {
      if (!at.has(u)) at.set(u, gl.getUniformLocation(p, u));
      return at.get(u);
    };
    for (const u in uniforms) {
      const loc = location(u);
      if (loc === null) continue;
      const [type, v] = uniforms[u], before = last.get(u);
      if (before && before.length === v.length && before.every((x, i) => Object.is(x, v[i]))) continue;
      last.set(u, Array.from(v));
      switch (type) {
        case "f": gl.uniform1f(loc, v[0]); break;
        case "i": gl.uniform1i(loc, v[0]); break;
        case "2f": case "2fv": gl.uniform2fv(loc, v); break;
        case "3f": case "3fv": gl.uniform3fv(loc, v); break;
        case "4f": case "4fv": gl.uniform4fv(loc, v); break;
        case "4iv": gl.uniform4iv(loc, v); break;
        default: throw new Error(`${u}: no uniform type ${type}`);
      }
    }
    let unit = 0;
    for (const t in textures) {
      const loc = location("u_" + t);
      if (loc === null) continue;
      gl.activeTexture(gl.TEXTURE0 + unit);
      gl.bindTexture(gl.TEXTURE_2D, textures[t]);
      if (last.get("u_" + t) !== unit) {
        gl.uniform1i(loc, unit);
        last.set("u_" + t, unit);
      }
      unit++;
    }
  }

  // The setup pass (glsl/setup.vert) into this.rows by transform feedback: a row of
  // SETUP_VARYINGS (29 floats) per triangle, the last triangle's first.
  setupPass(n, uniforms, textures) {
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
  }

  // The quad path (renderer.py _visibility): the setup pass, then one instance per
  // triangle reading its row (SETUP_VARYINGS' layout).
  quads(n, uniforms, textures) {
    const gl = this.gl, stride = 29 * 4;
    this.setupPass(n, uniforms, textures);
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
    // the records and frames as the script's setup reads them (tbufferSetupRows)
    this.records = new Float32Array(tbufferBytes(payload.textures.records.data).buffer);
    if (payload.textures.frames)
      this.frameRows = new Float32Array(tbufferBytes(payload.textures.frames.data).buffer);
    // false: the GLSL setup; default: in the script on a CPU WebGL only
    this.setupInScript = payload.setupInScript ?? this.softwareGL;
    // false: the kept rows drawn as points (glsl/visibility_rows.vert), trimmed unless
    // trimInScript is false; default: in the script on a CPU WebGL only
    this.visibilityInScript = payload.visibilityInScript ?? this.softwareGL;
    this.trimInScript = payload.trimInScript !== false;
  }

  // The point path with the setup in the script: one point per kept triangle from its row
  // (glsl/visibility_rows.vert), and with a tiled resolve, the tiles that some kept box
  // meets (a superset of those holding a key: the resolve's depth test keeps its pixels),
  // in place of the tiles pass. False, and nothing drawn, where a kept box is wider than
  // a point: the frame then takes the quad path.
  scriptPoints(uniforms, f) {
    const gl = this.gl, n = this.triangles;
    if (!this.rowData) this.rowData = new Float32Array(n * ROW_FLOATS);
    if (!this.mesh) this.mesh = tbufferMesh(this.records, n);
    const setup = tbufferSetupRows(this.mesh, this.frameRows, uniforms, this.rowData);
    if (setup.overflow) return false;
    if (this.visibilityInScript) {            // (the trim would test the same pixels again)
      this.scriptVisibility(uniforms, f, setup.kept);
      return true;
    }
    const kept = this.trimInScript ? tbufferTrimRows(this.rowData, setup.kept, uniforms) : setup.kept;
    if (this.tile) {
      const T = this.tile, columns = f.columns, marks = new Uint8Array(columns * f.rows);
      const box = this.rowData;                 // (x_lo, y_lo, x_hi + 1, y_hi + 1 at 16)
      for (let o = 16; o < kept * ROW_FLOATS; o += ROW_FLOATS) {
        const x1 = (box[o + 2] - 1) / T | 0, y1 = (box[o + 3] - 1) / T | 0;
        for (let y = box[o + 1] / T | 0; y <= y1; y++)
          for (let x = box[o] / T | 0; x <= x1; x++) marks[y * columns + x] = 255;
      }
      this.writeTiles(f.tiles, marks);
      this.marks = marks;
    }
    if (!this.rowBuffer) {
      this.rowBuffer = gl.createBuffer();
      this.rowVao = gl.createVertexArray();
      gl.bindVertexArray(this.rowVao);
      gl.bindBuffer(gl.ARRAY_BUFFER, this.rowBuffer);
      gl.bufferData(gl.ARRAY_BUFFER, this.rowData.byteLength, gl.DYNAMIC_DRAW);
      const p = this.programs.rows, stride = ROW_FLOATS * 4;
      for (const [name, size, offset] of [["a_edge0", 4, 0], ["a_edge1", 4, 16], ["a_edge2", 4, 32],
                                          ["a_den", 4, 48], ["a_box", 4, 64], ["a_num_tri", 2, 80]]) {
        const at = gl.getAttribLocation(p, name);
        gl.enableVertexAttribArray(at);
        gl.vertexAttribPointer(at, size, gl.FLOAT, false, stride, offset);
      }
      gl.bindVertexArray(this.vao);
    }
    gl.bindBuffer(gl.ARRAY_BUFFER, this.rowBuffer);
    gl.bufferSubData(gl.ARRAY_BUFFER, 0, this.rowData, 0, kept * ROW_FLOATS);
    gl.bindBuffer(gl.ARRAY_BUFFER, null);
    this.use("rows", uniforms, {});
    gl.bindVertexArray(this.rowVao);
    gl.drawArrays(gl.POINTS, 0, kept);
    gl.bindVertexArray(this.vao);
    return true;
  }

  // The visibility pass of the script's point path in the script too (tbufferVisibility:
  // the points' fragments, visibility.frag's test and the depth test), its keys and depth
  // uploaded over the rectangle the points reach (the targets were cleared: the rest is
  // empty), and the resolve's tiles those that hold a key.
  scriptVisibility(uniforms, f, kept) {
    const gl = this.gl, [W, H] = this.size;
    if (!this.vis || this.vis.width !== W || this.vis.height !== H)
      this.vis = tbufferVisibilityBuffers(W, H, this.tile);
    const v = this.vis;
    const [x0, y0, x1, y1] = this.reached = tbufferVisibility(this.rowData, kept, uniforms, v);
    if (x0 <= x1 && y0 <= y1) {
      // with tiles: the rectangle out to whole tiles, as the targets were not cleared
      const T = this.tile || 1, ux0 = x0 - x0 % T, uy0 = y0 - y0 % T;
      const w = Math.min(x1 - x1 % T + T, W) - ux0, h = Math.min(y1 - y1 % T + T, H) - uy0;
      gl.pixelStorei(gl.UNPACK_ROW_LENGTH, W);
      gl.bindTexture(gl.TEXTURE_2D, f.keys);
      gl.texSubImage2D(gl.TEXTURE_2D, 0, ux0, uy0, w, h, gl.RG_INTEGER, gl.UNSIGNED_INT,
                       v.keys, 2 * (uy0 * W + ux0));
      gl.bindTexture(gl.TEXTURE_2D, f.depth);
      gl.texSubImage2D(gl.TEXTURE_2D, 0, ux0, uy0, w, h, gl.DEPTH_COMPONENT, gl.FLOAT,
                       v.depth, uy0 * W + ux0);
      gl.pixelStorei(gl.UNPACK_ROW_LENGTH, 0);
      for (let y = y0; y <= y1; y++) {          // empty again for the next frame
        v.keys.fill(0, 2 * (y * W + x0), 2 * (y * W + x1 + 1));
        v.depthBits.fill(0, y * W + x0, y * W + x1 + 1);
      }
    }
    if (this.tile) {
      this.writeTiles(f.tiles, v.marks);
      this.marks = v.marks.slice();
      v.marks.fill(0);
    }
  }

  // The frames texture (F rows of 10 RGBA texels) from tbufferFrameSetup's rows.
  setFrames(rows, count) {
    const gl = this.gl;
    if (!this.textures.frames) this.textures.frames = gl.createTexture();
    gl.bindTexture(gl.TEXTURE_2D, this.textures.frames);
    gl.texImage2D(gl.TEXTURE_2D, 0, gl.RGBA32F, 10, count, 0, gl.RGBA, gl.FLOAT, rows);
    this.frameRows = rows;
    for (const k of [gl.TEXTURE_MIN_FILTER, gl.TEXTURE_MAG_FILTER])
      gl.texParameteri(gl.TEXTURE_2D, k, gl.NEAREST);
  }

  // The render targets and framebuffers of a W x H frame, made again when the size changes.
  targets(W, H) {
    const gl = this.gl;
    if (this.size && this.size[0] === W && this.size[1] === H) return this.frame;
    if (this.frame) {
      for (const t of ["keys", "depth", "colour", "channels", "tiles", "shownTiles"])
        if (this.frame[t]) gl.deleteTexture(this.frame[t]);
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
    this.shaded = null;                         // (new targets: every pixel to be cleared)
    return f;
  }

  // One frame of the loaded scene into the targets: the visibility pass (points, or quads
  // where a bound is wider than a point), then the background and resolve passes.
  draw(uniforms, W, H, doppler) {
    const gl = this.gl, f = this.targets(W, H), textures = this.textures;
    gl.bindFramebuffer(gl.FRAMEBUFFER, f.vis);
    gl.viewport(0, 0, W, H);
    gl.depthMask(true);                         // (a clear of depth obeys the mask)
    // (the script's visibility pass uploads keys and depth over every tile it marks, and
    // the tiled resolve reads no other; the quad path clears its own)
    if (!(this.triangles && this.setupInScript && this.visibilityInScript && this.tile)) {
      gl.clearBufferuiv(gl.COLOR, 0, [0, 0, 0, 0]);
      gl.clearBufferfv(gl.DEPTH, 0, [0]);
    }
    gl.bindVertexArray(this.vao);
    gl.enable(gl.DEPTH_TEST);
    gl.depthFunc(gl.GREATER);                   // the paper's inverted compare
    let tilesMarked = false;                    // (by the script's point path)
    this.marks = null;                          // its tiles (show)
    if (this.triangles && this.setupInScript) {
      tilesMarked = this.scriptPoints(uniforms, f);
      if (!tilesMarked)                         // a bound wider than a point
        this.quads(this.triangles, uniforms, textures);
    } else if (this.triangles) {
      this.use("points", uniforms, textures);
      gl.drawArrays(gl.POINTS, 0, this.triangles);
      const marker = new Uint32Array(4);
      gl.readPixels(0, 0, 1, 1, gl.RGBA_INTEGER, gl.UNSIGNED_INT, marker);
      if (marker[0] === 0xFFFFFFFF)             // a bound wider than a point
        this.quads(this.triangles, uniforms, textures);
    }
    const resolveTextures = Object.assign({keys: f.keys}, textures);
    if (this.tile && !tilesMarked) {
      gl.bindFramebuffer(gl.FRAMEBUFFER, f.tileFb);
      gl.viewport(0, 0, f.columns, f.rows);
      gl.disable(gl.DEPTH_TEST);
      this.use("tiles", uniforms, {keys: f.keys});
      gl.drawArrays(gl.TRIANGLES, 0, 3);
      gl.viewport(0, 0, W, H);
      gl.enable(gl.DEPTH_TEST);
    }
    if (this.tile) resolveTextures.tiles = f.tiles;
    gl.bindFramebuffer(gl.FRAMEBUFFER, f.res);
    gl.depthMask(false);
    // every pixel the background's (glsl/background.frag's values), by clears (SwiftShader
    // clears in a fraction of a full-screen pass) of the rectangle that the frame before
    // may have shaded (this.shaded; the whole image where not known): every other pixel
    // still holds the background
    const background = uniforms.u_background[1].join();
    if (this.shadedBackground !== background) this.shaded = null;
    const [sx0, sy0, sx1, sy1] = this.shaded || [0, 0, W - 1, H - 1];
    if (sx0 <= sx1 && sy0 <= sy1) {
      gl.enable(gl.SCISSOR_TEST);
      gl.scissor(sx0, sy0, sx1 - sx0 + 1, sy1 - sy0 + 1);
      gl.clearBufferfv(gl.COLOR, 0, [...uniforms.u_background[1], 0]);
      gl.clearBufferuiv(gl.COLOR, 1, BACKGROUND_CHANNELS);
      gl.disable(gl.SCISSOR_TEST);
    }
    this.shaded = tilesMarked && this.visibilityInScript ? this.reached : null;
    this.shadedBackground = background;
    const resolve = doppler ? "resolve_doppler" : "resolve";
    gl.depthFunc(gl.LESS);                      // a key written: shaded
    if (this.tile) {
      this.use(resolve + "_tiles", uniforms, resolveTextures);
      if (this.marks) this.drawTiles(this.marks);
      else gl.drawArrays(gl.TRIANGLES, 0, 6 * f.columns * f.rows);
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
  // On a canvas that keeps its drawing buffer, where the frame before was shown with the
  // same size and exposure and both frames' tiles are known (the script's point path),
  // only the tiles covered in either are drawn (glsl/display_tiles.vert): every other
  // pixel shows the background in both. (SwiftShader: the full preview costs about a
  // fifth of a frame.)
  show(scale, reinhard) {
    const gl = this.gl, [W, H] = this.size;
    if (gl.canvas.width !== W || gl.canvas.height !== H) [gl.canvas.width, gl.canvas.height] = [W, H];
    gl.bindFramebuffer(gl.FRAMEBUFFER, null);
    gl.viewport(0, 0, W, H);
    gl.disable(gl.DEPTH_TEST);
    const uniforms = {u_scale: ["f", [scale]], u_reinhard: ["i", [reinhard ? 1 : 0]],
                      u_size: ["2f", [W, H]]};
    const state = [W, H, scale, reinhard ? 1 : 0].join(), marks = this.marks, last = this.lastMarks;
    const partial = this.preserved && marks && last && this.shownState === state &&
                    last.length === marks.length;
    this.shownState = state;
    this.lastMarks = marks;
    if (!partial) {
      this.use("display", uniforms, {colour: this.frame.colour});
      gl.drawArrays(gl.TRIANGLES, 0, 3);
      return;
    }
    const tiles = new Uint8Array(marks.length), f = this.frame;
    for (let i = 0; i < marks.length; i++) tiles[i] = marks[i] | last[i];
    if (!f.shownTiles) f.shownTiles = this.target(gl.R8, f.columns, f.rows);
    this.writeTiles(f.shownTiles, tiles);
    this.use("display_tiles", uniforms, {colour: f.colour, tiles: f.shownTiles});
    this.drawTiles(tiles);
  }
}

// The point path's triangle setup in the page (tb_setup.glsl setup_triangle, less the
// dilated image the quad path draws), in float32: every operation of the GLSL, in its
// order, rounded by Math.fround (a double result of +, -, *, / or sqrt of floats, rounded
// once, is the float one). SwiftShader's vertex stage takes ~2 us a triangle for it (a
// CPU WebGL2 runs shaders on the CPU as well, far slower than script): here, the page's
// script does it, the dropped triangles never become primitives, and the points program
// (glsl/visibility_rows.vert) only places each point. tests/test_view_webgl.py holds the
// rows to the GLSL setup pass's (setup.vert by transform feedback) bit for bit.
// records: Float32Array, 16 floats a triangle (renderer.py triangle_rows); frames: the
// frames texture's rows (40 floats a frame); uniforms: the payload's. Writes the kept
// triangles' rows into out (ROW_FLOATS each: edge0, edge1, edge2, den, box, num, the
// triangle's index), the last triangle first (the draw order of the point path); returns
// {kept, overflow: a kept box wider than u_point_max (the frame takes the quad path)}.
const ROW_FLOATS = 22;
const f32 = Math.fround;
const dot3 = (ax, ay, az, bx, by, bz) => f32(f32(f32(ax * bx) + f32(ay * by)) + f32(az * bz));
// the camera's constants of a frame's setup (tbufferSetupRows), in a Float64Array
const SV = {p00: 0, px: 3, py: 6, forward: 9, right: 12, up: 15, to: 18, origin: 20, sample: 22};

// vertex_image: where the camera sees the rest-frame point at w from x'_from: pixel
// indices x, y and c = d.forward, into img[3 k], img[3 k + 1], img[3 k + 2]
function setupImage(img, k, fv, sv, wx, wy, wz) {
  const len = f32(Math.sqrt(dot3(wx, wy, wz, wx, wy, wz)));
  const nx = f32(wx / len), ny = f32(wy / len), nz = f32(wz / len);
  const bhx = fv[20], bhy = fv[21], bhz = fv[22];
  const kk = f32(f32(fv[19] - 1) * dot3(nx, ny, nz, bhx, bhy, bhz));
  const ex = f32(f32(nx + f32(kk * bhx)) - fv[16]), ey = f32(f32(ny + f32(kk * bhy)) - fv[17]),
        ez = f32(f32(nz + f32(kk * bhz)) - fv[18]);
  const ef = dot3(ex, ey, ez, sv[9], sv[10], sv[11]);
  const inv = f32(1 / Math.max(Math.abs(ef), SETUP_E30));
  img[3 * k] = f32(f32(f32(f32(dot3(ex, ey, ez, sv[12], sv[13], sv[14]) * inv) * sv[18]) + sv[20]) - sv[22]);
  img[3 * k + 1] = f32(sv[21] - f32(f32(dot3(ex, ey, ez, sv[15], sv[16], sv[17]) * inv) * sv[19]));
  img[3 * k + 2] = f32(ef / f32(Math.sqrt(dot3(ex, ey, ez, ex, ey, ez))));
}

// pixel_forms: the coefficients of m.(A p) + e r in the pixel, times sign, into out[o..o+3]
function setupForms(out, o, fv, sv, mx, my, mz, sign) {
  const ax = dot3(fv[4], fv[5], fv[6], mx, my, mz), ay = dot3(fv[8], fv[9], fv[10], mx, my, mz),
        az = dot3(fv[12], fv[13], fv[14], mx, my, mz);
  out[o] = sign * dot3(sv[3], sv[4], sv[5], ax, ay, az);
  out[o + 1] = sign * dot3(sv[6], sv[7], sv[8], ax, ay, az);
  out[o + 2] = sign * dot3(sv[0], sv[1], sv[2], ax, ay, az);
  out[o + 3] = sign * dot3(fv[16], fv[17], fv[18], mx, my, mz);
}

// Ids of keys of four 32-bit words, numbered in the order first seen (open addressing
// in typed arrays: a Map of string keys took seconds for a mesh of 60k triangles).
class TbufferIds {
  constructor(capacity) {
    let size = 2;
    while (size < 2 * capacity) size *= 2;
    this.slots = new Int32Array(size).fill(-1);
    this.mask = size - 1;
    this.keys = new Uint32Array(4 * capacity);
    this.count = 0;
  }

  id(a, b, c, d) {
    const keys = this.keys;
    // (murmur3's mixing: the low bits of a float's bits are often all 0)
    const mix = (h, word) => { h = Math.imul(h ^ word, 0xCC9E2D51); return Math.imul(h ^ (h >>> 15), 0x1B873593); };
    let h = mix(mix(mix(mix(0, a), b), c), d);
    h ^= h >>> 16;
    for (;; h++) {
      const slot = h & this.mask, id = this.slots[slot];
      if (id < 0) {
        const k = this.count++;
        keys[4 * k] = a; keys[4 * k + 1] = b; keys[4 * k + 2] = c; keys[4 * k + 3] = d;
        this.slots[slot] = k;
        return k;
      }
      if (keys[4 * id] === a && keys[4 * id + 1] === b && keys[4 * id + 2] === c && keys[4 * id + 3] === d)
        return id;
    }
  }
}

// The records' shared vertices and edges, for tbufferSetupRows: a vertex's image depends
// only on its position and frame, and so does an edge's form, up to its sign (edge_normal
// orders the ends by position, so that both triangles of an edge have exactly opposite
// forms): each is computed once a frame, not for each triangle that has it (a mesh's
// vertex has ~6, its edge 2). Vertices are the same where the bits of the position and
// the frame are. Also each triangle's normal (e1 x e2, which no frame changes).
function tbufferMesh(records, count) {
  const bits = new Uint32Array(records.buffer, records.byteOffset, records.length);
  const vertexOf = new Int32Array(3 * count), edgeOf = new Int32Array(3 * count);
  const edgeSign = new Int8Array(3 * count), normal = new Float32Array(3 * count);
  const vertexIds = new TbufferIds(3 * count), edgeIds = new TbufferIds(3 * count);
  for (let tri = 0, r = 0; tri < count; tri++, r += 16)
    for (let k = 0; k < 3; k++)
      vertexOf[3 * tri + k] = vertexIds.id(bits[r + 4 * k], bits[r + 4 * k + 1], bits[r + 4 * k + 2], bits[r + 3]);
  for (let tri = 0, r = 0; tri < count; tri++, r += 16) {
    // edge k joins vertices k + 1 and k + 2 (edge0: v1 v2, edge1: v2 v0, edge2: v0 v1),
    // its ends ordered by position: the form's sign flips where they were swapped
    for (let k = 0; k < 3; k++) {
      const qa = r + 4 * ((k + 1) % 3), qb = r + 4 * ((k + 2) % 3);
      const vax = records[qa], vay = records[qa + 1], vaz = records[qa + 2];
      const vbx = records[qb], vby = records[qb + 1], vbz = records[qb + 2];
      const swap = vax > vbx || (vax === vbx && (vay > vby || (vay === vby && vaz > vbz)));
      const ia = vertexOf[3 * tri + (k + 1) % 3], ib = vertexOf[3 * tri + (k + 2) % 3];
      edgeOf[3 * tri + k] = swap ? edgeIds.id(ib, ia, 0, 0) : edgeIds.id(ia, ib, 0, 0);
      edgeSign[3 * tri + k] = swap ? -1 : 1;
    }
    const e1x = f32(records[r + 4] - records[r]), e1y = f32(records[r + 5] - records[r + 1]),
          e1z = f32(records[r + 6] - records[r + 2]);
    const e2x = f32(records[r + 8] - records[r]), e2y = f32(records[r + 9] - records[r + 1]),
          e2z = f32(records[r + 10] - records[r + 2]);
    normal[3 * tri] = f32(f32(e1y * e2z) - f32(e1z * e2y));
    normal[3 * tri + 1] = f32(f32(e1z * e2x) - f32(e1x * e2z));
    normal[3 * tri + 2] = f32(f32(e1x * e2y) - f32(e1y * e2x));
  }
  const V = vertexIds.count, E = edgeIds.count;
  return {records, count, vertexOf, edgeOf, edgeSign, normal,
          vertices: new Float32Array(vertexIds.keys.buffer, 0, 4 * V),   // (bits: x y z, frame)
          ends: new Int32Array(edgeIds.keys.buffer, 0, 4 * E),          // (lo, hi, 0, 0)
          // a frame's values: w = v - x'_from, the image (x, y, c), the edge forms
          w: new Float32Array(3 * V), image: new Float32Array(3 * V),
          forms: new Float32Array(4 * E), stamp: 0, imageStamp: new Uint32Array(V),
          formStamp: new Uint32Array(E)};
}

const SETUP_E30 = f32(1e-30), SETUP_BOW = f32(1.0001), SETUP_GAMMA2 = f32(2e-6),
      SETUP_ROUNDING = f32(1e-5), SETUP_SMALL = f32(0.04), SETUP_C_MIN = f32(0.05),
      SETUP_MARGIN = f32(1.001), SETUP_MARGIN_ADD = f32(1e-6), SETUP_PIXEL_EPS = f32(0.05);

function tbufferSetupRows(mesh, frames, uniforms, out) {
  const u = (name) => uniforms[name][1];
  const [W, H] = u("u_size"), [tanx, tany] = u("u_tan"), [sx, sy] = u("u_sample");
  const sv = new Float64Array(24);
  sv.set(u("u_p00"), SV.p00); sv.set(u("u_px"), SV.px); sv.set(u("u_py"), SV.py);
  sv.set(u("u_forward"), SV.forward); sv.set(u("u_right"), SV.right); sv.set(u("u_up"), SV.up);
  const tox = f32(f32(0.5 * W) / tanx), toy = f32(f32(0.5 * H) / tany);
  sv.set([tox, toy], SV.to);
  sv.set([f32(0.5 * W), f32(f32(0.5 * H) - sy)], SV.origin);
  sv.set([sx, sy], SV.sample);
  const toLo = Math.min(tox, toy), toHi = Math.max(tox, toy), toLo2 = f32(toLo * toLo);
  const cullBack = u("u_cull_back")[0] !== 0, pointMax = u("u_point_max")[0];
  const frameRows = [];                 // x_from, A's rows, gamma beta, gamma, bhat, |beta|
  for (let k = 0; 40 * k < frames.length; k++) frameRows.push(frames.subarray(40 * k, 40 * k + 24));
  const {records, count, vertexOf, edgeOf, edgeSign, normal, vertices, ends, w, image, forms,
         imageStamp, formStamp} = mesh;
  const stamp = ++mesh.stamp;           // (this frame's images and forms: those stamped so)
  for (let i = 0, q = 0; q < vertices.length; i += 3, q += 4) {       // w = v - x'_from
    const fv = frameRows[vertices[q + 3]];
    if (fv === undefined) continue;     // (a frame left out: its triangles are dropped)
    w[i] = f32(vertices[q] - fv[0]); w[i + 1] = f32(vertices[q + 1] - fv[1]);
    w[i + 2] = f32(vertices[q + 2] - fv[2]);
  }
  const img = new Float64Array(9), vertexImage = (k, i, fv) => {
    if (imageStamp[i] !== stamp) {
      setupImage(image, i, fv, sv, w[3 * i], w[3 * i + 1], w[3 * i + 2]);
      imageStamp[i] = stamp;
    }
    img[3 * k] = image[3 * i]; img[3 * k + 1] = image[3 * i + 1]; img[3 * k + 2] = image[3 * i + 2];
  };
  // edge k's form into out[o..o+3], times sign (edge_normal: m = w_lo x (v_hi - v_lo))
  const edgeForm = (o, tri, k, fv, sign) => {
    const e = edgeOf[3 * tri + k], f = 4 * e;
    if (formStamp[e] !== stamp) {
      const lo = ends[4 * e], hi = ends[4 * e + 1];
      const px = w[3 * lo], py = w[3 * lo + 1], pz = w[3 * lo + 2];
      const dx = f32(vertices[4 * hi] - vertices[4 * lo]), dy = f32(vertices[4 * hi + 1] - vertices[4 * lo + 1]),
            dz = f32(vertices[4 * hi + 2] - vertices[4 * lo + 2]);
      setupForms(forms, f, fv, sv, f32(f32(py * dz) - f32(pz * dy)), f32(f32(pz * dx) - f32(px * dz)),
                 f32(f32(px * dy) - f32(py * dx)), 1);
      formStamp[e] = stamp;
    }
    const s = edgeSign[3 * tri + k] * sign;
    out[o] = s * forms[f]; out[o + 1] = s * forms[f + 1]; out[o + 2] = s * forms[f + 2];
    out[o + 3] = s * forms[f + 3];
  };
  let kept = 0, overflow = false, o = 0;
  for (let j = 0; j < count; j++) {
    const tri = count - 1 - j, r = 16 * tri;
    const fv = frameRows[records[r + 3]], flags = records[r + 11];
    if (fv === undefined) continue;
    const gamma = fv[19], speed = fv[23];
    const i0 = vertexOf[3 * tri];
    const num = dot3(normal[3 * tri], normal[3 * tri + 1], normal[3 * tri + 2],
                     w[3 * i0], w[3 * i0 + 1], w[3 * i0 + 2]);
    // dropped: edge-on or not finite, its frame left out, or a closed surface's back face
    if (!(num !== 0 && Number.isFinite(num) && speed >= 0 &&
          !(cullBack && (flags & 2) !== 0 && num > 0))) continue;
    // the conservative box of the curved image (select_lanes)
    vertexImage(0, i0, fv);
    vertexImage(1, vertexOf[3 * tri + 1], fv);
    vertexImage(2, vertexOf[3 * tri + 2], fv);
    const c0 = img[2], c1 = img[5], c2 = img[8];
    const oneSide = (c0 > 0 && c1 > 0 && c2 > 0) || (c0 < 0 && c1 < 0 && c2 < 0);
    let dx = f32(img[0] - img[3]), dy = f32(img[1] - img[4]);
    let l2 = f32(f32(f32(dx * dx) + f32(dy * dy)) + 0);
    dx = f32(img[3] - img[6]); dy = f32(img[4] - img[7]);
    l2 = Math.max(l2, f32(f32(f32(dx * dx) + f32(dy * dy)) + 0));
    dx = f32(img[6] - img[0]); dy = f32(img[7] - img[1]);
    l2 = f32(Math.max(l2, f32(f32(f32(dx * dx) + f32(dy * dy)) + 0)) / toLo2);
    const kappa = f32(speed * gamma);
    const h = f32(f32(f32(f32(f32(0.25 * kappa) * l2) * SETUP_BOW) + SETUP_ROUNDING) +
                  f32(f32(SETUP_GAMMA2 * gamma) * gamma));
    const cMin = f32(Math.min(Math.min(c0, c1), c2) - h);
    const small = oneSide && l2 < SETUP_SMALL && f32(f32(kappa * kappa) * l2) < 1;
    if (small && Math.max(Math.max(c0, c1), c2) < -h) continue;        // wholly behind
    let lox = 0, loy = 0, hix = W - 1, hiy = H - 1;
    if (small && cMin > SETUP_C_MIN) {                                  // bounded
      const margin = f32(f32(f32(f32(f32(h / f32(cMin * cMin)) * SETUP_MARGIN) + SETUP_MARGIN_ADD) *
                             toHi) + SETUP_PIXEL_EPS);
      lox = Math.max(f32(Math.min(Math.min(img[0], img[3]), img[6]) - margin), lox);
      loy = Math.max(f32(Math.min(Math.min(img[1], img[4]), img[7]) - margin), loy);
      hix = Math.min(f32(Math.max(Math.max(img[0], img[3]), img[6]) + margin), hix);
      hiy = Math.min(f32(Math.max(Math.max(img[1], img[4]), img[7]) + margin), hiy);
    }
    lox = Math.ceil(lox); loy = Math.ceil(loy); hix = Math.floor(hix); hiy = Math.floor(hiy);
    if (!(lox <= hix && loy <= hiy)) continue;                          // (NaN fails too)
    // the edge forms and the denominator, oriented by num
    const sign = num > 0 ? 1 : -1;
    edgeForm(o, tri, 0, fv, sign);
    edgeForm(o + 4, tri, 1, fv, sign);
    edgeForm(o + 8, tri, 2, fv, sign);
    setupForms(out, o + 12, fv, sv, normal[3 * tri], normal[3 * tri + 1], normal[3 * tri + 2], 1);
    out[o + 16] = lox; out[o + 17] = loy; out[o + 18] = hix + 1; out[o + 19] = hiy + 1;
    out[o + 20] = num; out[o + 21] = tri;
    o += ROW_FLOATS;
    kept += 1;
    if (Math.max(hix + 1 - lox, hiy + 1 - loy) + 0.5 > pointMax) overflow = true;
  }
  return {kept, overflow};
}

// glsl pixel_r over pixels x0..x1 of row y: r = |p00 + y py + x px| in float32, in the
// shader's order, into out from `at` on (the trim's and the visibility pass's r)
function pixelRRow(uniforms, y, x0, x1, out, at) {
  const [p00x, p00y, p00z] = uniforms.u_p00[1], [pxx, pxy, pxz] = uniforms.u_px[1],
        [pyx, pyy, pyz] = uniforms.u_py[1];
  const rx = f32(p00x + f32(y * pyx)), ry = f32(p00y + f32(y * pyy)), rz = f32(p00z + f32(y * pyz));
  for (let x = x0, p = at; x <= x1; x++, p++) {
    const dx = f32(rx + f32(x * pxx)), dy = f32(ry + f32(x * pxy)), dz = f32(rz + f32(x * pxz));
    out[p] = f32(Math.sqrt(dot3(dx, dy, dz, dx, dy, dz)));
  }
}

// The rows of tbufferSetupRows trimmed where the script can say exactly which pixels a
// triangle covers: for a box of at most TRIM_PIXELS pixel centres, the exact test of
// visibility.frag at each (in float32, its operations in order: pixel_r, pixel_form, the
// hit distance s), and the row dropped where none passes, or its box shrunk to those that
// do (the fragment stage still tests every pixel of the point; outside these it discards
// anyway). Fewer and smaller points for SwiftShader, whose cost is per point and per
// fragment. Compacts rows in place (order kept); returns how many are left.
const TRIM_PIXELS = 16;
const TRIM_R = new Float32Array(TRIM_PIXELS);
// pixel_form: a x + b y + c + e r of the form at rows[k..k+3], in its order of operations
const trimForm = (rows, k, x, y, r) =>
  f32(f32(f32(rows[k] * x) + f32(f32(rows[k + 1] * y) + rows[k + 2])) + f32(rows[k + 3] * r));
function tbufferTrimRows(rows, count, uniforms) {
  let left = 0;
  for (let o = 0; o < count * ROW_FLOATS; o += ROW_FLOATS) {
    const lox = rows[o + 16], loy = rows[o + 17], hix = rows[o + 18] - 1, hiy = rows[o + 19] - 1;
    let keep = true;
    if ((hix - lox + 1) * (hiy - loy + 1) <= TRIM_PIXELS) {
      let x0 = Infinity, y0 = Infinity, x1 = -Infinity, y1 = -Infinity;
      const num = rows[o + 20];
      for (let y = loy; y <= hiy; y++) {
        pixelRRow(uniforms, y, lox, hix, TRIM_R, 0);
        for (let x = lox; x <= hix; x++) {
          const r = TRIM_R[x - lox];
          if (trimForm(rows, o, x, y, r) >= 0 && trimForm(rows, o + 4, x, y, r) >= 0 &&
              trimForm(rows, o + 8, x, y, r) >= 0 && f32(f32(num * r) / trimForm(rows, o + 12, x, y, r)) > 0) {
            x0 = Math.min(x0, x); y0 = Math.min(y0, y); x1 = Math.max(x1, x); y1 = Math.max(y1, y);
          }
        }
      }
      keep = x0 <= x1;
      if (keep) {
        rows[o + 16] = x0; rows[o + 17] = y0; rows[o + 18] = x1 + 1; rows[o + 19] = y1 + 1;
      }
    }
    if (!keep) continue;
    if (left * ROW_FLOATS !== o) rows.copyWithin(left * ROW_FLOATS, o, o + ROW_FLOATS);
    left += 1;
  }
  return left;
}

// The visibility pass of the script's point path, in the script (SwiftShader's cost is
// per point and per fragment; here only the fragments' arithmetic): each row of
// tbufferSetupRows / tbufferTrimRows, in their order, at each pixel of its box (the
// conservative bound of the triangle's curved image, as cl/raster.cl and the quad path
// test it: the point glsl/visibility_rows.vert draws is the square about it, whose other
// pixels fail the exact test), visibility.frag's exact test in float32, its operations
// in order (pixel_r, pixel_form, s = num r / den), and the depth test GL_GREATER of its
// depth S_HI - clamp(bits(s)) + 2^23 (as bits: the order of the floats), the first drawn
// winning a tie. So the keys (triangle + 1, bits of s) and the depth are the GPU point
// pass's, bit for bit (tests/test_view_webgl.py). vis: tbufferVisibilityBuffers, zero
// where nothing was written; writes keys, depth bits and the tiles holding a key (marks:
// 255); returns the rectangle [x0, y0, x1, y1] the boxes reach (x0 > x1: none).
const VIS_S_LO = 0x20800000, VIS_S_HI = 0x5E800000;     // bits of 2^-62, 2^62
const VIS_FLOAT = new Float32Array(1), VIS_BITS = new Uint32Array(VIS_FLOAT.buffer);

function tbufferVisibilityBuffers(W, H, tile) {
  const depth = new Float32Array(W * H), columns = tile ? Math.ceil(W / tile) : 0;
  return {width: W, height: H, keys: new Uint32Array(2 * W * H), depth,
          depthBits: new Uint32Array(depth.buffer), r: new Float32Array(W * H),
          tile, columns, marks: tile ? new Uint8Array(columns * Math.ceil(H / tile)) : null};
}

function tbufferVisibility(rows, count, uniforms, vis) {
  const W = vis.width, keys = vis.keys, depth = vis.depthBits, rTable = vis.r;
  const marks = vis.marks, T = vis.tile, columns = vis.columns;
  // the rectangle the boxes reach (each within the image: tbufferSetupRows clips it)
  let bx0 = vis.width, by0 = vis.height, bx1 = -1, by1 = -1;
  for (let o = 0; o < count * ROW_FLOATS; o += ROW_FLOATS) {
    bx0 = Math.min(bx0, rows[o + 16]); by0 = Math.min(by0, rows[o + 17]);
    bx1 = Math.max(bx1, rows[o + 18] - 1); by1 = Math.max(by1, rows[o + 19] - 1);
  }
  for (let y = by0; y <= by1; y++)             // r over the rectangle
    pixelRRow(uniforms, y, bx0, bx1, rTable, y * W + bx0);
  for (let o = 0; o < count * ROW_FLOATS; o += ROW_FLOATS) {
    // (as integers: a float induction variable costs V8 a conversion at each index)
    const xa = rows[o + 16] | 0, ya = rows[o + 17] | 0, xb = (rows[o + 18] | 0) - 1, yb = (rows[o + 19] | 0) - 1;
    const a0 = rows[o], b0 = rows[o + 1], c0 = rows[o + 2], e0 = rows[o + 3];
    const a1 = rows[o + 4], b1 = rows[o + 5], c1 = rows[o + 6], e1 = rows[o + 7];
    const a2 = rows[o + 8], b2 = rows[o + 9], c2 = rows[o + 10], e2 = rows[o + 11];
    const ad = rows[o + 12], bd = rows[o + 13], cd = rows[o + 14], ed = rows[o + 15];
    const num = rows[o + 20], key = rows[o + 21] + 1;
    for (let y = ya; y <= yb; y++) {
      // pixel_form: f.x x + (f.y y + f.z) + f.w r, the part in y once a row
      const r0 = f32(f32(b0 * y) + c0), r1 = f32(f32(b1 * y) + c1), r2 = f32(f32(b2 * y) + c2),
            rd = f32(f32(bd * y) + cd);
      for (let x = xa, p = y * W + xa; x <= xb; x++, p++) {
        const r = rTable[p];
        if (!(f32(f32(f32(a0 * x) + r0) + f32(e0 * r)) >= 0)) continue;
        if (!(f32(f32(f32(a1 * x) + r1) + f32(e1 * r)) >= 0)) continue;
        if (!(f32(f32(f32(a2 * x) + r2) + f32(e2 * r)) >= 0)) continue;
        const s = f32(f32(num * r) / f32(f32(f32(ad * x) + rd) + f32(ed * r)));
        if (!(s > 0)) continue;
        VIS_FLOAT[0] = s;
        const bits = VIS_BITS[0];
        const d = VIS_S_HI - Math.min(Math.max(bits, VIS_S_LO), VIS_S_HI) + 0x00800000;
        if (d > depth[p]) {                     // GL_GREATER: the first drawn keeps a tie
          depth[p] = d;
          keys[2 * p] = key;
          keys[2 * p + 1] = bits;
          if (marks) marks[(y / T | 0) * columns + (x / T | 0)] = 255;
        }
      }
    }
  }
  return [bx0, by0, bx1, by1];
}

// The bytes of base64 text. (An index loop: Uint8Array.from with a map function walks the
// string's iterator, ~1 s for the spheres' 4 MB of records in Chromium, the loop ~60 ms.)
function tbufferBytes(base64) {
  const text = atob(base64), bytes = new Uint8Array(text.length);
  for (let i = 0; i < text.length; i++) bytes[i] = text.charCodeAt(i);
  return bytes;
}

// (base64 of an array's bytes, for a test driver)
function tbufferBase64(array) {
  const bytes = new Uint8Array(array.buffer, array.byteOffset, array.byteLength);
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
