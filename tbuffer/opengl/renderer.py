"""The T-Buffer through OpenGL: the same exact visibility as the OpenCL pipeline, on the
hardware rasterizer, and the same EXR channels.

Per imaging time: 1 setup (host: frame_setup's FrameView rows, as the OpenCL path) ->
2 visibility (glsl/visibility.vert/.frag: each triangle a quad over the conservative box of
its curved image, the exact backward-ray test per fragment, the emission-time order in the
depth buffer with the compare inverted) -> 3 resolve (glsl/resolve.frag: full-screen
shading from the same per-triangle records) -> read back. docs/opengl.md maps it onto the
paper's section 4.2.
"""
from __future__ import annotations

import time

import numpy as np

from ..camera import CameraBasis, imaging_times, subpixel_offsets
from ..checks import check_renderable
from ..errors import DeviceError, SceneError
from ..geometry import SceneGeometry, build_geometry, geometry_key
from ..image import BACKGROUND_ID, Image
from ..lights import light_rgb
from ..pipeline.constants import TB_CULL_BACK
from ..pipeline.frame_setup import pack_scene_frames
from ..scene import Scene
from .shaders import program_source

TEX_WIDTH = 4096          # texels per row of the row textures (WebGL2 guarantees 2048+)
BACKEND = "opengl"


def unsupported_features(scene: Scene, geometry: SceneGeometry | None = None) -> list[str]:
    """What `scene` asks for that this back end does not render yet (empty: none)."""
    r, cam = scene.render, scene.camera
    out = []
    if r.shadows:
        out.append("shadows (render.shadows)")
    if r.doppler:
        out.append("spectral Doppler colour (render.doppler)")
    translucent = (geometry.translucent_count if geometry is not None
                   else any(o.material.opacity < 1 for o in scene.objects))
    if translucent:
        out.append("translucent objects (opacity < 1: the A-Buffer)")
    return out


def check_supported(scene: Scene, geometry: SceneGeometry | None = None) -> None:
    """SceneError naming every feature of `scene` that the OpenGL back end lacks: it never
    renders without them."""
    missing = unsupported_features(scene, geometry)
    if missing:
        raise SceneError(f"{scene.source}: the opengl backend does not support "
                         f"{', '.join(missing)} yet; render with the default OpenCL backend")


def create_context():
    """A headless OpenGL context through EGL (moderngl), or DeviceError saying why not."""
    try:
        import moderngl
    except ImportError:
        raise DeviceError("the opengl backend needs the Python package 'moderngl' "
                          "(pip install 'tbuffer[opengl]') and EGL (Debian: libegl1 "
                          "libegl-mesa0 libgl1-mesa-dri)") from None
    try:
        ctx = moderngl.create_standalone_context(backend="egl")
    except Exception as e:                          # (moderngl raises plain Exceptions)
        msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise DeviceError(f"the opengl backend could not create an EGL context ({msg}); "
                          "install EGL and a driver (Debian: libegl1 libegl-mesa0 "
                          "libgl1-mesa-dri)") from None
    if ctx.version_code < 430:
        raise DeviceError(f"the opengl backend needs OpenGL 4.3 (GLSL ES 3.00 shaders), "
                          f"the driver has {ctx.info['GL_VERSION']}")
    return ctx


def row_texture_data(rows: np.ndarray, width: int = TEX_WIDTH) -> tuple[np.ndarray, tuple]:
    """(N, 4) float32 rows laid out TEX_WIDTH a texture row (row i at (i % W, i // W)):
    (padded data, (width, height)); at least one texel."""
    rows = np.asarray(rows, np.float32).reshape(-1, 4)
    n = max(len(rows), 1)
    w = min(width, n)
    h = -(-n // w)
    out = np.zeros((h * w, 4), np.float32)
    out[:len(rows)] = rows
    return out, (w, h)


def triangle_rows(geometry: SceneGeometry, flags: np.ndarray) -> np.ndarray:
    """(4 T, 4) float32: per triangle v0 (w: frame), v1 (w: object), v2 (w: flags), the unit
    normal (w: its shading row, -1: flat). Small integers are exact in float32 (and a
    float texture never sees int bits, which a driver may flush as denormals)."""
    from ..pipeline.renderer import triangle_records
    rec = triangle_records(geometry)
    out = np.zeros((geometry.triangle_count, 4, 4), np.float32)
    out[:, 0, :3], out[:, 1, :3], out[:, 2, :3] = rec["v0"][:, :3], rec["v1"][:, :3], rec["v2"][:, :3]
    out[:, 3, :3] = rec["normal"][:, :3]
    out[:, 0, 3] = geometry.frame_index
    out[:, 1, 3] = geometry.obj_index
    out[:, 2, 3] = flags
    out[:, 3, 3] = geometry.shading_index
    return out.reshape(-1, 4)


def shading_rows(geometry: SceneGeometry) -> np.ndarray:
    """(5 K, 4) float32 per TriShading row (cl/tb_types.h): n0, n1, n2 (w: u), tex_v (w:
    smooth), material (xyz: factor, w: texture index as a float, -1: none)."""
    from ..pipeline.renderer import triangle_shading
    k = len(geometry.corner_normals)
    rec = triangle_shading(geometry)[:max(k, 1)]
    out = np.stack([rec[m] for m in ("n0", "n1", "n2", "tex_v", "material")], axis=1)
    out = out.astype(np.float32)
    out[:k, 4, 3] = geometry.texture if k else 0
    return out.reshape(-1, 4)


def frame_rows(frames: np.ndarray) -> np.ndarray:
    """(F, 7, 4) float32 of FrameView records (frame_setup.pack_frames): x_from, a0, a1,
    a2, gbeta, bhat, offset (glsl/tb_common.glsl frame_at)."""
    return np.stack([frames[m] for m in ("x_from", "a0", "a1", "a2", "gbeta", "bhat", "offset")],
                    axis=1).astype(np.float32)


class GLRenderer:
    """T-Buffer renderer on OpenGL (EGL, headless): render(scene) -> Image, as Renderer's."""

    backend = BACKEND

    def __init__(self, context=None):
        self.ctx = context or create_context()
        self._programs: dict = {}
        self._textures: dict = {}
        self._fbos: dict = {}
        self.geometry_key = None
        self._geometry: SceneGeometry | None = None
        max_size = self.ctx.info["GL_MAX_TEXTURE_SIZE"]
        self.tex_width = min(TEX_WIDTH, max_size)
        self.max_rows = max_size
        self.batch_device = self.device_name

    @property
    def device_name(self) -> str:
        """The GL renderer and version: 'llvmpipe (LLVM 15.0.6, 256 bits) (OpenGL 4.5 ...)'."""
        info = self.ctx.info
        return f"{info['GL_RENDERER']} (OpenGL {info['GL_VERSION']})"

    # -- programs and textures ------------------------------------------------------------

    def _program(self, vertex: str, fragment: str, **defines):
        defines = {"TB_TEX_WIDTH": self.tex_width, **defines}
        key = (vertex, fragment, tuple(sorted(defines.items())))
        if key not in self._programs:
            try:
                self._programs[key] = self.ctx.program(
                    vertex_shader=program_source(vertex, defines),
                    fragment_shader=program_source(fragment, defines))
            except Exception as e:
                raise DeviceError(f"the opengl backend's shaders {vertex}/{fragment} did not "
                                  f"build on {self.device_name}: {e}") from None
        return self._programs[key]

    def _rows_texture(self, name: str, rows: np.ndarray):
        data, (w, h) = row_texture_data(rows, self.tex_width)
        if h > self.max_rows:
            raise DeviceError(f"{name}: {len(rows)} rows exceed the driver's texture size "
                              f"({self.tex_width} x {self.max_rows})")
        return self._texture(name, (w, h), data)

    def _texture(self, name: str, size, data: np.ndarray, components: int = 4, dtype="f4"):
        old = self._textures.get(name)
        if old is not None and old.size == tuple(size):
            old.write(np.ascontiguousarray(data).tobytes())
            return old
        if old is not None:
            old.release()
        import moderngl
        tex = self.ctx.texture(tuple(size), components, np.ascontiguousarray(data).tobytes(),
                               dtype=dtype)
        tex.filter = (moderngl.NEAREST, moderngl.NEAREST)
        tex.repeat_x = tex.repeat_y = False
        self._textures[name] = tex
        return tex

    def _framebuffers(self, width: int, height: int):
        """The visibility pass's key texture (RG32UI: triangle + 1, bits of s) and depth
        (32F), and the resolve pass's colour texture (RGBA32F: rgb, D), kept per size."""
        key = (width, height)
        if key not in self._fbos:
            for fbos in self._fbos.values():
                for obj in fbos:
                    obj.release()
            self._fbos.clear()
            ctx = self.ctx
            keys = ctx.texture((width, height), 2, dtype="u4")
            depth = ctx.depth_texture((width, height))
            float_depth(depth, width, height)
            colour = ctx.texture((width, height), 4, dtype="f4")
            vis = ctx.framebuffer(color_attachments=[keys], depth_attachment=depth)
            # resolve shares the depth: its full-screen triangle at depth 0 passes the
            # early depth test (GL_LESS) only where a key was written, so the shading runs on
            # the covered pixels alone (llvmpipe runs both sides of a branch)
            res = ctx.framebuffer(color_attachments=[colour], depth_attachment=depth)
            self._fbos[key] = (keys, depth, colour, vis, res)
        return self._fbos[key]

    # -- the stages -------------------------------------------------------------------------

    def prepare(self, scene: Scene) -> SceneGeometry:
        """Build the scene's triangles and upload them (skipped while the objects are
        unchanged)."""
        key = geometry_key(scene)
        if key != self.geometry_key:
            from ..pipeline.renderer import texture_buffers, triangle_flags
            geometry = build_geometry(scene)
            flags = triangle_flags(geometry)
            self._rows_texture("records", triangle_rows(geometry, flags))
            colours = np.zeros((len(geometry.color), 4), np.float32)
            colours[:, :3] = geometry.color
            self._rows_texture("colors", colours)
            self._rows_texture("shading", shading_rows(geometry))
            texels, infos = texture_buffers(geometry)
            self._rows_texture("texels", texels)
            self._texture_info = np.stack([infos["first"], infos["width"], infos["height"],
                                           np.zeros(len(infos), np.int32)], axis=1).astype(np.int32)
            self._geometry, self.geometry_key = geometry, key
        return self._geometry

    def render(self, scene: Scene) -> Image:
        """Render `scene`, as Renderer.render: with shutter > 0 RGB averages the imaging-time
        samples, with render.spp = N each imaging time is N passes at sub-pixel positions
        (tbuffer.camera.subpixel_offsets) and one more at the pixel centres of the latest
        time gives T, Z, ID, OBJ and D. SceneError for the features this back end lacks
        (check_supported)."""
        t_start = time.perf_counter()
        check_supported(scene)                          # before any geometry is built
        geometry = self.prepare(scene)
        check_supported(scene, geometry)
        check_renderable(scene, geometry)
        cam = scene.camera
        basis = cam.basis()
        times = imaging_times(cam)
        spp = scene.render.spp
        passes = [(ti, tuple(o)) for ti in range(len(times))
                  for o in subpixel_offsets(cam, spp, ti)]
        if spp > 1:
            passes.append((len(times) - 1, None))
        timings = {"setup": 0.0, "tbuffer": 0.0, "shading": 0.0, "channels": 0.0}
        rgb_sum = None
        for ti, offset in passes:
            t_from = float(times[ti])
            key, colour = self._render_pass(scene, geometry, basis, t_from,
                                            offset or (0.5, 0.5), timings)
            if offset is None:                      # the channels' pass
                continue
            if len(passes) == 1:
                rgb_sum = colour[..., :3]
            elif rgb_sum is None:
                rgb_sum = colour[..., :3].astype(np.float64)
            else:
                rgb_sum += colour[..., :3]
        t0 = time.perf_counter()
        rgb = rgb_sum if len(passes) == 1 else (rgb_sum / (len(times) * spp)).astype(np.float32)
        img = self._image(scene, geometry, t_from, key, colour, rgb)
        img.info.update({"samples": len(times), "spp": spp,
                         "imaging_times": [float(t) for t in times]})
        timings["channels"] += time.perf_counter() - t0
        timings["total"] = time.perf_counter() - t_start
        img.timings.update(timings)
        return img

    def _render_pass(self, scene, geometry, basis, t_from, sample, timings):
        """One imaging time at one sub-pixel position (sample: in the pixel, (0.5, 0.5) its
        centre): returns the read-backs key (H, W, 2) uint32 and colour (H, W, 4) float32."""
        t0 = time.perf_counter()
        frames = pack_scene_frames(scene, basis, t_from)
        self._frames, self._sample_grid = frames, (basis, sample)
        self._texture("frames", (7, len(frames)), frame_rows(frames))
        t1 = time.perf_counter()
        keys_tex, _, colour_tex, vis_fbo, res_fbo = self._framebuffers(basis.width, basis.height)
        self._visibility(scene, geometry, basis, sample, vis_fbo)
        self.ctx.finish()
        t2 = time.perf_counter()
        self._resolve(scene, basis, sample, t_from, keys_tex, res_fbo)
        W, H = basis.width, basis.height
        key = np.frombuffer(vis_fbo.read(components=2, dtype="u4", attachment=0),
                            np.uint32).reshape(H, W, 2)
        colour = np.frombuffer(res_fbo.read(components=4, dtype="f4", attachment=0),
                               np.float32).reshape(H, W, 4)
        t3 = time.perf_counter()
        timings["setup"] += t1 - t0
        timings["tbuffer"] += t2 - t1
        timings["shading"] += t3 - t2
        return key, colour

    def _view_uniforms(self, prog, basis: CameraBasis, sample):
        """The View's pixel grid through `sample` of each pixel (frame_setup.pack_view)."""
        ox, oy = sample[0] - 0.5, sample[1] - 0.5
        p00 = basis.p00 + ox * basis.px + oy * basis.py if ox or oy else basis.p00
        values = {"u_p00": p00, "u_sample": sample, "u_px": basis.px, "u_py": basis.py,
                  "u_size": (basis.width, basis.height),
                  "u_forward": basis.forward, "u_right": basis.right, "u_up": basis.up,
                  "u_tan": (basis.tan_half_fov * basis.aspect, basis.tan_half_fov)}
        for name, v in values.items():
            set_uniform(prog, name, tuple(float(x) for x in np.asarray(v, np.float32).ravel()))

    def _bind(self, prog, textures: dict):
        for unit, (uniform, name) in enumerate(textures.items()):
            tex = self._textures[name] if isinstance(name, str) else name
            tex.use(location=unit)
            set_uniform(prog, uniform, unit)

    def _visibility(self, scene, geometry, basis, sample, fbo):
        import moderngl
        ctx = self.ctx
        fbo.use()
        fbo.viewport = (0, 0, basis.width, basis.height)
        fbo.color_mask = (True, True, False, False)
        fbo.clear(0.0, 0.0, 0.0, 0.0, depth=0.0)
        n = geometry.triangle_count
        if not n:
            return
        prog = self._program("visibility.vert", "visibility.frag")
        self._view_uniforms(prog, basis, sample)
        set_uniform(prog, "u_triangles", n)
        set_uniform(prog, "u_cull_back", 1)
        self._bind(prog, {"u_records": "records", "u_frames": "frames"})
        ctx.disable(moderngl.CULL_FACE | moderngl.BLEND)
        ctx.enable(moderngl.DEPTH_TEST)
        ctx.depth_func = ">"            # the paper's inverted compare: the later emission wins
        vao = self._vao(prog)
        vao.render(moderngl.TRIANGLE_STRIP, vertices=4, instances=n)
        ctx.disable(moderngl.DEPTH_TEST)

    def _vao(self, prog):
        cache = self.__dict__.setdefault("_vaos", {})
        if id(prog) not in cache:
            cache[id(prog)] = self.ctx.vertex_array(prog, [])
        return cache[id(prog)]

    def _resolve(self, scene, basis, sample, t_from, keys_tex, fbo):
        import moderngl
        lights = scene.lights
        prog = self._program("fullscreen.vert", "resolve.frag",
                             TB_TEXTURES=max(len(self._texture_info), 1),
                             TB_LIGHTS=max(len(lights), 1))
        self._view_uniforms(prog, basis, sample)
        self._bind(prog, {"u_keys": keys_tex, "u_records": "records", "u_frames": "frames",
                          "u_colors": "colors", "u_shading": "shading", "u_texels": "texels"})
        positions = np.zeros((max(len(lights), 1), 4), np.float32)
        intensity = np.zeros((max(len(lights), 1), 3), np.float32)
        for i, light in enumerate(lights):
            positions[i] = [*light.position, scene.frame_index(light.frame)]
            intensity[i] = light_rgb(light)
        write_uniform(prog, "u_light_position", positions)
        write_uniform(prog, "u_light_intensity", intensity)
        write_uniform(prog, "u_texture_info", self._texture_info)
        set_uniform(prog, "u_lights", len(lights))
        set_uniform(prog, "u_x_from", tuple(float(v) for v in
                                            np.float32([*basis.position, t_from])))
        set_uniform(prog, "u_c", float(scene.c))
        set_uniform(prog, "u_ambient", float(scene.render.ambient))
        set_uniform(prog, "u_lambert", int(scene.render.shading == "lambert"))
        set_uniform(prog, "u_background", tuple(float(v) for v in scene.render.background))
        fbo.depth_mask = False                  # (the clear too keeps the depth)
        fbo.use()
        fbo.viewport = (0, 0, basis.width, basis.height)
        background = scene.render.background
        fbo.clear(float(background[0]), float(background[1]), float(background[2]), 0.0)
        ctx = self.ctx
        ctx.disable(moderngl.BLEND)
        ctx.enable(moderngl.DEPTH_TEST)
        ctx.depth_func = "<"
        self._vao(prog).render(moderngl.TRIANGLES, vertices=3)
        ctx.disable(moderngl.DEPTH_TEST)

    def _image(self, scene, geometry, t_from, key, colour, rgb) -> Image:
        """The Image's channels from the read-backs of the pass at the pixel centres of the
        latest imaging time t_from: key (H, W, 2) uint32 (triangle + 1, bits of s), colour
        (H, W, 4) float32 (rgb, D); rgb (H, W, 3) the passes' average."""
        tri = key[..., 0].astype(np.int64) - 1
        covered = tri >= 0
        s = key[..., 1].view(np.float32)
        at = np.maximum(tri, 0)
        prim = np.where(covered, geometry.prim_id[at] if len(geometry.prim_id) else 0,
                        BACKGROUND_ID).astype(np.uint32)
        obj = np.where(covered, geometry.obj_index[at] if len(geometry.obj_index) else 0,
                       BACKGROUND_ID).astype(np.uint32)
        s_precise = precise_distances(geometry, self._frames, self._sample_grid, tri, s)
        z = np.where(covered, s_precise, np.inf).astype(np.float32)
        t = np.where(covered, t_from - s_precise / scene.c, -np.inf).astype(np.float32)
        info = {"renderer": "tbuffer", "backend": BACKEND, "device": self.device_name,
                "scene": scene.name, "triangles": geometry.triangle_count,
                "polygons": geometry.polygons, "degenerate_skipped": geometry.degenerate,
                "samples": 1, "spp": 1, "imaging_times": [float(t_from)]}
        return Image(rgb=np.ascontiguousarray(rgb, np.float32), t=t, z=z, prim_id=prim,
                     obj_id=obj, timings={}, info=info,
                     extra={"D": np.ascontiguousarray(colour[..., 3])})


def precise_distances(geometry: SceneGeometry, frames: np.ndarray, grid, tri: np.ndarray,
                      s: np.ndarray) -> np.ndarray:
    """(H, W) float64 hit distances of the visible triangles `tri` (-1: none), recomputed
    in double as cl/tb_precise.h precise_hit_distance does (the float-float imaging event
    and beta of each FrameView, the triangle's own vertices): the T and Z channels then
    match the OpenCL back end's, whose float32 raster distance is ill-conditioned when
    |D'| = 1/D is small. s: the visibility pass's float distances (kept where none)."""
    basis, sample = grid
    out = s.astype(np.float64)
    ys, xs = np.nonzero(tri >= 0)
    if not len(xs):
        return out
    k = tri[ys, xs]
    f = geometry.frame_index[k]
    ox, oy = sample[0] - 0.5, sample[1] - 0.5
    p00 = np.asarray(basis.p00, np.float64) + ox * basis.px + oy * basis.py if ox or oy \
        else basis.p00
    # the View's float32 pixel grid, in double (precise_view)
    p00, px, py = (np.asarray(v, np.float32).astype(np.float64) for v in (p00, basis.px, basis.py))
    d = p00 + xs[:, None] * px + ys[:, None] * py
    d /= np.sqrt((d * d).sum(axis=1))[:, None]
    beta = (frames["beta_hi"][:, :3].astype(np.float64) + frames["beta_lo"][:, :3])[f]
    x_from = (frames["x_from"][:, :3].astype(np.float64) + frames["x_from_lo"][:, :3])[f]
    speed2 = (beta * beta).sum(axis=1)
    gamma = 1.0 / np.sqrt(1.0 - speed2)
    with np.errstate(invalid="ignore", divide="ignore"):
        kk = np.where(speed2 > 0, (gamma - 1.0) * (d * beta).sum(axis=1) / speed2, 0.0)
    dir_object = d + (kk + gamma)[:, None] * beta
    a = geometry.v0[k].astype(np.float64)
    n = np.cross(geometry.v1[k] - a, geometry.v2[k] - a)
    with np.errstate(invalid="ignore", divide="ignore"):
        out[ys, xs] = (n * (a - x_from)).sum(axis=1) / (n * dir_object).sum(axis=1)
    return out


def float_depth(texture, width: int, height: int) -> None:
    """Give moderngl's depth texture (DEPTH_COMPONENT24) DEPTH_COMPONENT32F storage: the
    visibility pass's depth is a float that must keep every bit (WebGL2 has the format as
    it is). Through EGL's function lookup, on the context moderngl made current."""
    import ctypes
    egl = ctypes.CDLL("libEGL.so.1")
    egl.eglGetProcAddress.restype = ctypes.c_void_p
    egl.eglGetProcAddress.argtypes = [ctypes.c_char_p]
    u, i = ctypes.c_uint, ctypes.c_int

    def gl(name, *args):
        address = egl.eglGetProcAddress(name.encode())
        if not address:
            raise DeviceError(f"the opengl backend: EGL has no {name}")
        return ctypes.CFUNCTYPE(None, *args)(address)

    GL_TEXTURE_2D, GL_DEPTH_COMPONENT32F, GL_DEPTH_COMPONENT, GL_FLOAT = 0x0DE1, 0x8CAC, 0x1902, 0x1406
    gl("glBindTexture", u, u)(GL_TEXTURE_2D, texture.glo)
    gl("glTexImage2D", u, i, i, i, i, i, u, u, ctypes.c_void_p)(
        GL_TEXTURE_2D, 0, GL_DEPTH_COMPONENT32F, width, height, 0, GL_DEPTH_COMPONENT,
        GL_FLOAT, None)
    gl("glBindTexture", u, u)(GL_TEXTURE_2D, 0)


def set_uniform(prog, name: str, value) -> None:
    """prog[name] = value, where the compiler kept the uniform (it drops unused ones)."""
    try:
        prog[name].value = value
    except KeyError:
        pass


def write_uniform(prog, name: str, array: np.ndarray) -> None:
    """An array uniform from its packed rows (float32 or int32)."""
    try:
        u = prog[name]
    except KeyError:
        return
    u.write(np.ascontiguousarray(array).tobytes()[:u.array_length * u.dimension * 4])
