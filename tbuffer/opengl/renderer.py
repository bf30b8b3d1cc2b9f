"""The T-Buffer through OpenGL: the same exact visibility as the OpenCL pipeline, on the
hardware rasterizer, and the same EXR channels.

Per imaging time: 1 frames (host: frame_setup's FrameView rows, as the OpenCL path) ->
2 triangle setup (edge functions and the conservative bound of each triangle's curved image:
on desktop GL 4.3+ the compacted point path's compute pass glsl/setup.comp, which also counts
each triangle's points and its reach; on the WebGL subset glsl/setup.vert by transform
feedback) -> 3 visibility (the compacted path: wide boxes' tiles in glsl/wide_tiles.comp,
then one draw of the kept points, glsl/visibility_compact.vert; the WebGL subset:
glsl/visibility.vert; both glsl/visibility.frag: the exact backward-ray test per fragment,
the emission-time order in the depth buffer with the compare inverted) -> 4 resolve
(glsl/resolve.frag and background.frag: shading from the same per-triangle records, and the
channels; on the compacted path only within the drawn bounds) -> read back. docs/opengl.md
maps it onto the paper's section 4.2.
"""
from __future__ import annotations

import ctypes
import math
import re
import sys
import time
from functools import lru_cache

import numpy as np

from ..camera import CameraBasis, exposure_times
from ..checks import check_camera_outside, check_frame_range
from ..errors import DeviceError, SceneError
from ..geometry import SceneGeometry
from ..image import Image
from ..pipeline.frame_setup import frame_events, frames_template, pack_frames
from ..pipeline.renderer import RANGE_REMEDY
from ..prepared import PreparedLights, PreparedScene, SceneCache
from ..scene import Scene
from .shaders import DESKTOP_HEADER, SETUP_VARYINGS, VERSION_HEADER, glsl_file, program_source

TEX_WIDTH = 4096          # texels per row of the row textures (WebGL2 guarantees 2048+)
TILE_GRID = 8             # tiles a side of a wide box's grid (tile_grid)
TILE_MIN = 64             # pixels: a wider box is drawn as tiles (glsl/visibility.vert)
PIXELS_PER_VERTEX = 15    # (tile_grid; measured on llvmpipe)
POINT_MAX = 64            # pixels: wider boxes take the quad path (visibility_points.vert)
POINT_BOX = 32            # pixels: the compacted point path draws a box this wide whole,
POINT_TILE = 64           # a wider one as quads over its tiles this wide, clipped to the
                          # edges' linear bounds (glsl/visibility_tiles.vert),
TRIM_PIXELS = 36          # a box of at most this many pixel centres trimmed to those its
                          # triangle covers (glsl/setup.comp trimmed_box)
ROW_VEC4S = 6             # a row of the compacted point path (glsl/tb_compact.glsl)
ROW_BYTES = ROW_VEC4S * 16
MERGE_HITS = 4            # a trimmed box where at most this many centres pass is merged
                          # (glsl/setup.comp), not drawn (renderer.py _merge_hits)
HIT_PIXEL_DEPTH = 0x00800000  # bits of the depth (2^-126) of a pixel with a merged hit:
                          # below the draw's (visibility.frag TB_DEPTH_LEAST), above 0
SCISSORED_PAIRS = 900     # (slot, tile) pairs in the renderer's frame before, at least, for a
                          # frame of quads drawn scissored (draw_scissored); else the clipped
                          # quads on the boxes' own grids in one draw. Built-in scenes at
                          # 128-512 px, both ways in one process (Zen 5, z5few): up to ~450
                          # pairs scissored cost 2-32% more (mean 15%: the grouping, the draw
                          # per block, the small boxes cut at the image's tiles), ~550-1400
                          # even (-6% .. +14%, mean +1%), from ~1500 on 2-22% less (mean 11%)
WIDE_BOX = 1 << 31        # setup.comp's flag on a wide box's count of tiles (tb_compact.glsl)
CLIP_DISTANCE0 = 0x3000   # GL_CLIP_DISTANCE0 (visibility_tiles.vert's three)
GROUP_SIZE = 64           # a compute pass's local size (setup.comp, pixel_r.comp)
WIDE_GROUP_SIZE = 8       # wide_tiles.comp's (a box a group, its tiles in a loop: llvmpipe
                          # runs a group 8 lanes at a time, each run with the box's loads)
MAX_GROUPS = 65535        # work groups a side of a dispatch (GL's least maximum)
MARKER = 0xFFFFFFFF       # the key of the point path's overflow marker (visibility.frag)
# the row textures (glsl TB_ROWS): images where a program is built with TB_IMAGES (_bind)
ROW_TEXTURES = frozenset(("u_records", "u_frames", "u_colors", "u_shading", "u_texels",
                          "u_table1d", "u_table2d", "u_material"))
PIXEL_R_UNIT = 1          # the image unit of the r of every pixel (visibility.frag TB_PIXEL_R)
MERGED_UNIT = 12          # resolve.frag's unit of the merged hits (TB_MERGED: past _bind's)
EXACT_FLOAT_INTS = 2**24  # object, frame and shading-row indices travel as float32
BACKEND = "opengl"


def unsupported_features(scene: Scene, geometry: SceneGeometry | None = None,
                         prepared: PreparedScene | None = None) -> list[str]:
    """What `scene` asks for that this back end does not render yet (empty: none); with
    its geometry or its PreparedScene, also what only the triangles tell."""
    r = scene.render
    out = []
    if r.shadows:
        out.append("shadows (render.shadows)")
    if prepared is not None:
        palettes = prepared.doppler.palettes if prepared.doppler is not None else None
    else:
        palettes = (doppler_palettes_of(scene, geometry)
                    if r.doppler and geometry is not None else None)
    if r.doppler and palettes is not None:
        out.append("spectral Doppler colour of textured or glTF base-coloured objects "
                   "(render.doppler with textures)")
    translucent = (prepared.translucent_count if prepared is not None
                   else geometry.translucent_count if geometry is not None
                   else any(o.material.opacity < 1 for o in scene.objects))
    if translucent:
        out.append("translucent objects (opacity < 1: the A-Buffer)")
    return out


def doppler_palettes_of(scene: Scene, geometry: SceneGeometry):
    """The scene's Doppler palettes (tbuffer/textures.py), None when it has none."""
    from ..textures import doppler_palettes
    palettes = doppler_palettes(scene, geometry)
    return palettes if palettes is not None and len(palettes) else None


def check_supported(scene: Scene, geometry: SceneGeometry | None = None,
                    prepared: PreparedScene | None = None) -> None:
    """SceneError naming every feature of `scene` that the OpenGL back end lacks: it never
    renders without them."""
    missing = unsupported_features(scene, geometry, prepared)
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


def make_current(ctx) -> None:
    """Make `ctx` the thread's current OpenGL context before working in it: a process may
    hold several (a second GLRenderer's, the llvmpipe anchor's), and each new one is made
    current when created, so without this a renderer would draw into another's context."""
    ctx.__enter__()                                 # (moderngl: eglMakeCurrent)


HEAP_TOP_PAD = 64 << 20   # bytes of freed heap glibc keeps (keep_freed_heap)
M_TOP_PAD = -2            # glibc's mallopt parameter (malloc.h)


def keep_freed_heap(ctx) -> bool:
    """On llvmpipe: ask glibc's malloc to keep HEAP_TOP_PAD of freed heap. llvmpipe
    allocates each frame's bins (~8 MB for the teapot at 512x512) and frees them when the
    frame is done; by default glibc hands the top of the heap back to the kernel, and the
    next frame page-faults it in again, zero-filled: a quarter of the visibility pass's CPU
    time. A process-wide malloc setting (RSS stays up to that much higher); nothing where
    the C library is not glibc. Returns whether it was set."""
    if "llvmpipe" not in ctx.info.get("GL_RENDERER", ""):
        return False
    try:
        return bool(ctypes.CDLL("libc.so.6").mallopt(M_TOP_PAD, HEAP_TOP_PAD))
    except (OSError, AttributeError):
        return False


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


FRAME_MEMBERS = ("x_from", "a0", "a1", "a2", "gbeta", "bhat", "offset", "x_from_lo", "beta_hi",
                 "beta_lo")


def frame_rows(frames: np.ndarray) -> np.ndarray:
    """(F, 10, 4) float32 of FrameView records (frame_setup.pack_frames), a texture row per
    frame (glsl/tb_common.glsl frame_at, resolve.frag precise_hit_distance)."""
    return np.stack([frames[m] for m in FRAME_MEMBERS], axis=1).astype(np.float32)


class GLRenderer:
    """T-Buffer renderer on OpenGL (EGL, headless): render(scene) -> Image, as Renderer's."""

    backend = BACKEND

    def __init__(self, context=None, webgl_subset: bool = False, compacted: bool | None = None):
        """webgl_subset: build every shader as GLSL ES 3.00, as a WebGL2 page would (the
        float hit distance for T and Z, no double): the check that the shaders keep to the
        browser's subset. compacted: the visibility pass's compacted point path (compute
        shaders, desktop GL 4.3; default: unless webgl_subset), else the page's point and
        quad paths; the same image either way."""
        self.webgl_subset = webgl_subset
        self.ctx = context or create_context()
        # the resolve pass's screening for the range checks (desktop: a storage buffer), as
        # the OpenCL resolve kernel's: it flags surface pixels with Z below this (twice the
        # last frame's bound: the first frame, +inf, flags them all)
        self.screens_range = not webgl_subset and self.ctx.version_code >= 430
        self._range_z = np.float32(np.inf)
        self._range_flag = None
        make_current(self.ctx)
        keep_freed_heap(self.ctx)
        self._programs: dict = {}
        self._textures: dict = {}
        self._fbos: dict = {}
        self._vaos: dict = {}            # (_vao, _point_vao)
        self._buffers: dict = {}         # (_storage)
        self._rows = None                # the setup pass's output (_setup_rows)
        self._pixel_r_key = None         # the view the pixel_r texture was made for
        self._view_kept = None           # (basis, sample, view_uniform_values: _view_values)
        self._arrays = ReadBackArrays()  # the read-backs' arrays, used again once free
        self.scenes = SceneCache()       # the model's work, kept while its keys are unchanged
        self.geometry_key = None
        self._geometry: SceneGeometry | None = None
        self._uploaded: PreparedScene | None = None
        self._doppler_key = None
        max_size = self.ctx.info["GL_MAX_TEXTURE_SIZE"]
        self.tex_width = min(TEX_WIDTH, max_size)
        self.max_rows = max_size
        # the point path's widest point (WebGL2 guarantees 1, browsers give 64 and more)
        widest = self.ctx.info.get("GL_POINT_SIZE_RANGE", (1, 1))[1]
        self.point_max = float(min(POINT_MAX, widest))
        self.point_box = int(min(POINT_BOX, widest - 1))      # (a box's point: + 0.5)
        self.point_tile = POINT_TILE                          # (quads: no size limit)
        # in a frame of quads, a tile drawn as one triangle within its scissor rectangle
        # (visibility_tiles.vert TB_SCISSORED), where GL selects one per vertex, when the
        # frame before drew at least scissored_pairs pairs (the grids are chosen before the
        # setup pass counts this frame's); a first frame as after many (a wide frame's gain,
        # the bars' ~3 ms, outweighs a small one's loss, ~0.3 ms)
        self.scissored_tiles = (
            not webgl_subset and self.ctx.info.get("GL_MAX_VIEWPORTS", 0) >= 16
            and "GL_ARB_shader_viewport_layer_array" in self.ctx.extensions)
        self.scissored_pairs = SCISSORED_PAIRS
        self._pairs_before = math.inf   # (the last frame's pairs; 0 after points)
        self._scissored = False         # (this frame's choice: _point_defines)
        self.trim_pixels = TRIM_PIXELS
        # the row textures read as images (TB_IMAGES) on desktop GL where the rasterizer is
        # llvmpipe, whose image loads cost fewer instructions than its texel fetches (a GPU
        # keeps its samplers, and its image units to the least GL 4.3 guarantees)
        llvmpipe = "llvmpipe" in self.ctx.info["GL_RENDERER"]
        self.row_images = not webgl_subset and llvmpipe
        # trimmed boxes of at most merge_hits passing centres merged on the host, not drawn:
        # only where the rasterizer runs on the host's own CPU (a GPU draws a point for less
        # than the hits' read-back and the keys' upload would cost)
        self.merge_singles = llvmpipe
        self.merge_hits = MERGE_HITS
        # of the last frame: per merged hit its triangle, bits of s, pixel (_merge_hits)
        self._singles = None
        self._merged_keys = None         # (best_hits' array, kept)
        # (any point size will do: where points are narrower, more boxes are wide, quads)
        self.compacted = (not webgl_subset and self.ctx.version_code >= 430 and
                          self.ctx.info.get("GL_MAX_VERTEX_SHADER_STORAGE_BLOCKS", 0) > 0
                          if compacted is None else compacted)
        self.batch_device = self.device_name

    @property
    def device_name(self) -> str:
        """The GL renderer and version: 'llvmpipe (LLVM 15.0.6, 256 bits) (OpenGL 4.5 ...)'."""
        info = self.ctx.info
        return f"{info['GL_RENDERER']} (OpenGL {info['GL_VERSION']})"

    # -- programs and textures ------------------------------------------------------------

    def _program(self, vertex: str, fragment: str | None, varyings=(), header=VERSION_HEADER,
                 **defines):
        """The program of glsl/<vertex> and glsl/<fragment> (None: a transform-feedback
        pass writing `varyings`), built once per set of defines."""
        defines = {"TB_TEX_WIDTH": self.tex_width, **defines}
        key = (vertex, fragment, tuple(varyings), header, tuple(sorted(defines.items())))
        if key not in self._programs:
            try:
                self._programs[key] = self.ctx.program(
                    vertex_shader=program_source(vertex, defines, header),
                    fragment_shader=program_source(fragment, defines, header) if fragment else None,
                    varyings=list(varyings))
            except Exception as e:
                raise DeviceError(f"the opengl backend's shaders {vertex}/{fragment} did not "
                                  f"build on {self.device_name}: {e}") from None
        return self._programs[key]

    def _compute(self, name: str, **defines):
        """The compute program of glsl/<name> (desktop GL 4.3), built once per set of defines."""
        defines = {"TB_TEX_WIDTH": self.tex_width, "TB_COMPUTE": 1,
                   **({"TB_IMAGES": 1} if self.row_images else {}),
                   "TB_GROUP_SIZE": GROUP_SIZE, **self._point_defines, **defines}
        key = (name, tuple(sorted(defines.items())))
        if key not in self._programs:
            try:
                self._programs[key] = self.ctx.compute_shader(
                    program_source(name, defines, DESKTOP_HEADER))
            except Exception as e:
                raise DeviceError(f"the opengl backend's shader {name} did not build on "
                                  f"{self.device_name}: {e}") from None
        return self._programs[key]

    def _storage(self, name: str, size: int, keep: int = 0):
        """A buffer of at least `size` bytes, kept (grown by doubling) between frames; when
        it grows, its first `keep` bytes are copied into the new one."""
        buffers = self._buffers
        old = buffers.get(name)
        if old is not None and old.size >= size:
            return old
        grown = max(size, 2 * old.size if old is not None else 0, 16)
        new = buffers[name] = self.ctx.buffer(reserve=grown)
        if old is not None:
            if keep:
                self.ctx.copy_buffer(new, old, keep)
            vaos = self._vaos
            for key in [k for k in vaos if id(old) in k[1:]]:   # (ids are reused)
                vaos.pop(key).release()
            old.release()
        return new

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
        (32F), the resolve pass's colour (RGBA32F: rgb, D) and channels (RGBA32UI: ID,
        OBJ, bits of T and Z), their framebuffers, and the merged hits' keys (RG32UI, as
        the key texture: _merge_hits), kept per size."""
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
            channels = ctx.texture((width, height), 4, dtype="u4")
            vis = ctx.framebuffer(color_attachments=[keys], depth_attachment=depth)
            # resolve shares the depth: its full-screen triangle at depth 0 passes the
            # early depth test (GL_LESS) only where a key was written, so the shading runs on
            # the covered pixels alone (llvmpipe runs both sides of a branch)
            res = ctx.framebuffer(color_attachments=[colour, channels], depth_attachment=depth)
            merged = ctx.texture((width, height), 2, dtype="u4")
            self._fbos[key] = (keys, depth, colour, channels, vis, res, merged)
        return self._fbos[key]

    # -- the stages -------------------------------------------------------------------------

    def prepare(self, scene: Scene) -> SceneGeometry:
        """Prepare `scene` (tbuffer.prepared.prepare, through this renderer's SceneCache) and
        upload it; returns its geometry (as Renderer.prepare)."""
        check_supported(scene)                          # before any geometry is built
        prepared = self.scenes.prepare(scene)
        self.upload(prepared)
        return prepared.geometry

    def upload(self, prepared: PreparedScene) -> None:
        """Put a prepared scene into textures and uniforms, once: its triangles while its
        geometry_key is unchanged, its Doppler tables while their key is, and the rows of
        its lights, Doppler view and frames' boosts. SceneError for the features this back
        end lacks (check_supported)."""
        make_current(self.ctx)
        if prepared is self._uploaded and prepared.geometry_key == self.geometry_key:
            return
        self._uploaded = None
        p = prepared
        check_supported(p.scene, prepared=p)
        if p.geometry_key != self.geometry_key:
            from ..pipeline.renderer import texture_buffers, triangle_flags
            geometry = p.geometry
            if max(geometry.triangle_count, len(geometry.color)) >= EXACT_FLOAT_INTS:
                raise DeviceError(f"{p.source}: the opengl backend takes fewer than 2^24 "
                                  f"triangles and objects (the scene has "
                                  f"{geometry.triangle_count} triangles)")
            flags = triangle_flags(geometry)
            self._rows_texture("records", triangle_rows(geometry, flags))
            ids, (w, h) = row_texture_data(np.zeros((geometry.triangle_count, 4)), self.tex_width)
            ids = np.zeros(w * h, np.uint32)
            ids[:geometry.triangle_count] = geometry.prim_id
            self._texture("prim_ids", (w, h), ids, components=1, dtype="u4")
            colours = np.zeros((len(geometry.color), 4), np.float32)
            colours[:, :3] = geometry.color
            self._rows_texture("colors", colours)
            self._rows_texture("shading", shading_rows(geometry))
            texels, infos = texture_buffers(geometry)
            self._rows_texture("texels", texels)
            self._texture_info = np.stack([infos["first"], infos["width"], infos["height"],
                                           np.zeros(len(infos), np.int32)], axis=1).astype(np.int32)
            self._geometry, self.geometry_key = geometry, p.geometry_key
            self._geometry_features = geometry_features(geometry)
        self._doppler_view = None
        if p.doppler is not None:
            d = p.doppler
            if d.key != self._doppler_key:
                self._rows_texture("table1d", d.tables.table1d)
                self._rows_texture("table2d", d.tables.table2d)
                material = np.zeros((len(d.tables.material_of_object), 4), np.float32)
                material[:, 0] = d.tables.material_of_object
                self._rows_texture("material", material)
                self._doppler_key = d.key
            self._doppler_view = doppler_view(d.tables, p.searchlight, d.xyz_to_rgb,
                                              d.light_table_row)
        self._light_uniforms = light_uniform_values(p.lights)
        self._resolve_features = resolve_features(self._geometry_features, p.lambert,
                                                  p.lights.frame)
        self._frames_template = frames_template(p.frame_beta, p.c, p.frame_origins)
        self._uploaded = prepared

    def render(self, scene: Scene | PreparedScene, imaging_time: float | None = None,
               preview: tuple | None = None) -> Image:
        """Render `scene` at its camera's time: prepare it (the model's work, kept while its
        parts' keys are unchanged: tbuffer/prepared.py) and render that frame. Given a
        PreparedScene, render its frame at imaging_time (render_frame). The interface of
        Renderer.render; preview: Image.preview makes it from RGB on the host."""
        t_start = time.perf_counter()
        if isinstance(scene, PreparedScene):
            return self.render_frame(scene, imaging_time, t_start)
        if imaging_time is not None:
            raise TypeError("imaging_time is for a prepared scene (set scene.camera.time)")
        check_supported(scene)                          # before any geometry is built
        return self.render_frame(self.scenes.prepare(scene), t_start=t_start)

    def render_frame(self, prepared: PreparedScene, imaging_time: float | None = None,
                     t_start: float | None = None) -> Image:
        """One frame of a prepared scene with the camera's exposure ending at imaging_time
        (default: the scene camera's time), as Renderer.render_frame: with shutter > 0 RGB
        averages the imaging-time samples, with render.spp = N each imaging time is N passes
        at sub-pixel positions (prepared.subpixel) and one more at the pixel centres of the
        latest time gives T, Z, ID, OBJ and D. Per frame the model is asked only what
        depends on the time (tbuffer/prepared.py), with the same checks as Renderer's: the
        camera outside every object, the numeric range."""
        t_start = time.perf_counter() if t_start is None else t_start
        self.upload(prepared)                           # (its context made current there)
        p = prepared
        t_camera = p.time if imaging_time is None else float(imaging_time)
        times = exposure_times(t_camera, p.shutter, p.samples, p.seed)
        check_camera_outside(p.scene, p.geometry, times, t_camera)
        passes = [(ti, tuple(o)) for ti in range(len(times)) for o in p.subpixel[ti]]
        if p.spp > 1:
            passes.append((len(times) - 1, None))
        timings = {"setup": 0.0, "tbuffer": 0.0, "shading": 0.0, "channels": 0.0}
        rgb_sum = None
        for ti, offset in passes:
            t_from = float(times[ti])
            key, colour = self._render_pass(p, t_from, offset or (0.5, 0.5), timings,
                                            channels=(ti, offset) == passes[-1])
            if offset is None or len(passes) == 1:  # (the channels' pass: unlit)
                continue
            if rgb_sum is None:
                rgb_sum = colour[..., :3].astype(np.float64)
            else:
                rgb_sum += colour[..., :3]
        t0 = time.perf_counter()
        rgb = colour[..., :3] if len(passes) == 1 else \
            (rgb_sum / (len(times) * p.spp)).astype(np.float32)
        img = self._image(p, t_from, key, colour, rgb)
        # the numeric range, as the OpenCL T-Buffer's (the same rasterization in float32),
        # the channels read only where the last pass's screening flagged a pixel
        screened = None if self._range_flag is None else (self._range_flag, self._range_z)
        z_bound = check_frame_range(p.scene, p.vertex_extents, times, img.t, img.z,
                                    img.obj_id, linear=False, remedy=RANGE_REMEDY,
                                    screened=screened)
        self._range_z = np.float32(min(2.0 * z_bound, np.finfo(np.float32).max))
        img.info.update({"samples": len(times), "spp": p.spp, "visibility_path": self.last_path,
                         "imaging_times": [float(t) for t in times]})
        timings["channels"] += time.perf_counter() - t0
        timings["total"] = time.perf_counter() - t_start
        img.timings.update(timings)
        return img

    def _render_pass(self, p: PreparedScene, t_from, sample, timings, channels=True):
        """One imaging time at one sub-pixel position (sample: in the pixel, (0.5, 0.5) its
        centre): returns the read-backs channels (H, W, 4) uint32 (ID, OBJ, bits of T and
        Z; None unless `channels`) and colour (H, W, 4) float32 (rgb, D)."""
        t0 = time.perf_counter()
        basis = p.basis
        events = frame_events(p.frame_motions, basis.position, t_from, p.c,
                              terms=p.camera_boost)
        frames = pack_frames(p.frame_beta, basis.position, t_from, p.c, origins=p.frame_origins,
                             template=self._frames_template, events=events)
        self._texture("frames", (len(FRAME_MEMBERS), len(frames)), frame_rows(frames))
        t1 = time.perf_counter()
        keys_tex, _, colour_tex, _, vis_fbo, res_fbo, merged = self._framebuffers(basis.width,
                                                                                 basis.height)
        self._visibility(p.triangle_count, basis, sample, vis_fbo, merged)
        self.ctx.finish()
        t2 = time.perf_counter()
        bounds = self.drawn_bounds
        self._resolve(p, sample, t_from, keys_tex, res_fbo, bounds, merged)
        colour = self._read_back(res_fbo, 0, bounds, basis, np.float32([*p.background, 0.0]))
        key = None
        if channels:
            key = self._read_back(res_fbo, 1, bounds, basis, BACKGROUND_CHANNELS)
            if self.screens_range and bounds is not None:
                import moderngl
                self.ctx.memory_barrier(moderngl.ALL_BARRIER_BITS)
                self._range_flag = np.frombuffer(self._storage("range_screen", 4).read(size=4),
                                                 np.uint32)
            elif self.screens_range:                    # (nothing shaded: nothing flagged)
                self._range_flag = np.zeros(1, np.uint32)
        t3 = time.perf_counter()
        timings["setup"] += t1 - t0
        timings["tbuffer"] += t2 - t1
        timings["shading"] += t3 - t2
        return key, colour

    def _read_back(self, fbo, attachment: int, bounds, basis, background) -> np.ndarray:
        """read_back into an array no Image holds (ReadBackArrays: the Image keeps views)."""
        entry, stale = self._arrays.take(attachment, (basis.height, basis.width), background)
        out = read_back(fbo, attachment, bounds, entry[0], stale, background)
        entry[2] = bounds                       # (what the next frame in it must clear)
        return out

    def _view_values(self, basis: CameraBasis, sample) -> dict:
        """view_uniform_values, kept for the last basis (frozen) and sample: a frame's
        passes set them four times."""
        sample = tuple(float(v) for v in sample)
        kept = self._view_kept
        if kept is None or kept[0] is not basis or kept[1] != sample:
            kept = self._view_kept = (basis, sample, view_uniform_values(basis, sample))
        return kept[2]

    def _view_uniforms(self, prog, basis: CameraBasis, sample):
        for name, v in self._view_values(basis, sample).items():
            set_uniform(prog, name, v)

    def _bind(self, prog, textures: dict, first_unit: int = 0, images: bool = False):
        """Bind prog's textures (uniform -> name in self._textures, or a texture) to units from
        first_unit on; images: a program built with TB_IMAGES, whose row textures (TB_ROWS:
        ROW_TEXTURES) are read-only images on image units of the same numbers."""
        for unit, (uniform, name) in enumerate(textures.items(), first_unit):
            tex = self._textures[name] if isinstance(name, str) else name
            if images and uniform in ROW_TEXTURES:
                tex.bind_to_image(unit, read=True, write=False)
            else:
                tex.use(location=unit)
            set_uniform(prog, uniform, unit)

    # The setup pass's row per triangle (glsl/setup.vert), as the visibility pass reads it
    SETUP_VARYINGS = SETUP_VARYINGS
    SETUP_FORMAT = "4f 4f 4f 4f 4f 1f 4f 4f/i"
    SETUP_ATTRIBUTES = ("a_edge0", "a_edge1", "a_edge2", "a_den", "a_box", "a_num", "a_corners",
                        "a_corner2")
    SETUP_BYTES = 29 * 4

    def _doppler_uniforms(self, p: PreparedScene, prog, images=False):
        """The prepared spectral tables (tbuffer/spectral.py: row textures, uploaded while
        their key is unchanged) and the DopplerView as uniforms."""
        tables = p.doppler.tables
        dv = self._doppler_view
        write_uniform(prog, "u_xyz_to_rgb", dv["xyz_to_rgb"][:, :3].astype(np.float32))
        for name in ("grid1", "grid2"):
            set_uniform(prog, "u_" + name, tuple(float(v) for v in dv[name]))
        for name in ("n1", "n2", "searchlight", "light_table_row"):
            set_uniform(prog, "u_" + name, int(dv[name]))
        set_uniform(prog, "u_spectra", int(dv["spectra"]))
        spectrum = np.zeros((max(p.lights.count, 1), 2), np.float32)
        if p.lights.count:
            spectrum[:p.lights.count] = np.asarray(tables.light_rows)[:, :2]
        write_uniform(prog, "u_light_spectrum", spectrum)
        self._bind(prog, {"u_table1d": "table1d", "u_table2d": "table2d",
                          "u_material": "material"}, first_unit=8, images=images)

    def _visibility(self, n: int, basis, sample, fbo, merged):
        """The visibility pass into fbo: the point path (a vertex per triangle sets it up
        and draws a point over its bound), and where some triangle's bound is too wide for
        a point, the quad path instead (the setup pass by transform feedback, then a quad
        or a dilated triangle per triangle). One draw either way, in reverse triangle
        order, so ties keep the larger index. The exact test is per fragment."""
        import moderngl
        ctx = self.ctx
        fbo.use()
        fbo.viewport = (0, 0, basis.width, basis.height)
        fbo.color_mask = (True, True, False, False)
        self.last_path, self.last_tile_grid = "compacted" if self.compacted else "points", 1
        self.last_points = 0            # (the compacted path's points or quads drawn)
        self.last_quads = False         # (whether they were quads: visibility_tiles.vert)
        self.last_scissored = False     # (and drawn scissored: draw_scissored)
        self.last_merged = False        # (whether merged hits are in `merged` this frame)
        # the pixels the draw can write (x0, y0, x1, y1; None: none): the compacted path
        # bounds them (and the resolve and the clear keep to them), the others take the image
        self.drawn_bounds = (0, 0, basis.width, basis.height) if n else None
        if not self.compacted:
            fbo.clear(0.0, 0.0, 0.0, 0.0, depth=0.0)
        if not n:
            return
        textures = {"u_records": "records", "u_frames": "frames"}
        if self.compacted:
            points = self._compacted_points(n, basis, sample, textures)
            fbo.use()
            if self.drawn_bounds is not None:
                x0, y0, x1, y1 = self.drawn_bounds
                # the merged hits and their pixels' depths first, uploaded with the bounds'
                # zeros (before anything is queued: llvmpipe would finish what is queued
                # before an upload); then the clear keeps the depth
                uploaded = self.merge_singles and self._merge_hits(n, basis, fbo, merged)
                fbo.depth_mask = not uploaded
                fbo.clear(0.0, 0.0, 0.0, 0.0, depth=0.0, viewport=(x0, y0, x1 - x0, y1 - y0))
                fbo.depth_mask = True
        ctx.disable(moderngl.CULL_FACE | moderngl.BLEND)
        ctx.enable(moderngl.DEPTH_TEST | moderngl.PROGRAM_POINT_SIZE)
        ctx.depth_func = ">"            # the paper's inverted compare: the later emission wins
        if self.compacted:
            if points is not None:
                quads, index, count = points
                stage = "visibility_tiles.vert" if quads else "visibility_compact.vert"
                header = DESKTOP_HEADER
                if self.last_scissored:         # (gl_ViewportIndex in the vertex stage)
                    header += "#extension GL_ARB_shader_viewport_layer_array : require\n"
                prog = self._program(stage, "visibility.frag", header=header,
                                     TB_PIXEL_R=PIXEL_R_UNIT,
                                     TB_DEPTH_LEAST=f"{HIT_PIXEL_DEPTH + 1:#x}u",
                                     **self._point_defines)
                self._view_uniforms(prog, basis, sample)
                set_uniform(prog, "u_triangles", n)
                self._pixel_r(basis, sample).bind_to_image(PIXEL_R_UNIT, read=True,
                                                           write=False)
                self.last_points, self.last_quads = count, quads
                rows = self._storage("setup_rows", 0)
                if quads:
                    rows.bind_to_storage_buffer(0)
                    for i in range(3):
                        ctx.enable_direct(CLIP_DISTANCE0 + i)
                    if self.last_scissored:
                        index.bind_to_storage_buffer(1)
                        draw_scissored(self._vao(prog), self._tile_groups, self.point_tile)
                    else:
                        self._tile_vao(prog, index).render(moderngl.TRIANGLE_STRIP,
                                                           vertices=4, instances=count)
                    for i in range(3):
                        ctx.disable_direct(CLIP_DISTANCE0 + i)
                else:
                    self._point_vao(prog, rows, index).render(moderngl.POINTS, vertices=count)
            ctx.disable(moderngl.DEPTH_TEST)
            return
        points = self._program("visibility_points.vert", "visibility.frag")
        self._setup_uniforms(points, basis, sample, n, textures)
        set_uniform(points, "u_point_max", self.point_max)
        self._vao(points).render(moderngl.POINTS, vertices=n)
        marker = np.frombuffer(fbo.read(viewport=(0, 0, 1, 1), components=2, dtype="u4"),
                               np.uint32)
        if marker[0] == MARKER:                 # the quad path
            self.last_path = "quads"
            setup = self._program("setup.vert", None, varyings=self.SETUP_VARYINGS)
            self._setup_uniforms(setup, basis, sample, n, textures)
            rows = self._setup_rows(n)
            self._vao(setup).transform(rows, moderngl.POINTS, vertices=n)
            fbo.use()
            fbo.clear(0.0, 0.0, 0.0, 0.0, depth=0.0)
            ctx.enable(moderngl.DEPTH_TEST)
            ctx.depth_func = ">"
            grid = self.last_tile_grid = tile_grid(rows, n)
            prog = self._program("visibility.vert", "visibility.frag", TB_TILE_GRID=grid)
            self._view_uniforms(prog, basis, sample)
            set_uniform(prog, "u_triangles", n)
            self._vao(prog, rows).render(moderngl.TRIANGLES, vertices=6 * grid ** 2, instances=n)
        ctx.disable(moderngl.DEPTH_TEST)

    def _merge_hits(self, n: int, basis, fbo, merged) -> bool:
        """The merged hits (setup.comp: of the triangles whose trimmed box has at most
        merge_hits pixel centres that pass the exact test, each such centre with the hit
        distance there) read back, as _singles (triangle, bits of s, pixel within the drawn
        bounds); the best of each pixel's (best_hits) as a key into `merged`, and fbo's
        depth uploaded within the drawn bounds: 0, and at the hits' pixels HIT_PIXEL_DEPTH,
        below every depth the draw writes (visibility.frag TB_DEPTH_LEAST), so that the
        resolve's depth test shades them too; the resolve pass takes the drawn key or the
        hit as the depth test would have (resolve.frag TB_MERGED). Returns whether there
        were hits (and so the depth uploaded). A point costs llvmpipe ~0.3 us and its 4 x 4
        blocks ~0.1 us each, a hit ~20 ns of numpy."""
        # merge_hits (bits of s, pixel) a slot, each pair one little-endian uint64, 0 where
        # no hit (bits of an s > 0 are never 0; numpy's nonzero of a bool array is several
        # times faster than of the integers)
        k = self.merge_hits
        pairs = np.frombuffer(self._storage("singles", 0).read(size=n * 8 * k), np.uint32)
        entries = np.flatnonzero(pairs.view("<u8") != 0)
        if not len(entries):
            return False
        pairs = pairs.reshape(-1, 2)
        bits, pixel = pairs[entries, 0], pairs[entries, 1]
        tri = np.uint32(n - 1) - entries.astype(np.uint32) // np.uint32(k)     # (descending)
        x0, y0, x1, y1 = self.drawn_bounds
        width = x1 - x0
        # the pixel y W + x as an index into the bounds, (y - y0) width + (x - x0), by one
        # division (every hit lies inside the bounds: no term is negative)
        row = pixel // np.uint32(basis.width)
        inside = (pixel - np.uint32(y0 * basis.width + x0)
                  - (row - np.uint32(y0)) * np.uint32(basis.width - width))
        self._singles = (tri, bits, inside)
        viewport = (x0, y0, width, y1 - y0)
        size = (y1 - y0) * width
        keys = self._merged_keys
        if keys is None or len(keys) < size:
            keys = self._merged_keys = np.empty(basis.width * basis.height, np.uint64)
        merged.write(best_hits(tri, bits, inside, keys[:size]), viewport=viewport)
        depth = keys[:size].view(np.uint32)[:size]      # (the keys are on the device now)
        depth.fill(0)
        depth[inside] = HIT_PIXEL_DEPTH
        fbo.depth_attachment.write(depth, viewport=viewport)
        self.last_merged = True
        return True

    @property
    def _point_defines(self) -> dict:
        scissored = {"TB_SCISSORED": 1} if self._scissored else {}
        return {**scissored, "TB_POINT_BOX": self.point_box, "TB_POINT_TILE": self.point_tile,
                "TB_TRIM_PIXELS": self.trim_pixels,
                "TB_SINGLES": int(self.merge_singles), "TB_HITS": self.merge_hits}

    def _compacted_points(self, n: int, basis, sample, textures):
        """The compacted path's rows and draw list (glsl/tb_compact.glsl): the setup of
        every triangle in a compute pass (setup.comp: its row, how many points it needs: 0
        dropped, 1 its box, or its wide box's tiles), and for the wide boxes a compute pass
        listing the tiles the conservative edge test keeps (wide_tiles.comp); the host lays
        out the list in draw order by prefix sums of the counts. Dropped triangles and tiles
        never reach the rasterizer. Returns (quads, buffer, count): without a wide box the
        points' index list (visibility_compact.vert), else every kept triangle's (draw
        slot, tile) pairs for the quads' draw (visibility_tiles.vert; a box drawn whole is
        tile 0); None when nothing is drawn."""
        import moderngl
        ctx = self.ctx
        if ROW_VEC4S * n >= 2**32:                  # (the shaders index vec4s by uint)
            raise DeviceError(f"the opengl backend: {n} triangles in one frame are too many")
        self._scissored = self.scissored_tiles and self._pairs_before >= self.scissored_pairs
        self._pairs_before = 0
        rows = self._storage("setup_rows", n * ROW_BYTES)
        counts = self._storage("point_counts", n * 4)
        reach = self._storage("point_reach", n * 16)
        setup = self._compute("setup.comp")
        self._setup_uniforms(setup, basis, sample, n, textures, images=self.row_images)
        rows.bind_to_storage_buffer(0)
        counts.bind_to_storage_buffer(1)
        reach.bind_to_storage_buffer(2)
        if self.merge_singles:
            singles = self._storage("singles", n * 8 * self.merge_hits)
            singles.bind_to_storage_buffer(3)
        dispatch(setup, n)
        ctx.memory_barrier(moderngl.ALL_BARRIER_BITS)
        flagged = np.frombuffer(counts.read(size=n * 4), np.uint32)
        self._singles = None            # (the merged hits, read before the draw: _merge_hits)
        reaches = np.frombuffer(reach.read(size=n * 16), np.float32).reshape(n, 4)
        self.drawn_bounds = drawn_bounds(reaches, basis.width, basis.height)
        wide = np.flatnonzero(flagged >= WIDE_BOX)
        if not len(wide):                       # points: one a kept triangle
            index = np.flatnonzero(flagged).astype(np.uint32)
            if not len(index):
                return None
            indices = self._storage("point_index", len(index) * 4)
            indices.write(index.tobytes())
            return False, indices, len(index)
        count = (flagged & np.uint32(WIDE_BOX - 1)).astype(np.int64)
        kept, tiles, grid_first = self._wide_tiles(wide, count[wide], basis, sample)
        count[wide] = kept
        ends = np.cumsum(count)
        total = int(ends[-1])
        if not total:
            return None
        pairs = np.zeros((total, 2), np.uint32)     # (draw slot, tile), in draw order
        pairs[:, 0] = np.repeat(np.arange(n, dtype=np.uint32), count)
        tiled = np.flatnonzero(np.repeat(flagged >= WIDE_BOX, count))
        if self._scissored:                     # a small box's tiles: 0, 1, ... in order
            pairs[:, 1] = np.arange(total) - np.repeat(ends - count, count)
        # a wide slot's entries ends - kept .. ends - 1 take its listed tiles in order
        pairs[tiled, 1] = tiles[np.repeat(grid_first - (ends[wide] - kept), kept) + tiled]
        self._pairs_before, self.last_scissored = total, self._scissored
        if self._scissored:
            drawn = np.flatnonzero(count)
            pairs, self._tile_groups = scissor_groups(
                pairs, count[drawn], reaches[drawn], flagged[drawn] >= WIDE_BOX, basis.width,
                self.point_tile)
        buffer = self._storage("tile_pairs", total * 8)
        buffer.write(pairs.tobytes())
        return True, buffer, total

    def _pixel_r(self, basis, sample):
        """The R32F texture of r = |p(x, y)| at every pixel (glsl/pixel_r.comp), kept while
        the view's pixel grid is unchanged."""
        import moderngl
        values = self._view_values(basis, sample)
        key = tuple(values[k] for k in ("u_size", "u_p00", "u_px", "u_py"))
        if self._pixel_r_key != key:
            tex = self._textures.get("pixel_r")
            if tex is None or tex.size != (basis.width, basis.height):
                if tex is not None:
                    tex.release()
                tex = self._textures["pixel_r"] = self.ctx.texture(
                    (basis.width, basis.height), 1, dtype="f4")
                tex.filter = (moderngl.NEAREST, moderngl.NEAREST)
            prog = self._compute("pixel_r.comp")
            self._view_uniforms(prog, basis, sample)
            tex.bind_to_image(0, read=False, write=True)
            prog.run(group_x=-(-basis.width // 8), group_y=-(-basis.height // 8))
            self.ctx.memory_barrier(moderngl.ALL_BARRIER_BITS)
            self._pixel_r_key = key
        return self._textures["pixel_r"]

    def _wide_tiles(self, slots: np.ndarray, grids, basis, sample):
        """wide_tiles.comp over the wide boxes of these draw slots (`grids`: each one's
        tiles): how many of each one's tiles the edge test keeps, the list of their numbers
        (each box's from its grid_first on) and grid_first."""
        import moderngl
        prog = self._compute("wide_tiles.comp", TB_GROUP_SIZE=WIDE_GROUP_SIZE)
        set_uniform(prog, "u_wide", len(slots))
        self._view_uniforms(prog, basis, sample)
        wide = self._storage("wide_slots", len(slots) * 4)
        kept = self._storage("wide_kept", len(slots) * 4)
        grid_first = self._storage("wide_grid_first", len(slots) * 4)
        wide.write(slots.astype(np.uint32).tobytes())
        kept.write(np.zeros(len(slots), np.uint32).tobytes())
        ends = np.cumsum(grids)
        first = ends - grids
        grid_first.write(first.astype(np.uint32).tobytes())
        tiles = self._storage("wide_tiles", int(ends[-1]) * 4)
        self._storage("setup_rows", 0).bind_to_storage_buffer(0)
        wide.bind_to_storage_buffer(1)
        kept.bind_to_storage_buffer(2)
        tiles.bind_to_storage_buffer(3)
        grid_first.bind_to_storage_buffer(4)
        dispatch(prog, len(slots) * WIDE_GROUP_SIZE, WIDE_GROUP_SIZE)     # a group a box
        self.ctx.memory_barrier(moderngl.ALL_BARRIER_BITS)
        return (np.frombuffer(kept.read(size=len(slots) * 4), np.uint32).astype(np.int64),
                np.frombuffer(tiles.read(size=int(ends[-1]) * 4), np.uint32), first)

    def _tile_vao(self, prog, pairs):
        """The quads' vertex array (visibility_tiles.vert): a (draw slot, tile) pair an
        instance."""
        key = (id(prog), id(pairs))
        if key not in self._vaos:
            self._vaos[key] = self.ctx.vertex_array(prog, [(pairs, "2u/i", "a_slot_tile")])
        return self._vaos[key]

    def _point_vao(self, prog, rows, index):
        """The compacted point path's vertex array: the rows as attributes (COMPACT_FORMAT),
        drawn by the index list."""
        cache = self._vaos
        key = (id(prog), id(rows), id(index))
        if key not in cache:
            cache[key] = self.ctx.vertex_array(prog, [(rows, self.COMPACT_FORMAT,
                                                       *self.COMPACT_ATTRIBUTES)],
                                               index_buffer=index, index_element_size=4)
        return cache[key]

    # A row of the compacted point path (tb_compact.glsl), as the draw fetches it
    COMPACT_FORMAT = "4f 4f 4f 4f 4f 1f 1f 8x"
    COMPACT_ATTRIBUTES = ("a_edge0", "a_edge1", "a_edge2", "a_den", "a_box", "a_num", "a_slot")

    SETUP_BOX = slice(16, 20)     # a_box's floats in a setup row (SETUP_FORMAT)
    SETUP_DILATED = 27            # a_corner2.z: 1 where the dilated image is drawn

    def _setup_uniforms(self, prog, basis, sample, triangles, textures, images=False):
        """What tb_setup.glsl reads: the view, the triangle count, the back-face cull, the
        records and frames (images: as _bind's)."""
        self._view_uniforms(prog, basis, sample)
        set_uniform(prog, "u_triangles", triangles)
        set_uniform(prog, "u_cull_back", 1)
        self._bind(prog, textures, images=images)

    def _setup_rows(self, triangles: int):
        """The setup pass's output buffer (kept while the triangle count stays)."""
        size = triangles * self.SETUP_BYTES
        rows = self._rows
        if rows is None or rows.size != size:
            if rows is not None:
                rows.release()
            rows = self._rows = self.ctx.buffer(reserve=size)
        return rows

    def _vao(self, prog, rows=None):
        """prog's vertex array: no attributes, or the setup rows per instance (quads)."""
        cache = self._vaos
        key = (id(prog), id(rows))
        if key not in cache:
            if rows is None:
                content = []
            else:
                content = [(rows, self.SETUP_FORMAT, *self.SETUP_ATTRIBUTES)]
            cache[key] = self.ctx.vertex_array(prog, content)
        return cache[key]

    def _resolve(self, p: PreparedScene, sample, t_from, keys_tex, fbo, bounds, merged):
        """The background and the shading into fbo's attachments within bounds (x0, y0, x1,
        y1: pixels; None: nothing drawn, nothing to do); read_back gives the pixels outside
        the background on the host. Where the frame merged hits (last_merged), each
        pixel's key is the drawn one or the hit in `merged` (resolve.frag TB_MERGED)."""
        import moderngl
        if bounds is None:
            return
        basis = p.basis
        # desktop GL: the double hit distance (WebGL2 takes the float one, TB_FP64 0)
        doppler = p.doppler is not None
        fp64 = not self.webgl_subset
        images = fp64 and self.row_images
        prog = self._program("fullscreen.vert", "resolve.frag",
                             header=DESKTOP_HEADER if fp64 else VERSION_HEADER,
                             TB_TEXTURES=max(len(self._texture_info), 1),
                             TB_LIGHTS=max(p.lights.count, 1), TB_FP64=int(fp64),
                             **({"TB_IMAGES": 1} if images else {}),
                             TB_DOPPLER=int(doppler), **self._resolve_features,
                             **({"TB_RANGE_SCREEN": 1} if self.screens_range else {}),
                             **({"TB_MERGED": MERGED_UNIT} if self.last_merged else {}))
        if self.screens_range:
            screen = self._storage("range_screen", 4)
            screen.write(np.zeros(1, np.uint32).tobytes())
            screen.bind_to_storage_buffer(0)
            set_uniform(prog, "u_range_z", float(self._range_z))
        if doppler:
            self._doppler_uniforms(p, prog, images=images)
        self._view_uniforms(prog, basis, sample)
        self._bind(prog, {"u_keys": keys_tex, "u_records": "records", "u_frames": "frames",
                          "u_colors": "colors", "u_shading": "shading", "u_texels": "texels",
                          "u_prim_ids": "prim_ids",
                          **({"u_merged": merged} if self.last_merged and not images else {})},
                   images=images)
        if self.last_merged and images:         # (its unit fixed in the shader)
            merged.bind_to_image(MERGED_UNIT, read=True, write=False)
        for name, rows in self._light_uniforms.items():
            write_uniform(prog, name, rows)
        write_uniform(prog, "u_texture_info", self._texture_info)
        set_uniform(prog, "u_lights", p.lights.count)
        set_uniform(prog, "u_x_from", tuple(float(v) for v in
                                            np.float32([*basis.position, t_from])))
        t_hi = np.float32(t_from)
        set_uniform(prog, "u_t_from", (float(t_hi), float(np.float32(t_from - float(t_hi)))))
        set_uniform(prog, "u_c", float(p.c))
        set_uniform(prog, "u_ambient", float(p.ambient))
        set_uniform(prog, "u_lambert", int(p.lambert))
        fbo.depth_mask = False                  # (the clear too keeps the depth)
        x0, y0, x1, y1 = bounds
        fbo.scissor = (x0, y0, x1 - x0, y1 - y0)
        fbo.use()
        fbo.viewport = (0, 0, basis.width, basis.height)
        background = p.background
        ctx = self.ctx
        ctx.disable(moderngl.BLEND | moderngl.DEPTH_TEST)
        empty = self._program("fullscreen.vert", "background.frag")
        set_uniform(empty, "u_background", tuple(float(v) for v in background))
        # every pixel the background (without a depth test: cheaper on llvmpipe than
        # GL_EQUAL), then the covered ones shaded over it
        self._vao(empty).render(moderngl.TRIANGLES, vertices=3)
        ctx.enable(moderngl.DEPTH_TEST)
        ctx.depth_func = "<"                    # a key written or a hit merged: shaded
        self._vao(prog).render(moderngl.TRIANGLES, vertices=3)
        ctx.disable(moderngl.DEPTH_TEST)
        fbo.scissor = None

    def _image(self, p: PreparedScene, t_from, channels, colour, rgb) -> Image:
        """The Image from the read-backs of the pass at the pixel centres of the latest
        imaging time t_from: channels (H, W, 4) uint32 (ID, OBJ, bits of T and Z), colour
        (H, W, 4) float32 (rgb, D); rgb (H, W, 3) the passes' average."""
        info = {"renderer": "tbuffer", "backend": BACKEND, "device": self.device_name,
                **p.info, "samples": 1, "spp": 1, "imaging_times": [float(t_from)]}
        # views into the two read-backs, no copies (Image.channels makes them contiguous
        # for the EXR)
        channels = channels.view(np.float32)
        return Image(rgb=rgb, t=channels[..., 2], z=channels[..., 3],
                     prim_id=channels[..., 0].view(np.uint32),
                     obj_id=channels[..., 1].view(np.uint32), timings={}, info=info,
                     extra={"D": colour[..., 3]})


# glsl/background.frag's channels: ID, OBJ (2^32 - 1), bits of T = -inf and Z = +inf
BACKGROUND_CHANNELS = np.array([0xFFFFFFFF, 0xFFFFFFFF, 0xFF800000, 0x7F800000], np.uint32)


def _depth_bounds() -> tuple[int, int]:
    """tb_common.glsl's bounds of s's bits (2^-62, 2^62) in hit_order, read from the shader:
    the one place they are written."""
    frag = glsl_file("tb_common.glsl")
    return tuple(int(re.search(rf"#define {name} (0x[0-9A-Fa-f]+)u", frag).group(1), 16)
                 for name in ("S_LO", "S_HI"))


S_LO, S_HI = _depth_bounds()


def depth_order(bits: np.ndarray) -> np.ndarray:
    """tb_common.glsl's hit_order of a hit distance's bits (uint32), as uint64: visibility.frag's
    depth less 2^23, the larger, the later the emission (the depth test keeps the larger,
    the first drawn of equals)."""
    return np.uint64(S_HI) - np.minimum(np.maximum(bits, S_LO), S_HI).astype(np.uint64)


def best_hits(tri: np.ndarray, bits: np.ndarray, pixel: np.ndarray,
              out: np.ndarray) -> np.ndarray:
    """The best of the hits of triangles `tri` (uint32; bits of s > 0, uint32; a triangle at
    most once a pixel) at each `pixel` (indices into `out`), as the draw's compare would
    have kept them had it drawn them: the larger depth_order, of equals the larger triangle
    (the draw runs from the last triangle to the first and its compare is strict), as the
    OpenCL key's order. Writes `out` (uint64: keys as the key texture's, little-endian
    triangle + 1 low, bits of s high; 0: no hit) and returns it."""
    high = np.uint64(32)
    rank = depth_order(bits)
    rank <<= high
    rank |= tri
    rank += np.uint64(1)                                # (0: no hit)
    out.fill(0)
    np.maximum.at(out, pixel, rank)                     # each pixel's best rank
    wins = rank == out[pixel]                           # (ranks differ: tri in each)
    key = bits.astype(np.uint64) << high
    key |= tri + np.uint32(1)
    out[pixel[wins]] = key[wins]
    return out


def drawn_bounds(reach: np.ndarray, width: int, height: int):
    """The pixels the compacted point path's draw can write: (x0, y0, x1, y1), ends
    exclusive, or None where nothing is drawn, from each triangle's window bounds of its
    points (setup.comp: x_lo, y_lo, x_hi, y_hi; empty for a dropped one), plus a pixel."""
    x0, y0 = (max(int(np.floor(reach[:, k].min())) - 1, 0) for k in (0, 1))
    x1 = min(int(np.ceil(reach[:, 2].max())) + 1, width)
    y1 = min(int(np.ceil(reach[:, 3].max())) + 1, height)
    return (x0, y0, x1, y1) if x1 > x0 and y1 > y0 else None


GL_PACK_ROW_LENGTH = 0x0D02
GL_SCISSOR_TEST = 0x0C11


def read_back(fbo, attachment: int, bounds, out: np.ndarray, stale,
              background: np.ndarray) -> np.ndarray:
    """`out` (H, W, 4) as fbo's colour attachment (0: RGBA32F, 1: RGBA32UI): the pixels within
    bounds (x0, y0, x1, y1, or None) read back, the others the `background` pixel (4 values
    of the attachment's type: what background.frag writes), given that `out` holds it
    already outside `stale` (a rectangle as bounds, or None: everywhere). Window row y is
    image row y."""
    pixel = np.ascontiguousarray(background).view("V16")

    def fill(region):                           # (16-byte pixels: a plain fill)
        np.copyto(region.view("V16"), pixel)

    if stale is not None and bounds is None:
        sx0, sy0, sx1, sy1 = stale
        fill(out[sy0:sy1, sx0:sx1])
    elif stale is not None:                     # stale less bounds (the read writes those)
        sx0, sy0, sx1, sy1 = stale
        x0, y0, x1, y1 = bounds
        fill(out[sy0:min(sy1, y0), sx0:sx1])
        fill(out[max(sy0, y1):sy1, sx0:sx1])
        rows = slice(max(sy0, y0), min(sy1, y1))
        fill(out[rows, sx0:min(sx1, x0)])
        fill(out[rows, max(sx0, x1):sx1])
    if bounds is None:
        return out
    x0, y0, x1, y1 = bounds
    width = out.shape[1]
    # straight into the array: its rows W pixels apart (GL_PACK_ROW_LENGTH), from the
    # bounds' first pixel on
    gl_function("glPixelStorei", ctypes.c_uint, ctypes.c_int)(GL_PACK_ROW_LENGTH, width)
    try:
        fbo.read_into(out, viewport=(x0, y0, x1 - x0, y1 - y0), components=4,
                      dtype="f4" if attachment == 0 else "u4", attachment=attachment,
                      write_offset=(y0 * width + x0) * out.strides[1])
    finally:
        gl_function("glPixelStorei", ctypes.c_uint, ctypes.c_int)(GL_PACK_ROW_LENGTH, 0)
    return out


class ReadBackArrays:
    """The read-backs' full-size (H, W, 4) arrays, each used again once nothing else holds
    it (an Image keeps views of the arrays it was made from, and a view holds its array):
    such an array needs the background again only within the bounds its last frame read
    back, not the fill of all its 4 MB (at 512 x 512) that a fresh one needs, ~0.5 ms a
    frame of memory-bound writes. KEEP arrays are kept per attachment, so a caller may
    hold the last frames' Images while the next one renders."""

    KEEP = 3

    def __init__(self):
        # attachment -> [[array, its refcount when held here alone, stale, background], ...]
        self._kept: dict = {}

    def take(self, attachment: int, size, background: np.ndarray):
        """(entry, stale) for read_back: entry[0] an array of `size` (H, W) that no one else
        holds, and the rectangle outside which it already holds the `background` pixel
        (None: everywhere; a fresh array: the whole image). The caller sets entry[2] to the
        bounds it reads back."""
        kept = self._kept.setdefault(attachment, [])
        whole = (0, 0, size[1], size[0])
        for entry in kept:
            if sys.getrefcount(entry[0]) == entry[1] and entry[0].shape[:2] == tuple(size):
                stale = entry[2] if entry[3] == background.tobytes() else whole
                entry[2], entry[3] = whole, background.tobytes()   # (until read_back ends)
                return entry, stale
        entry = [np.empty((*size, 4), background.dtype), 0, whole, background.tobytes()]
        if len(kept) >= self.KEEP:
            kept.pop(0)
        kept.append(entry)
        entry[1] = sys.getrefcount(entry[0])
        return entry, whole


def tile_grid(rows, triangles: int) -> int:
    """The quad path's tiles a side over a wide box (glsl/visibility.vert TB_TILE_GRID):
    TILE_GRID where the wide boxes' pixels outweigh the grid's vertices (6 TILE_GRID^2 per
    triangle, most of them collapsed), else 1 (the box whole, as the WebGL page draws it).
    Both give the same image (the tile test is conservative). On llvmpipe a grid vertex
    costs about what 7 exact per-pixel tests do; PIXELS_PER_VERTEX doubles that, since not
    every pixel of a wide box is saved (measured: bars at 0.9c gains 4x, the textured
    scene would lose 2x)."""
    row = np.frombuffer(rows.read(), np.float32).reshape(triangles, -1)
    box = row[:, GLRenderer.SETUP_BOX]
    size = box[:, 2:] - box[:, :2]
    wide = (size.max(axis=1) > TILE_MIN) & (row[:, GLRenderer.SETUP_DILATED] == 0)
    pixels = float((size[wide, 0] * size[wide, 1]).sum())
    return TILE_GRID if pixels > PIXELS_PER_VERTEX * 6 * TILE_GRID ** 2 * triangles else 1


def dispatch(program, invocations: int, group_size: int = GROUP_SIZE) -> None:
    """Run a compute program (group_size invocations a group) over `invocations`, in two
    dimensions where one would pass MAX_GROUPS (glsl/tb_compact.glsl invocation_index)."""
    groups = -(-invocations // group_size)
    rows = -(-groups // MAX_GROUPS)
    program.run(group_x=-(-groups // rows), group_y=rows)


def view_uniform_values(basis: CameraBasis, sample) -> dict:
    """The View's uniforms (tb_common.glsl, tb_setup.glsl): the pixel grid through `sample`
    of each pixel (frame_setup.pack_view), in float32, as tuples."""
    ox, oy = sample[0] - 0.5, sample[1] - 0.5
    p00 = basis.p00 + ox * basis.px + oy * basis.py if ox or oy else basis.p00
    values = {"u_p00": p00, "u_sample": sample, "u_px": basis.px, "u_py": basis.py,
              "u_size": (basis.width, basis.height),
              "u_forward": basis.forward, "u_right": basis.right, "u_up": basis.up,
              "u_tan": (basis.tan_half_fov * basis.aspect, basis.tan_half_fov)}
    return {name: tuple(np.asarray(v, np.float32).ravel().tolist()) for name, v in values.items()}


def doppler_view(tables, searchlight: bool, xyz_to_rgb=None, light_table_row=None):
    """The DopplerView record (cl/tb_spectral.h) of DopplerTables (no palette maps here),
    with a prepared scene's XYZ -> RGB matrix and light row (default: the colorimetry's
    matrix, the tables' row)."""
    from ..pipeline.resolve import pack_doppler_view
    if xyz_to_rgb is None:
        from ..spectral import xyz_to_rgb_matrix
        xyz_to_rgb = xyz_to_rgb_matrix()
    row = tables.light_table_row if light_table_row is None else light_table_row
    return pack_doppler_view(tables, searchlight, 0, xyz_to_rgb, row)[0]


def light_uniform_values(lights: PreparedLights) -> dict:
    """resolve.frag's light arrays (at least one row) of the prepared lights: positions
    (xyz, w: frame) and RGB intensities, (L, 4) and (L, 3) float32."""
    positions = np.zeros((max(lights.count, 1), 4), np.float32)
    intensity = np.zeros((max(lights.count, 1), 3), np.float32)
    positions[:lights.count, :3] = lights.position
    positions[:lights.count, 3] = lights.frame
    intensity[:lights.count] = lights.rgb
    return {"u_light_position": positions, "u_light_intensity": intensity}


@lru_cache(maxsize=None)
def gl_function(name: str, *args):
    """The GL function `name` (argument types: ctypes) that moderngl does not wrap, through
    EGL's function lookup; it acts on the thread's current context."""
    egl = ctypes.CDLL("libEGL.so.1")
    egl.eglGetProcAddress.restype = ctypes.c_void_p
    egl.eglGetProcAddress.argtypes = [ctypes.c_char_p]
    address = egl.eglGetProcAddress(name.encode())
    if not address:
        raise DeviceError(f"the opengl backend: EGL has no {name}")
    return ctypes.CFUNCTYPE(None, *args)(address)


def scissor_groups(pairs, counts, reach, wide, width: int, tile: int):
    """The (draw slot, tile) pairs regrouped by the blocks of 4 x 4 of the image's tiles
    their tiles lie in (draw order kept within a block: the blocks are disjoint), and the
    blocks drawn: (block x, block y, first pair, pairs). counts, reach and wide: of each
    slot drawn, in order, its pairs, its reach (setup.comp) and whether its box is wide. A
    tile of a box's grid (tb_compact.glsl grid_tile, TB_SCISSORED) lies in the image's
    tile (x0 + t % columns, y0 + t / columns), (x0, y0) the one of the box's first pixel."""
    # the box from its reach: setup.comp's `past` beyond it on every side is a quarter
    # pixel, and for a small box the difference of its sides too (exact in float32)
    size = reach[:, 2:] - reach[:, :2]
    past = np.where(wide, 0.0, np.abs(size[:, 0] - size[:, 1])) + 0.25
    box = (reach[:, :3] + past[:, None] * np.array([1.0, 1.0, -1.0])).astype(np.int32)
    first = box[:, :2] // tile
    columns = -(-box[:, 2] // tile) - first[:, 0]
    t = pairs[:, 1].astype(np.int32)
    columns, first = np.repeat(columns, counts), np.repeat(first, counts, axis=0)
    blocks_x = -(-width // (4 * tile))
    block = (first[:, 0] + t % columns >> 2) + blocks_x * (first[:, 1] + t // columns >> 2)
    order = np.argsort(block, kind="stable")
    drawn = np.bincount(block)
    starts = np.cumsum(drawn) - drawn
    blocks = [(int(b) % blocks_x, int(b) // blocks_x, int(starts[b]), int(drawn[b]))
              for b in np.flatnonzero(drawn)]
    return pairs[order], blocks


def draw_scissored(vao, groups, tile):
    """visibility_tiles.vert TB_SCISSORED's draw: per block of 4 x 4 tiles, its pairs as
    6 vertices each, with the 16 scissor rectangles of its tiles (gl_ViewportIndex)."""
    import moderngl
    i = ctypes.c_int
    scissor_array = gl_function("glScissorArrayv", ctypes.c_uint, i, ctypes.POINTER(i))
    gl_function("glEnable", ctypes.c_uint)(GL_SCISSOR_TEST)
    try:
        for gx, gy, first, count in groups:
            rects = (i * 64)()
            for k in range(16):
                rects[4 * k:4 * k + 4] = [tile * (4 * gx + k % 4), tile * (4 * gy + k // 4),
                                          tile, tile]
            scissor_array(0, 16, rects)
            vao.render(moderngl.TRIANGLES, vertices=6 * count, first=6 * first)
    finally:
        gl_function("glDisable", ctypes.c_uint)(GL_SCISSOR_TEST)


def float_depth(texture, width: int, height: int) -> None:
    """Give moderngl's depth texture (DEPTH_COMPONENT24) DEPTH_COMPONENT32F storage: the
    visibility pass's depth is a float that must keep every bit (WebGL2 has the format as
    it is). On the context moderngl made current."""
    u, i = ctypes.c_uint, ctypes.c_int
    gl = gl_function

    GL_TEXTURE_2D, GL_DEPTH_COMPONENT32F, GL_DEPTH_COMPONENT, GL_FLOAT = 0x0DE1, 0x8CAC, 0x1902, 0x1406
    gl("glBindTexture", u, u)(GL_TEXTURE_2D, texture.glo)
    gl("glTexImage2D", u, i, i, i, i, i, u, u, ctypes.c_void_p)(
        GL_TEXTURE_2D, 0, GL_DEPTH_COMPONENT32F, width, height, 0, GL_DEPTH_COMPONENT,
        GL_FLOAT, None)
    gl("glBindTexture", u, u)(GL_TEXTURE_2D, 0)


def glsl_bool(value) -> str:
    """A define's value for a GLSL bool."""
    return "true" if value else "false"


def geometry_features(geometry) -> tuple[dict, set]:
    """What the triangles decide of resolve.frag's defines (TB_SHADING, TB_TEXTURED), and
    the frames they use (resolve_features): once per geometry."""
    smooth = len(geometry.corner_normals) > 0
    textured = smooth and bool((np.asarray(geometry.texture) >= 0).any())
    return ({"TB_SHADING": glsl_bool(smooth), "TB_TEXTURED": glsl_bool(textured)},
            set(np.unique(geometry.frame_index).tolist()))


def resolve_features(features_of_geometry: tuple[dict, set], lambert: bool,
                     light_frames) -> dict:
    """resolve.frag's scene defines (TB_LAMBERT, TB_SHADING, TB_TEXTURED, TB_ONE_FRAME), for
    GLRenderer and the WebGL page alike: llvmpipe and SwiftShader run both sides of a branch
    on their lanes, so a feature no triangle has would cost every shaded pixel.
    features_of_geometry: geometry_features(geometry)."""
    defines, frames = features_of_geometry
    one_frame = len(frames | set(np.asarray(light_frames).tolist())) <= 1
    return dict(defines, TB_LAMBERT=glsl_bool(lambert), TB_ONE_FRAME=glsl_bool(one_frame))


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
