"""The REST-frame reference ray tracer (docs/conventions.md "Physics", README "Reference ray tracer").

Wavefront loop: a batch of rays (all pixels of one camera sample, then the rays they
spawn) is cut into chunks; each chunk is made (camera rays), intersected, shaded and split
into its secondary rays by one worker thread of a pool kept between frames (embreex queries,
the fused loops of kernels.py and the numpy work release the GIL, so chunks overlap); the
image planes are filled in slices on the same pool. glibc is told to keep freed memory
(memory.py), so a frame's arrays reuse pages instead of faulting in fresh ones. Misses
and opaque diffuse hits without Doppler spectra or shadow rays are shaded by one fused loop
(kernels.shade_simple); every other hit takes the general numpy path (_shade_frame), which
spells out the same formulas (RayTracer(fused=False) sends every hit there). The
nearest hit over all frames is the smallest ray parameter; shading and optics happen in
the rest frame of the surface hit; every ray is an event plus a 4-direction in S.

Per hit, with opacity a, reflectivity rho, transmission tau (rho + tau <= 1) and the
Fresnel reflectance F of the interface (F = 1 at total internal reflection):

    radiance = a * [(1 - rho - tau) * local + (rho + tau F) * reflected + tau (1 - F) * refracted]
               + (1 - a) * behind

local is the Lambert (or flat) colour of the shared shading model; `behind` continues the
same ray past the surface. The weights sum to 1, so no surface creates light.

With render.doppler, local is spectral (docs/doppler.md): the hit's Doppler factor D (the
photon frequency at the camera over that in the surface's frame, carried through mirrors
and glass by Rays.doppler) and each light's D_L shift the spectra, integrated directly over
wavelength by tbuffer.spectral.doppler_rgb_direct; the reference for the T-Buffer's tables.
"""
from __future__ import annotations

import math
import os
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from tbuffer.camera import exposure_times
from tbuffer.checks import check_camera_outside, check_frame_range
from tbuffer.geometry import SceneGeometry
from tbuffer.image import Image
from tbuffer.prepared import PreparedScene, SceneCache

from . import kernels
from .embree_scene import FrameScenes
from .frames import FrameTransform, apply, frame_transforms, shift_to_linear
from .memory import keep_freed_memory
from .optics import dot, face_forward, fresnel_dielectric, reflect, refract
from .rays import Rays
from .sampling import pixel_positions
from .shading import LambertShader, LightSource, Receivers
from .validate import validate_scene, validate_threads

# Most partly opaque surfaces one path may pass straight through.
MAX_LAYERS = 64
# Secondary rays carrying less than this fraction of a camera sample are not traced.
MIN_THROUGHPUT = 1e-4
# Ray origins are lifted off surfaces by this fraction of the scene's size.
EPS_RELATIVE = 1e-5
# Camera rays are traced this many pixels at a time (bounds the memory of rays in flight).
PIXEL_BLOCK = 1 << 18


@dataclass
class _Context:
    """Everything a worker needs for one render; read-only while threads run."""
    scene: object
    geometry: SceneGeometry
    transforms: list[FrameTransform]
    scenes: FrameScenes
    shader: LambertShader
    color_of_tri: np.ndarray        # (T, 3) float64
    reflectivity_of_tri: np.ndarray  # (T,) float64, likewise below
    transmission_of_tri: np.ndarray
    ior_of_tri: np.ndarray
    opacity_of_tri: np.ndarray
    lambert: bool
    ambient: float
    background: np.ndarray          # (3,)
    max_depth: int
    min_weight: float               # absolute throughput below which no ray is spawned
    eps: float
    c: float
    fresnel: bool
    doppler: bool = False
    searchlight: bool = False
    # Flat arrays for the fused loops (kernels.py).
    frame_of_tri: np.ndarray = None     # (T,) int64
    simple_of_tri: np.ndarray = None    # (T,) bool: opaque, diffuse, shaded by shade_simple
    diffuse_of_tri: np.ndarray = None   # (T,) float64: opacity * max(1 - rho - tau, 0)
    # Smooth or textured triangles (geometry.shading_index): per-corner data of row K.
    corner_row: np.ndarray = None       # (T,) int64 row, -1 flat untextured; (0,) if none
    corner_vertex: np.ndarray = None    # (K, 3, 3) float64 vertices (frame coordinates)
    corner_normal: np.ndarray = None    # (K, 3, 3) float64 vertex normals
    corner_smooth: np.ndarray = None    # (K,) bool: interpolate them (else the triangle's)
    corner_uv: np.ndarray = None        # (K, 3, 2) float64 texture coordinates
    corner_factor: np.ndarray = None    # (K, 3) float64 colour factor (glTF material; else 1)
    corner_texture: np.ndarray = None   # (K,) int64 texture index, -1 none
    texels: np.ndarray = None           # (N, 3) float64 every texture's texels, top row first
    texture_info: np.ndarray = None     # (X, 3) int64 per texture: first texel, width, height
    # Doppler palettes (tbuffer.textures.DopplerPalettes), only with doppler and palettes:
    palette_row: np.ndarray = None      # (K,) int64 palette map of each row, -1 none
    palette_info: np.ndarray = None     # (M, 3) int64 per map: first entry, width, height
    palette_index: np.ndarray = None    # (E,) int64 every map's palette indices, top row first
    palette_color: np.ndarray = None    # (P, 3) float64 palette colours
    obj_from_cam: np.ndarray = None     # (F, 4, 4) object_from_camera per frame
    cam_from_obj: np.ndarray = None     # (F, 4, 4) camera_from_object per frame
    light_frame: np.ndarray = None      # (L,) int64
    light_pos: np.ndarray = None        # (L, 3) float64, in the light's frame
    light_rgb: np.ndarray = None        # (L, 3) float64


@dataclass
class _StepResult:
    pixel: np.ndarray               # (M,) pixels receiving radiance ...
    rgb: np.ndarray                 # (M, 3) ... this much (already weighted)
    spawned: Rays
    channel_pixel: np.ndarray       # (K,) pixels whose channels this step found ...
    channel_lam: np.ndarray         # (K,) ... S-distance of the first hit (inf: none)
    channel_tri: np.ndarray         # (K,) ... triangle index (-1: none)
    stats: dict = field(default_factory=dict)


class RayTracer:
    """Embree reference renderer. threads: worker threads (default: all cores).

    fresnel: split a transmissive surface's share between reflection and refraction by
    the dielectric Fresnel reflectance (default); False sends all of it into refraction
    (total internal reflection still reflects).

    fused: shade misses and opaque diffuse hits in the fused loop of kernels.py (default);
    False sends every hit through the general numpy path (a cross-check of the two).
    """

    def __init__(self, threads: int | None = None, chunk_size: int | None = None,
                 fresnel: bool = True, fused: bool = True):
        self.threads = validate_threads(threads) or os.cpu_count() or 1
        self.chunk_size = validate_threads(chunk_size)
        self.fresnel = bool(fresnel)
        self.fused = bool(fused)
        self.scenes = SceneCache()          # the model's caches (tbuffer/prepared.py)
        self._prepared: PreparedScene | None = None     # the prepared scene set up last
        self._ctx: _Context | None = None
        self._geometry_key = None
        self._geometry: SceneGeometry | None = None
        self._scenes: FrameScenes | None = None
        self._per_tri: dict | None = None
        self._build_seconds = 0.0
        self._pool: ThreadPoolExecutor | None = None
        keep_freed_memory()

    def render(self, scene, imaging_time: float | None = None,
               preview: tuple | None = None) -> Image:
        """Render `scene` at its camera's time: prepare it (tbuffer/prepared.py, the model's
        work, kept while its parts' keys are unchanged) and render that frame. Given a
        PreparedScene, render its frame at imaging_time (render_frame). preview: as in
        tbuffer's Renderer.render, which makes it on its device; here Image.preview makes
        it from RGB on the host (the same bytes)."""
        t_start = time.perf_counter()
        if isinstance(scene, PreparedScene):
            return self.render_frame(scene, imaging_time, t_start)
        if imaging_time is not None:
            raise TypeError("imaging_time is for a prepared scene (set scene.camera.time)")
        validate_scene(scene)
        return self.render_frame(self.scenes.prepare(scene, doppler_tables=False),
                                 t_start=t_start)

    def render_frame(self, prepared: PreparedScene, imaging_time: float | None = None,
                     t_start: float | None = None) -> Image:
        """One frame of a prepared scene, the camera's exposure ending at imaging_time
        (default: the scene camera's time). RGB averages camera.samples imaging times x
        render.spp pixel positions; T, Z, ID and OBJ are those of the pixel-centre ray at the
        latest imaging time, as in the T-Buffer."""
        t_start = time.perf_counter() if t_start is None else t_start
        jit_s = kernels.warm_up()
        t_start += jit_s
        ctx = self._setup(prepared)
        p = prepared
        t_camera = p.time if imaging_time is None else float(imaging_time)
        times = exposure_times(t_camera, p.shutter, p.samples, p.seed)
        check_camera_outside(p.scene, p.geometry, times, t_camera)
        t_built = time.perf_counter()

        basis = p.basis
        width, height = p.width, p.height
        n_pix = width * height
        spp = p.spp
        sample_weight = 1.0 / (len(times) * spp)

        rgb = np.zeros((n_pix, 3))
        ch_lam = np.full(n_pix, np.inf)
        ch_tri = np.full(n_pix, -1, np.int64)
        stats = {"camera_rays": 0, "secondary_rays": 0, "shadow_rays": 0, "queries": 0,
                 "intersect_s": 0.0, "shade_s": 0.0, "shadow_s": 0.0}
        pool = self._get_pool()
        last = len(times) - 1
        passes = [(ti, j) for ti in range(len(times)) for j in range(spp)]
        if spp > 1:
            # Channels come from the pixel centres, like the T-Buffer's: one more
            # camera ray per pixel, intersected but carrying no radiance.
            passes.append((last, None))
        for ti, j in passes:
            if j is None:
                px = py = None
                weight, channel = 0.0, True
            else:
                if spp == 1:
                    px = py = None                      # pixel centres, made per chunk
                else:
                    px, py = pixel_positions(width, height, p.subpixel[ti][j])
                    px, py = px.ravel(), py.ravel()
                weight, channel = sample_weight, (ti == last) and spp == 1
            cam_rays = _CameraRays(basis, float(times[ti]), px, py, weight, channel, p.c)
            # A block of pixels at a time keeps the rays in flight to a bounded size.
            for start in range(0, n_pix, PIXEL_BLOCK):
                stop = min(start + PIXEL_BLOCK, n_pix)
                step = self._chunk(stop - start)
                jobs = [(cam_rays, a, min(a + step, stop)) for a in range(start, stop, step)]
                stats["camera_rays"] += stop - start
                self._trace(ctx, jobs, pool, rgb, ch_lam, ch_tri, stats)
        t_traced = time.perf_counter()

        planes = {"rgb": np.empty((height, width, 3), np.float32),
                  "t": np.empty((height, width), np.float32),
                  "z": np.empty((height, width), np.float32),
                  "prim_id": np.empty((height, width), np.uint32),
                  "obj_id": np.empty((height, width), np.uint32)}
        d_plane = np.empty((height, width), np.float32)
        flat = [a.reshape(n_pix, -1) if k == "rgb" else a.ravel() for k, a in planes.items()]
        betas, gammas = p.frame_beta, p.frame_gamma
        frame_of_tri = ctx.frame_of_tri
        geometry = ctx.geometry

        def finish(first: int, stop: int) -> None:
            """The Image's planes, and D of the surface seen through each pixel centre (0:
            nothing; 1 / (gamma (1 + d.beta)), beta that of the surface's frame)."""
            kernels.image_channels(ch_lam, ch_tri, rgb, float(times[-1]), float(p.c),
                                   geometry.prim_id, geometry.obj_index, *flat, first, stop)
            kernels.doppler_channel(ch_tri, frame_of_tri, betas, gammas, width, height,
                                    float(basis.tan_half_fov), float(basis.aspect),
                                    basis.forward, basis.right, basis.up, d_plane.ravel(),
                                    first, stop)

        _in_slices(pool, self.threads, n_pix, finish)
        channels = dict(planes, extra={"D": d_plane})
        check_frame_range(p.scene, p.vertex_extents, times, channels["t"], channels["z"],
                          channels["obj_id"], linear=True,
                          remedy="move the scene nearer the origin and its frames' origin "
                          "events nearer the camera's (the T-Buffer re-references them)")
        t_end = time.perf_counter()                 # the output arrays are part of the frame

        rays_total = stats["camera_rays"] + stats["secondary_rays"] + stats["shadow_rays"]
        trace_s = t_traced - t_built
        timings = {"build": t_built - t_start, "bvh_build": self._build_seconds,
                   "jit_compile": jit_s, "trace": trace_s,
                   "intersect": stats["intersect_s"], "shade": stats["shade_s"],
                   "shadow": stats["shadow_s"], "total": t_end - t_start}
        info = {"renderer": "raytrace_ref", "device": f"CPU, Embree (embreex), {self.threads} threads",
                **p.info, "samples": len(times), "imaging_times": [float(t) for t in times],
                "spp": spp, "max_depth": p.max_depth, "shadows": p.shadows,
                "fresnel": self.fresnel, "threads": self.threads,
                "camera_rays": stats["camera_rays"], "secondary_rays": stats["secondary_rays"],
                "shadow_rays": stats["shadow_rays"], "rays": rays_total,
                "embree_queries": stats["queries"],
                "rays_per_second": rays_total / trace_s if trace_s > 0 else float("nan"),
                "embree_queries_per_second": stats["queries"] / trace_s if trace_s > 0 else float("nan"),
                "epsilon": ctx.eps,
                "stage_timings_note": ("intersect/shade/shadow: seconds summed over worker "
                                       "threads; bvh_build (part of build): BVHs and triangle "
                                       "arrays, 0 when reused; jit_compile: kernels.py compiled "
                                       "or loaded, once per process, not in total")}
        if p.doppler is not None:
            info["doppler"] = {"searchlight": p.searchlight,
                               "method": "direct integration, 1 nm"}
        return Image(timings=timings, info=info, **channels)

    def _get_pool(self):
        """The worker threads, started once and kept between frames."""
        if self.threads <= 1:
            return None
        if self._pool is None:
            self._pool = ThreadPoolExecutor(self.threads)
        return self._pool

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass

    # ------------------------------------------------------------------ setup

    def _setup(self, prepared: PreparedScene) -> _Context:
        """The tracer's own setup of a prepared scene, once per prepared scene: its checks
        (validate.py), BVHs and triangle arrays (_prepare) and the workers' _Context."""
        if prepared is self._prepared:
            self._build_seconds = 0.0
            return self._ctx
        self._prepared = None
        validate_scene(prepared.scene)
        geometry, scenes, offsets = self._prepare(prepared)
        self._ctx = self._context(prepared, geometry, scenes, offsets)
        self._prepared = prepared
        return self._ctx

    def _prepare(self, prepared: PreparedScene):
        """Triangles (in the frames' linear coordinates, frames.shift_to_linear) and BVHs of
        the prepared scene, rebuilt only when its geometry or its frames' origin offsets
        change (repeated renders of one scene, e.g. an animation or other velocities, reuse
        them). The seconds spent building them are kept in self._build_seconds (0 when
        reused). Returns (geometry, BVHs, offsets (F, 4))."""
        offsets = prepared.frame_offset
        key = prepared.geometry_key
        if np.any(offsets[:, :3]):          # frame origins move the rest geometry (frames.py)
            key = (key, offsets[:, :3].tobytes())
        self._build_seconds = 0.0
        if key != self._geometry_key:
            t0 = time.perf_counter()
            self._geometry_key = None
            geometry = shift_to_linear(prepared.geometry, offsets)
            self._geometry, self._scenes = geometry, FrameScenes(geometry)
            self._per_tri = _per_triangle(geometry)
            self._geometry_key = key
            self._build_seconds = time.perf_counter() - t0
        return self._geometry, self._scenes, offsets

    def _context(self, prepared: PreparedScene, geometry: SceneGeometry, scenes: FrameScenes,
                 offsets: np.ndarray) -> _Context:
        p = prepared
        # Frame velocities are not part of the geometry key: take them from this scene.
        transforms = frame_transforms(p.frame_matrices)
        scenes = scenes.bind(transforms)
        pt = self._per_tri
        eps = EPS_RELATIVE * pt["scale"]
        opacity_of_tri = pt["opacity"]
        doppler = p.doppler is not None
        li = p.lights
        # rest -> linear coordinates: each light moved by its frame's offset
        lights = [LightSource(int(li.frame[i]), li.position[i] + offsets[li.frame[i], :3],
                              li.rgb[i], li.spectrum[i] if doppler else None)
                  for i in range(li.count)]
        lambert = p.lambert
        shadows = p.shadows
        shader = LambertShader(lights, transforms, p.c, scenes, opacity_of_tri, shadows, eps)
        # The fused loop shades opaque diffuse hits without Doppler spectra or shadow rays;
        # every other hit takes the general (numpy) path below.
        fused = self.fused and not doppler and not (lambert and shadows and lights)
        palette = (_palette_arrays(p.doppler.palettes)
                   if doppler and p.doppler.palettes is not None else {})
        simple = pt["simple"] if fused else np.zeros(p.triangle_count, bool)
        return _Context(
            scene=p.scene, geometry=geometry, transforms=transforms, scenes=scenes, shader=shader,
            color_of_tri=pt["color"], reflectivity_of_tri=pt["reflectivity"],
            transmission_of_tri=pt["transmission"], ior_of_tri=pt["ior"],
            opacity_of_tri=opacity_of_tri,
            lambert=lambert, ambient=float(p.ambient),
            background=np.asarray(p.background, np.float64),
            max_depth=int(p.max_depth),
            min_weight=MIN_THROUGHPUT / (p.time_count * p.spp),
            eps=eps, c=float(p.c), fresnel=self.fresnel, doppler=doppler,
            searchlight=p.searchlight,
            frame_of_tri=scenes.frame_of_tri, simple_of_tri=simple,
            diffuse_of_tri=pt["diffuse"],
            **{k: pt[k] for k in ("corner_row", "corner_vertex", "corner_normal",
                                  "corner_smooth", "corner_uv", "corner_factor",
                                  "corner_texture", "texels", "texture_info")},
            obj_from_cam=np.ascontiguousarray([tf.object_from_camera for tf in transforms]),
            cam_from_obj=np.ascontiguousarray([tf.camera_from_object for tf in transforms]),
            light_frame=np.array([li.frame for li in lights], np.int64),
            light_pos=np.array([li.position for li in lights], np.float64).reshape(-1, 3),
            light_rgb=np.array([li.rgb for li in lights], np.float64).reshape(-1, 3),
            **palette)

    # ------------------------------------------------------------------ wavefront

    def _chunk(self, n: int) -> int:
        if self.chunk_size:
            return self.chunk_size
        return int(min(32768, max(2048, math.ceil(n / (4 * self.threads)))))

    def _trace(self, ctx: _Context, jobs: list, pool, rgb, ch_lam, ch_tri, stats) -> None:
        """Trace the camera-ray chunks `jobs` ((_CameraRays, first pixel, stop)) and every
        ray they spawn; add radiance into rgb (P, 3), channels into ch_lam, ch_tri (P,)."""
        # Camera chunks cover disjoint pixels, so their workers add radiance and channels
        # straight into the image (no serial pass); secondary rays may share pixels across
        # chunks and are added here, in order.
        work = [lambda job=job: _step(ctx, job[0].make(*job[1:]), (rgb, ch_lam, ch_tri))
                for job in jobs]
        while work:
            if pool is None or len(work) == 1:
                results = [w() for w in work]
            else:
                results = list(pool.map(lambda w: w(), work))
            spawned = []
            for r in results:
                if len(r.pixel):
                    kernels.scatter_add(rgb, r.pixel, r.rgb)
                ch_lam[r.channel_pixel] = r.channel_lam
                ch_tri[r.channel_pixel] = r.channel_tri
                for k, v in r.stats.items():
                    stats[k] = stats.get(k, 0) + v
                spawned.append(r.spawned)
            rays = Rays.concat(spawned)
            stats["secondary_rays"] += len(rays)
            work = [lambda ch=ch: _step(ctx, ch) for ch in rays.chunks(self._chunk(len(rays)))] \
                if len(rays) else []


def _in_slices(pool, parts: int, n: int, fn) -> None:
    """fn(first, stop) over `parts` equal slices of range(n), on the pool when there is one."""
    bounds = [(n * i // parts, n * (i + 1) // parts) for i in range(parts)]
    if pool is None:
        for a, b in bounds:
            fn(a, b)
    else:
        list(pool.map(lambda ab: fn(*ab), bounds))


class _CameraRays:
    """Backward light rays from the imaging event (x_from, t_from) of one camera sample,
    made a chunk of pixels at a time inside the worker that traces them. px, py (P,): the
    continuous pixel coordinates, or None for the pixel centres."""

    def __init__(self, basis, t_from: float, px, py, weight: float, channel: bool, c: float):
        self.basis, self.t_from, self.weight, self.channel, self.c = basis, t_from, weight, channel, c
        self.px = np.zeros(0) if px is None else np.ascontiguousarray(px, np.float64)
        self.py = np.zeros(0) if py is None else np.ascontiguousarray(py, np.float64)
        self.centres = px is None

    def make(self, first: int, stop: int) -> Rays:
        b, n = self.basis, stop - first
        x, u, weight = np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3))
        t, ut, pixel = np.empty(n), np.empty(n), np.empty(n, np.int64)
        kernels.camera_rays(self.px, self.py, first, self.centres, b.width, b.height,
                            float(b.tan_half_fov), float(b.aspect), b.forward, b.right, b.up,
                            np.asarray(b.position, np.float64), self.t_from, -1.0 / self.c,
                            self.weight, x, t, u, ut, weight, pixel)
        return Rays(x=x, t=t, u=u, ut=ut, weight=weight, pixel=pixel,
                    depth=np.zeros(n, np.int32), layers=np.zeros(n, np.int32),
                    channel=np.full(n, self.channel), doppler=np.ones(n))


def _per_triangle(geometry: SceneGeometry) -> dict:
    """Material arrays per triangle (T,) float64 / (T, 3), and the scene's size: these depend
    on the geometry only, so they are computed once with the BVHs."""
    if geometry.triangle_count:
        verts = np.concatenate([geometry.v0, geometry.v1, geometry.v2]).astype(np.float64)
        scale = max(float(np.abs(verts).max()),
                    float(np.linalg.norm(verts.max(0) - verts.min(0))), 1e-6)
    else:
        scale = 1.0
    obj = geometry.obj_index.astype(np.int64)
    out = {"scale": scale,
           "color": np.ascontiguousarray(geometry.color.astype(np.float64)[obj]).reshape(-1, 3),
           "reflectivity": geometry.reflectivity.astype(np.float64)[obj],
           "transmission": geometry.transmission.astype(np.float64)[obj],
           "ior": geometry.ior.astype(np.float64)[obj],
           "opacity": geometry.opacity.astype(np.float64)[obj]}
    out["diffuse"] = out["opacity"] * np.maximum(1.0 - out["reflectivity"] - out["transmission"],
                                                 0.0)
    out["simple"] = ((out["opacity"] >= 1.0) & (out["reflectivity"] == 0.0)
                     & (out["transmission"] == 0.0))
    rows = np.nonzero(geometry.shading_index >= 0)[0]
    k = geometry.shading_index[rows]
    out["corner_row"] = (geometry.shading_index.astype(np.int64) if len(rows)
                         else np.zeros(0, np.int64))
    out["corner_vertex"] = np.zeros((len(geometry.corner_normals), 3, 3))
    out["corner_vertex"][k] = np.stack([geometry.v0[rows], geometry.v1[rows], geometry.v2[rows]],
                                       axis=1)
    out["corner_normal"] = np.ascontiguousarray(geometry.corner_normals, np.float64)
    out["corner_smooth"] = np.ascontiguousarray(geometry.smooth, np.bool_)
    out["corner_uv"] = np.ascontiguousarray(geometry.corner_uv, np.float64)
    out["corner_factor"] = np.ascontiguousarray(geometry.factor, np.float64)
    out["corner_texture"] = geometry.texture.astype(np.int64)
    info, texels, first = np.zeros((max(len(geometry.textures), 1), 3), np.int64), [], 0
    for t, tex in enumerate(geometry.textures):
        info[t] = first, tex.shape[1], tex.shape[0]
        texels.append(tex.reshape(-1, 3).astype(np.float64))
        first += tex.shape[0] * tex.shape[1]
    out["texels"] = np.concatenate(texels) if texels else np.zeros((1, 3))
    out["texture_info"] = info
    return out


def _palette_arrays(pal) -> dict:
    """The _Context's palette fields of a Doppler scene with textured or base-coloured
    triangles: its palettes (tbuffer.textures.DopplerPalettes, prepared.doppler.palettes) as
    flat arrays."""
    flat = pal.__dict__.get("_tracer_arrays")
    if flat is None:
        info = np.zeros((len(pal.maps), 3), np.int64)
        first = 0
        for i, m in enumerate(pal.maps):
            info[i] = first, m.shape[1], m.shape[0]
            first += m.size
        flat = pal.__dict__["_tracer_arrays"] = {
            "palette_row": pal.row_map.astype(np.int64), "palette_info": info,
            "palette_index": np.concatenate([m.ravel() for m in pal.maps]).astype(np.int64),
            "palette_color": np.asarray(pal.colors, np.float64)}
    return flat


def _palette_texels(ctx: _Context, maps: np.ndarray, u: np.ndarray, v: np.ndarray):
    """The four texels around (u, v) (v = 0: the bottom row) of palette maps maps (N,), as
    the bilinear texture lookup: (palette colour indices (N, 4), bilinear weights (N, 4))."""
    first, w, h = ctx.palette_info[maps].T
    x, y = u * w - 0.5, (1.0 - v) * h - 0.5
    x0, y0 = np.floor(x), np.floor(y)
    ax, ay = x - x0, y - y0
    c0, r0 = x0.astype(np.int64) % w, y0.astype(np.int64) % h
    c1, r1 = (c0 + 1) % w, (r0 + 1) % h
    idx = ctx.palette_index
    index = np.stack([idx[first + r0 * w + c0], idx[first + r0 * w + c1],
                      idx[first + r1 * w + c0], idx[first + r1 * w + c1]], axis=1)
    weight = np.stack([(1 - ax) * (1 - ay), ax * (1 - ay), (1 - ax) * ay, ax * ay], axis=1)
    return index, weight


def _surface_at(ctx: _Context, tri: np.ndarray, p: np.ndarray):
    """Barycentric coordinates (dot-product form) of frame points p (N, 3) in their triangles
    tri (N,), for the smooth or textured ones: (i (n,) their rows in tri, b (n, 3))."""
    if not len(ctx.corner_row):
        return np.zeros(0, np.int64), np.zeros((0, 3))
    i = np.nonzero(ctx.corner_row[tri] >= 0)[0]
    v = ctx.corner_vertex[ctx.corner_row[tri[i]]]
    e1, e2, q = v[:, 1] - v[:, 0], v[:, 2] - v[:, 0], p[i] - v[:, 0]
    d00, d01, d11 = dot(e1, e1), dot(e1, e2), dot(e2, e2)
    d20, d21 = dot(q, e1), dot(q, e2)
    den = d00 * d11 - d01 * d01
    b1 = (d11 * d20 - d01 * d21) / den
    b2 = (d00 * d21 - d01 * d20) / den
    return i, np.stack([1.0 - b1 - b2, b1, b2], axis=1)


def _texel(ctx: _Context, texture: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Bilinear texels (N, 3) of textures texture (N,) at (u, v) (v = 0: the bottom row),
    wrap mode repeat."""
    first, w, h = ctx.texture_info[texture].T
    x, y = u * w - 0.5, (1.0 - v) * h - 0.5
    x0, y0 = np.floor(x), np.floor(y)
    ax, ay = (x - x0)[:, None], (y - y0)[:, None]
    c0, r0 = x0.astype(np.int64) % w, y0.astype(np.int64) % h
    c1, r1 = (c0 + 1) % w, (r0 + 1) % h
    t = ctx.texels
    return ((1 - ay) * ((1 - ax) * t[first + r0 * w + c0] + ax * t[first + r0 * w + c1])
            + ay * ((1 - ax) * t[first + r1 * w + c0] + ax * t[first + r1 * w + c1]))


def _lift(transform: FrameTransform, p: np.ndarray, tp: np.ndarray, normal: np.ndarray,
          distance: float):
    """Rest-frame points p (N, 3) at times tp (N,), moved `distance` along normal (N, 3)
    at the same rest time -> events (x (N, 3), t (N,)) in S."""
    return apply(transform.camera_from_object, p + distance * normal, tp)


def _doppler_local(ctx: _Context, rays: Rays, ut_f, loc, color, ambient, terms, palette=None):
    """Spectral local colour (len(loc), 3) of hits loc: D = rays.doppler * ut / ut_f.
    palette: None, or (index (N, 4), weight (N, 4)) per hit of rays, index -1 where the hit
    is not on a palette map: there the colour is the four palette colours' spectral colours
    (each integrated on its own) blended with the bilinear weights."""
    from tbuffer.spectral import doppler_rgb_direct
    log_d = np.log(rays.doppler[loc] * rays.ut[loc] / ut_f[loc])
    if palette is None or not np.any(palette[0][loc, 0] >= 0):
        return doppler_rgb_direct(color[loc], log_d, ambient, terms, ctx.searchlight)
    index, weight = palette[0][loc], palette[1][loc].copy()
    for k in (3, 2, 1):                # a colour met twice among the four: integrated once
        for j in range(k):
            same = (index[:, k] == index[:, j]) & (weight[:, k] > 0.0)
            weight[same, j] += weight[same, k]
            weight[same, k] = 0.0
    plain = np.nonzero(index[:, 0] < 0)[0]
    on_map = index[:, 0] >= 0
    j, k = np.nonzero(on_map[:, None] & (weight > 0.0))
    owner = np.concatenate([plain, j])
    colors = np.concatenate([color[loc[plain]], ctx.palette_color[index[j, k]]])
    w = np.concatenate([np.ones(len(plain)), weight[j, k]])
    terms = [(key, scale, np.asarray(wl)[owner], np.asarray(ldl)[owner])
             for key, scale, wl, ldl in terms]
    rgb = doppler_rgb_direct(colors, log_d[owner], ambient, terms, ctx.searchlight)
    out = np.zeros((len(loc), 3))
    np.add.at(out, owner, w[:, None] * rgb)
    return out


def _step(ctx: _Context, rays: Rays, into=None) -> _StepResult:
    """Intersect one chunk of rays, shade the hits, and return the rays they spawn.
    into: (rgb, ch_lam, ch_tri) to add this chunk's radiance and channels to directly
    (only when no other chunk in flight touches its pixels); else they are returned."""
    stats = {"intersect_s": 0.0, "shade_s": 0.0, "shadow_s": 0.0, "queries": 0,
             "shadow_rays": 0}
    t0 = time.perf_counter()
    lam, tri, queries = ctx.scenes.nearest(rays.x, rays.t, rays.u, rays.ut)
    stats["queries"] += queries
    t1 = time.perf_counter()
    stats["intersect_s"] += t1 - t0

    chan = np.nonzero(rays.channel)[0]
    # Misses and opaque diffuse hits in one fused loop; the rest below, per frame.
    fused_rgb = np.empty((len(rays), 3))
    done = np.empty(len(rays), bool)
    kernels.shade_simple(rays.x, rays.t, rays.u, rays.ut, rays.weight, lam, tri,
                         ctx.frame_of_tri, ctx.simple_of_tri, ctx.scenes.normal,
                         ctx.corner_row, ctx.corner_vertex, ctx.corner_normal,
                         ctx.corner_smooth, ctx.corner_uv, ctx.corner_factor,
                         ctx.corner_texture, ctx.texels, ctx.texture_info,
                         ctx.color_of_tri, ctx.diffuse_of_tri, ctx.obj_from_cam,
                         ctx.cam_from_obj, ctx.lambert, ctx.ambient, ctx.background,
                         ctx.light_frame, ctx.light_pos, ctx.light_rgb, ctx.c, fused_rgb, done)
    out_pix, out_rgb, spawned = [rays.pixel], [fused_rgb], []
    hit = np.nonzero(~done)[0]
    if len(hit):
        frame_of_hit = ctx.frame_of_tri[tri[hit]]
        for f in np.unique(frame_of_hit):
            idx = hit[frame_of_hit == f]
            pix, rgb, new = _shade_frame(ctx, int(f), rays.take(idx), lam[idx], tri[idx], stats)
            out_pix.append(pix)
            out_rgb.append(rgb)
            spawned.extend(new)
    if into is not None:
        rgb_img, ch_lam, ch_tri = into
        for pix, val in zip(out_pix, out_rgb):
            kernels.scatter_add(rgb_img, pix, val)
        ch_lam[rays.pixel[chan]] = lam[chan]
        ch_tri[rays.pixel[chan]] = tri[chan]
        out_pix, out_rgb, chan = [], [], chan[:0]
    stats["shade_s"] += time.perf_counter() - t1 - stats["shadow_s"]
    return _StepResult(
        pixel=np.concatenate(out_pix) if out_pix else np.zeros(0, np.int64),
        rgb=np.concatenate(out_rgb) if out_rgb else np.zeros((0, 3)),
        spawned=Rays.concat(spawned), channel_pixel=rays.pixel[chan],
        channel_lam=lam[chan], channel_tri=tri[chan], stats=stats)


def _shade_frame(ctx: _Context, f: int, rays: Rays, lam: np.ndarray, tri: np.ndarray,
                 stats: dict):
    """Hits (N) on surfaces at rest in frame f: local colour and secondary rays."""
    tf = ctx.transforms[f]
    x_f, t_f = apply(tf.object_from_camera, rays.x, rays.t)
    u_f, ut_f = apply(tf.object_from_camera, rays.u, rays.ut)
    p = x_f + lam[:, None] * u_f                       # hit point in S_f
    tp = t_f + lam * ut_f                              # and its S_f time
    speed = np.linalg.norm(u_f, axis=1)
    incident = u_f / speed[:, None]                    # unit backward direction in S_f
    eta_in = -ctx.c * ut_f / speed                     # index of the medium the ray is in
    n_geo = ctx.scenes.normal[tri]
    normal = face_forward(n_geo, incident)       # geometric: optics and shadow-ray lifts

    alpha = ctx.opacity_of_tri[tri]
    rho = ctx.reflectivity_of_tri[tri]
    tau = ctx.transmission_of_tri[tri]
    color = ctx.color_of_tri[tri]
    # smooth or textured triangles: colour x factor x texel; the smooth normal
    corner_i, bary = _surface_at(ctx, tri, p)
    shade_normal = normal
    palette = None                     # Doppler: palette texels and weights of the hits
    if len(corner_i):
        row = ctx.corner_row[tri[corner_i]]
        texture = ctx.corner_texture[row]
        color = color.copy()
        color[corner_i] *= ctx.corner_factor[row]
        j = np.nonzero(texture >= 0)[0]
        if len(j):
            uv = np.einsum("nk,nkc->nc", bary[j], ctx.corner_uv[row[j]])
            color[corner_i[j]] *= _texel(ctx, texture[j], uv[:, 0], uv[:, 1])
        if ctx.doppler and ctx.palette_row is not None:
            maps = ctx.palette_row[row]
            j = np.nonzero(maps >= 0)[0]
            if len(j):
                uv = np.einsum("nk,nkc->nc", bary[j], ctx.corner_uv[row[j]])
                palette = (np.full((len(rays), 4), -1, np.int64), np.zeros((len(rays), 4)))
                palette[0][corner_i[j]], palette[1][corner_i[j]] = _palette_texels(
                    ctx, maps[j], uv[:, 0], uv[:, 1])
        j = np.nonzero(ctx.corner_smooth[row])[0]
        if len(j):
            n = np.einsum("nk,nkc->nc", bary[j], ctx.corner_normal[row[j]])
            n /= np.linalg.norm(n, axis=1, keepdims=True)
            flipped = dot(n_geo[corner_i[j]], incident[corner_i[j]]) > 0.0
            shade_normal = normal.copy()
            shade_normal[corner_i[j]] = np.where(flipped[:, None], -n, n)
    w = rays.weight
    diffuse = alpha * np.maximum(1.0 - rho - tau, 0.0)

    # Local colour, only where it counts.
    rgb = np.zeros((len(rays), 3))
    loc = np.nonzero(diffuse > 0.0)[0]
    if len(loc):
        if ctx.lambert:
            x_cam = rays.x[loc] + lam[loc, None] * rays.u[loc]
            t_cam = rays.t[loc] + lam[loc] * rays.ut[loc]
            x_sh, t_sh = _lift(tf, p[loc], tp[loc], normal[loc], ctx.eps)
            receivers = Receivers(f, x_cam, t_cam, p[loc], shade_normal[loc], x_sh, t_sh,
                                  None if shade_normal is normal else normal[loc])
            if ctx.doppler:
                terms = [(*light.spectrum, weight, log_dl) for light, weight, log_dl
                         in ctx.shader.light_terms(receivers, stats)]
                local = _doppler_local(ctx, rays, ut_f, loc, color, ctx.ambient, terms, palette)
            else:
                local = color[loc] * (ctx.ambient + ctx.shader.irradiance(receivers, stats))
        elif ctx.doppler:
            local = _doppler_local(ctx, rays, ut_f, loc, color, 1.0, [], palette)
        else:
            local = color[loc]
        rgb[loc] = w[loc] * diffuse[loc, None] * local

    # Secondary rays.
    new: list[Rays] = []
    bounce = rays.depth < ctx.max_depth
    fresnel = np.zeros(len(rays))
    refr_dir = np.zeros((len(rays), 3))
    eta_to = np.ones(len(rays))
    tir = np.zeros(len(rays), bool)
    glass = np.nonzero((tau > 0.0) & bounce)[0]
    if len(glass):
        entering = dot(incident[glass], n_geo[glass]) < 0.0
        eta_to[glass] = np.where(entering, ctx.ior_of_tri[tri[glass]], 1.0)
        d_t, tir_g, cos_i, cos_t = refract(incident[glass], normal[glass], eta_in[glass],
                                           eta_to[glass])
        refr_dir[glass], tir[glass] = d_t, tir_g
        if ctx.fresnel:
            fresnel[glass] = fresnel_dielectric(cos_i, cos_t, eta_in[glass], eta_to[glass], tir_g)
        else:
            fresnel[glass] = np.where(tir_g, 1.0, 0.0)
    w_refl = w * (alpha * (rho + tau * fresnel))[:, None]
    w_refr = w * (alpha * tau * (1.0 - fresnel))[:, None]
    w_pass = w * (1.0 - alpha)[:, None]

    def spawn(mask, origin_sign, dir_f, ut_dir_f, weight, depth, layers):
        i = np.nonzero(mask & (weight.max(axis=1) >= ctx.min_weight))[0]
        if not len(i):
            return
        x0, t0 = _lift(tf, p[i], tp[i], normal[i], origin_sign * ctx.eps)
        if dir_f is None:                             # straight on: same 4-direction
            u, ut = rays.u[i], rays.ut[i]
            q = rays.doppler[i]
        else:
            u, ut = apply(tf.camera_from_object, dir_f[i], ut_dir_f[i])
            # The photon keeps its frequency in S_f: nu_S' / nu_S = (ut'/ut'_f) (ut_f/ut).
            q = rays.doppler[i] * (rays.ut[i] / ut_f[i]) * (ut_dir_f[i] / ut)
        new.append(Rays(x=x0, t=t0, u=u, ut=ut, weight=weight[i], pixel=rays.pixel[i],
                        depth=depth[i], layers=layers[i], channel=np.zeros(len(i), bool),
                        doppler=q))

    # A reflected ray stays in the medium it came through; a refracted one travels at
    # c / eta_to in S_f (a 4-direction (n', -eta/c) there).
    spawn(bounce, +1.0, reflect(incident, normal), -eta_in / ctx.c, w_refl,
          rays.depth + 1, rays.layers)
    spawn(bounce & ~tir & (tau > 0.0), -1.0, refr_dir, -eta_to / ctx.c, w_refr,
          rays.depth + 1, rays.layers)
    spawn(rays.layers < MAX_LAYERS, -1.0, None, None, w_pass, rays.depth, rays.layers + 1)
    return rays.pixel, rgb, new
