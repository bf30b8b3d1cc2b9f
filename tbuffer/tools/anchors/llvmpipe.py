"""Mesa llvmpipe's classical frame (issue 27): what a user would pick for plain,
non-relativistic rasterization on a CPU.

OpenGL 3.3 core through EGL and moderngl (Mesa's llvmpipe on a machine without a GPU),
its rasterizer threads set by LP_NUM_THREADS (read when Mesa loads, so only before the
process's first EGL context). The same triangles (`tbuffer.geometry.build_geometry`'s
v0, v1, v2 in their rest frames: the classical image, beta = 0), camera and pixels:

- clip coordinates from `camera.basis()`: x = (p - camera) . right / (tan_half_fov aspect),
  y = (p - camera) . up / tan_half_fov, w = (p - camera) . forward, so that window pixel
  (x, y) is the T-Buffer's pixel (x, H - 1 - y) sampled at its centre; near and far planes
  bracket the triangles' depths (float32 depth buffer);
- depth test; back faces culled on closed (outward-wound) surfaces only (they are drawn
  first, with culling), the open triangles after, without;
- the fragment writes its triangle index + 1 (gl_PrimitiveID + the draw's first) into an
  R32UI colour target, no shading.

A frame is clear + the two draws + glFinish (ctx.finish()), timed on the host.

API: `Llvmpipe(scene, threads=2)` then `.frame() -> seconds`, `.ids() -> (H, W) uint32
triangle index or 0xFFFFFFFF`; `llvmpipe_available() -> (bool, reason)`.
"""
from __future__ import annotations

import os
import time

import numpy as np

from ...errors import TBufferError

NO_TRIANGLE = 0xFFFFFFFF

VERTEX_SHADER = """
#version 330
uniform vec3 camera;
uniform mat3 axes;        // rows: right / (tan_half_fov aspect), up / tan_half_fov, forward
uniform vec2 depth_map;   // z_clip = depth_map.x * w + depth_map.y
in vec3 position;
void main() {
    vec3 v = axes * (position - camera);
    gl_Position = vec4(v.x, v.y, depth_map.x * v.z + depth_map.y, v.z);
}
"""
FRAGMENT_SHADER = """
#version 330
uniform uint first;
out uint triangle;
void main() { triangle = uint(gl_PrimitiveID) + first + 1u; }
"""

_CONTEXT = None


def _context(threads: int):
    """The process's one standalone EGL context (LP_NUM_THREADS set before Mesa loads)."""
    global _CONTEXT
    if _CONTEXT is None:
        os.environ.setdefault("LP_NUM_THREADS", str(threads))
        try:
            import moderngl
        except ImportError as e:
            raise TBufferError(f"llvmpipe: moderngl not importable ({e})") from None
        try:
            _CONTEXT = moderngl.create_standalone_context(backend="egl", require=330)
        except Exception as e:             # moderngl raises plain Exceptions for EGL failures
            raise TBufferError(f"llvmpipe: no EGL OpenGL 3.3 context ({e}); on Debian: "
                               "apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri") from None
    return _CONTEXT


def llvmpipe_available(threads: int = 2) -> tuple[bool, str]:
    """(True, '') where an EGL context opens; else (False, the reason)."""
    try:
        _context(threads)
    except TBufferError as e:
        return False, str(e)
    return True, ""


class Llvmpipe:
    """The scene's triangles on the GPU context (Mesa llvmpipe on a CPU) and its camera."""

    def __init__(self, scene, threads: int = 2):
        import moderngl
        from ...geometry import build_geometry
        from ...opengl.renderer import make_current
        ctx = _context(threads)
        self.ctx, self._make_current = ctx, make_current
        make_current(ctx)
        self.renderer_name = ctx.info.get("GL_RENDERER", "?")
        self.threads = int(os.environ.get("LP_NUM_THREADS", threads))
        g = build_geometry(scene)
        self.triangles = int(len(g.v0))
        if self.triangles == 0:
            raise TBufferError("llvmpipe: the scene has no triangles")
        cam = scene.camera
        basis = cam.basis()
        self.width, self.height = int(cam.width), int(cam.height)
        limit = int(ctx.info.get("GL_MAX_VIEWPORT_DIMS", (16384, 16384))[0])
        if max(self.width, self.height) > limit:
            raise TBufferError(f"llvmpipe: {self.width}x{self.height} is past the viewport "
                               f"limit {limit}")
        t0 = time.perf_counter()
        # closed surfaces first (drawn with back-face culling), then the open triangles
        self.order = np.concatenate([np.flatnonzero(g.closed), np.flatnonzero(~g.closed)])
        self.closed_count = int(np.count_nonzero(g.closed))
        corners = np.stack([g.v0, g.v1, g.v2], axis=1)[self.order].astype(np.float32)
        position = np.asarray(cam.position, np.float64)
        depth = (corners.reshape(-1, 3).astype(np.float64) - position) @ basis.forward
        far = max(float(depth.max()) * 1.01, 1e-6)
        ahead = depth[depth > 0]
        near = max(float(ahead.min()) * 0.5 if ahead.size else far * 1e-6, far * 1e-6)
        self.program = ctx.program(vertex_shader=VERTEX_SHADER, fragment_shader=FRAGMENT_SHADER)
        th, aspect = basis.tan_half_fov, basis.aspect
        axes = np.stack([basis.right / (th * aspect), basis.up / th, basis.forward])
        self.program["camera"].value = tuple(float(c) for c in position)
        self.program["axes"].write(axes.T.astype(np.float32).tobytes())   # column-major
        self.program["depth_map"].value = ((far + near) / (far - near),
                                           -2.0 * far * near / (far - near))
        self.vbo = ctx.buffer(corners.tobytes())
        self.vao = ctx.vertex_array(self.program, [(self.vbo, "3f", "position")])
        self.color = ctx.renderbuffer((self.width, self.height), components=1, dtype="u4")
        self.depth = ctx.depth_renderbuffer((self.width, self.height))
        self.fbo = ctx.framebuffer(color_attachments=[self.color], depth_attachment=self.depth)
        self.upload_seconds = time.perf_counter() - t0
        self._moderngl = moderngl
        self.frame()                                 # compiles the shaders outside any frame

    @property
    def pixels(self) -> int:
        return self.width * self.height

    def _draw(self):
        mgl, ctx = self._moderngl, self.ctx
        self._make_current(ctx)                      # (a GLRenderer's may be current)
        self.fbo.use()
        ctx.viewport = (0, 0, self.width, self.height)
        self.fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
        ctx.enable(mgl.DEPTH_TEST)
        ctx.depth_func = "<"
        ctx.front_face = "ccw"
        ctx.cull_face = "back"
        if self.closed_count:
            ctx.enable(mgl.CULL_FACE)
            self.program["first"].value = 0
            self.vao.render(mgl.TRIANGLES, vertices=3 * self.closed_count, first=0)
        open_count = self.triangles - self.closed_count
        if open_count:
            ctx.disable(mgl.CULL_FACE)
            self.program["first"].value = self.closed_count
            self.vao.render(mgl.TRIANGLES, vertices=3 * open_count, first=3 * self.closed_count)

    def frame(self) -> float:
        """One classical frame: clear, draw, glFinish; its seconds."""
        t0 = time.perf_counter()
        self._draw()
        self.ctx.finish()
        return time.perf_counter() - t0

    def ids(self) -> np.ndarray:
        """The frame's triangle index per pixel (row 0 the image's top), NO_TRIANGLE where
        nothing is drawn."""
        self.frame()
        raw = np.frombuffer(self.fbo.read(components=1, dtype="u4"), np.uint32)
        drawn = raw.reshape(self.height, self.width)[::-1]
        out = np.full(drawn.shape, NO_TRIANGLE, np.uint32)
        hit = drawn != 0
        out[hit] = self.order[drawn[hit] - 1]
        return out

    def close(self):
        self._make_current(self.ctx)
        for obj in (self.vao, self.vbo, self.fbo, self.color, self.depth, self.program):
            obj.release()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
