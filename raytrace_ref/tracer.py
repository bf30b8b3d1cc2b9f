"""The REST-frame reference ray tracer (DESIGN.md section 2, README "Reference ray tracer").

Wavefront loop: a batch of rays (all pixels of one camera sample, then the rays they
spawn) is cut into chunks; each chunk is intersected, shaded and split into its secondary
rays by one worker thread (embreex queries and the numpy work release the GIL). The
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

from tbuffer.camera import imaging_times
from tbuffer.checks import check_renderable
from tbuffer.geometry import SceneGeometry, build_geometry, geometry_key
from tbuffer.image import BACKGROUND_ID, Image
from tbuffer.lights import light_rgb
from tbuffer.relativity import doppler_factor

from .embree_scene import FrameScenes
from .frames import FrameTransform, apply, frame_transforms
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
    """

    def __init__(self, threads: int | None = None, chunk_size: int | None = None,
                 fresnel: bool = True):
        self.threads = validate_threads(threads) or os.cpu_count() or 1
        self.chunk_size = validate_threads(chunk_size)
        self.fresnel = bool(fresnel)
        self._geometry_key = None
        self._geometry: SceneGeometry | None = None
        self._scenes: FrameScenes | None = None

    def render(self, scene) -> Image:
        """Render `scene`. RGB averages camera.samples imaging times x render.spp pixel
        positions; T, Z, ID and OBJ are those of the pixel-centre ray at the latest
        imaging time, as in the T-Buffer."""
        t_start = time.perf_counter()
        validate_scene(scene)
        geometry, scenes = self._prepare(scene)
        check_renderable(scene, geometry)
        ctx = self._context(scene, geometry, scenes)
        t_built = time.perf_counter()

        cam = scene.camera
        basis = cam.basis()
        width, height = cam.width, cam.height
        n_pix = width * height
        times = imaging_times(cam)
        spp = scene.render.spp
        sample_weight = 1.0 / (len(times) * spp)

        rgb = np.zeros((n_pix, 3))
        ch_lam = np.full(n_pix, np.inf)
        ch_tri = np.full(n_pix, -1, np.int64)
        stats = {"camera_rays": 0, "secondary_rays": 0, "shadow_rays": 0, "queries": 0,
                 "intersect_s": 0.0, "shade_s": 0.0, "shadow_s": 0.0}
        pool = ThreadPoolExecutor(self.threads) if self.threads > 1 else None
        try:
            last = len(times) - 1
            passes = [(ti, j) for ti in range(len(times)) for j in range(spp)]
            if spp > 1:
                # Channels come from the pixel centres, like the T-Buffer's: one more
                # camera ray per pixel, intersected but carrying no radiance.
                passes.append((last, None))
            for ti, j in passes:
                if j is None:
                    px, py = pixel_positions(cam, 1, ti, 0)
                    weight, channel = 0.0, True
                else:
                    px, py = pixel_positions(cam, spp, ti, j)
                    weight, channel = sample_weight, (ti == last) and spp == 1
                px, py = px.ravel(), py.ravel()
                # A block of pixels at a time keeps the rays in flight to a bounded size.
                for start in range(0, n_pix, PIXEL_BLOCK):
                    block = slice(start, min(start + PIXEL_BLOCK, n_pix))
                    d = basis.pixel_directions(px[block], py[block])
                    rays = self._camera_rays(basis, float(times[ti]), d, weight, channel,
                                             scene.c, first_pixel=start)
                    stats["camera_rays"] += len(rays)
                    self._trace(ctx, rays, pool, rgb, ch_lam, ch_tri, stats)
        finally:
            if pool is not None:
                pool.shutdown()
        t_traced = time.perf_counter()

        hit = ch_tri >= 0
        prim = np.full(n_pix, BACKGROUND_ID, np.uint32)
        obj = np.full(n_pix, BACKGROUND_ID, np.uint32)
        prim[hit] = geometry.prim_id[ch_tri[hit]]
        obj[hit] = geometry.obj_index[ch_tri[hit]]
        z = np.where(hit, ch_lam, np.inf)
        t_chan = np.where(hit, float(times[-1]) - z / scene.c, -np.inf)
        t_end = time.perf_counter()

        rays_total = stats["camera_rays"] + stats["secondary_rays"] + stats["shadow_rays"]
        trace_s = t_traced - t_built
        timings = {"build": t_built - t_start, "trace": trace_s,
                   "intersect": stats["intersect_s"], "shade": stats["shade_s"],
                   "shadow": stats["shadow_s"], "total": t_end - t_start}
        info = {"renderer": "raytrace_ref", "device": f"CPU, Embree (embreex), {self.threads} threads",
                "scene": scene.name, "triangles": geometry.triangle_count,
                "polygons": geometry.polygons, "degenerate_skipped": geometry.degenerate,
                "samples": len(times), "imaging_times": [float(t) for t in times], "spp": spp,
                "max_depth": scene.render.max_depth, "shadows": bool(scene.render.shadows),
                "fresnel": self.fresnel, "threads": self.threads,
                "camera_rays": stats["camera_rays"], "secondary_rays": stats["secondary_rays"],
                "shadow_rays": stats["shadow_rays"], "rays": rays_total,
                "embree_queries": stats["queries"],
                "rays_per_second": rays_total / trace_s if trace_s > 0 else float("nan"),
                "embree_queries_per_second": stats["queries"] / trace_s if trace_s > 0 else float("nan"),
                "epsilon": ctx.eps,
                "stage_timings_note": "intersect/shade/shadow: seconds summed over worker threads"}
        if scene.render.doppler:
            info["doppler"] = {"searchlight": bool(scene.render.searchlight),
                               "method": "direct integration, 1 nm"}
        return Image(rgb=rgb.reshape(height, width, 3).astype(np.float32),
                     t=t_chan.reshape(height, width).astype(np.float32),
                     z=z.reshape(height, width).astype(np.float32),
                     prim_id=prim.reshape(height, width), obj_id=obj.reshape(height, width),
                     timings=timings, info=info,
                     extra={"D": self._doppler_channel(scene, basis, geometry, ch_tri)
                            .reshape(height, width)})

    @staticmethod
    def _doppler_channel(scene, basis, geometry, ch_tri) -> np.ndarray:
        """D (P,) float32 of the first surface seen through each pixel centre (0: nothing),
        1 / (gamma (1 + d.beta)) with beta the velocity of the surface's frame."""
        cam = scene.camera
        ys, xs = np.divmod(np.arange(cam.width * cam.height), cam.width)
        out = np.zeros(len(ch_tri), np.float32)
        hit = np.nonzero(ch_tri >= 0)[0]
        frame = geometry.frame_index[ch_tri[hit]]
        d = basis.pixel_directions(xs[hit] + 0.5, ys[hit] + 0.5)
        for f in np.unique(frame):
            sel = frame == f
            out[hit[sel]] = doppler_factor(d[sel], scene.frames[f].beta)
        return out

    # ------------------------------------------------------------------ setup

    def _prepare(self, scene):
        """Triangles and BVHs of the scene, rebuilt only when its objects change (repeated
        renders of one scene, e.g. an animation or other velocities, reuse them)."""
        key = geometry_key(scene)
        if key != self._geometry_key:
            self._geometry_key = None
            geometry = build_geometry(scene)
            self._geometry, self._scenes = geometry, FrameScenes(geometry)
            self._geometry_key = key
        return self._geometry, self._scenes

    def _context(self, scene, geometry: SceneGeometry, scenes: FrameScenes) -> _Context:
        # Frame velocities are not part of the geometry key: take them from this scene.
        betas = np.array([f.beta for f in scene.frames], np.float64)
        transforms = frame_transforms(betas, scene.c)
        scenes = scenes.bind(transforms)
        if geometry.triangle_count:
            verts = np.concatenate([geometry.v0, geometry.v1, geometry.v2]).astype(np.float64)
            scale = max(float(np.abs(verts).max()),
                        float(np.linalg.norm(verts.max(0) - verts.min(0))), 1e-6)
        else:
            scale = 1.0
        eps = EPS_RELATIVE * scale
        obj = geometry.obj_index.astype(np.int64)
        opacity_of_tri = geometry.opacity.astype(np.float64)[obj]
        doppler = bool(scene.render.doppler)
        if doppler:
            from tbuffer.spectral import light_spectrum
        lights = [LightSource(scene.frame_index(li.frame), np.asarray(li.position, np.float64),
                              light_rgb(li), light_spectrum(li) if doppler else None)
                  for li in scene.lights]
        shader = LambertShader(lights, transforms, scene.c, scenes, opacity_of_tri,
                               bool(scene.render.shadows), eps)
        return _Context(
            scene=scene, geometry=geometry, transforms=transforms, scenes=scenes, shader=shader,
            color_of_tri=geometry.color.astype(np.float64)[obj],
            reflectivity_of_tri=geometry.reflectivity.astype(np.float64)[obj],
            transmission_of_tri=geometry.transmission.astype(np.float64)[obj],
            ior_of_tri=geometry.ior.astype(np.float64)[obj], opacity_of_tri=opacity_of_tri,
            lambert=scene.render.shading == "lambert", ambient=float(scene.render.ambient),
            background=np.asarray(scene.render.background, np.float64),
            max_depth=int(scene.render.max_depth),
            min_weight=MIN_THROUGHPUT / (len(imaging_times(scene.camera)) * scene.render.spp),
            eps=eps, c=float(scene.c), fresnel=self.fresnel, doppler=doppler,
            searchlight=bool(scene.render.searchlight))

    @staticmethod
    def _camera_rays(basis, t_from: float, d: np.ndarray, weight: float, channel: bool,
                     c: float, first_pixel: int = 0) -> Rays:
        """Backward light rays from the imaging event (x_from, t_from), directions d (N, 3),
        for the pixels first_pixel, first_pixel + 1, ..."""
        n = len(d)
        return Rays(x=np.broadcast_to(basis.position, (n, 3)).copy(), t=np.full(n, t_from),
                    u=np.ascontiguousarray(d, np.float64), ut=np.full(n, -1.0 / c),
                    weight=np.full((n, 3), weight),
                    pixel=np.arange(first_pixel, first_pixel + n, dtype=np.int64),
                    depth=np.zeros(n, np.int32), layers=np.zeros(n, np.int32),
                    channel=np.full(n, channel), doppler=np.ones(n))

    # ------------------------------------------------------------------ wavefront

    def _chunk(self, n: int) -> int:
        if self.chunk_size:
            return self.chunk_size
        return int(min(32768, max(2048, math.ceil(n / (4 * self.threads)))))

    def _trace(self, ctx: _Context, rays: Rays, pool, rgb, ch_lam, ch_tri, stats) -> None:
        """Trace rays and everything they spawn; add radiance into rgb (P, 3), channels
        into ch_lam, ch_tri (P,)."""
        while len(rays):
            chunks = rays.chunks(self._chunk(len(rays)))
            if pool is None or len(chunks) == 1:
                results = [_step(ctx, ch) for ch in chunks]
            else:
                results = list(pool.map(lambda ch: _step(ctx, ch), chunks))
            spawned = []
            for r in results:
                if len(r.pixel):
                    for k in range(3):
                        rgb[:, k] += np.bincount(r.pixel, weights=r.rgb[:, k], minlength=len(rgb))
                ch_lam[r.channel_pixel] = r.channel_lam
                ch_tri[r.channel_pixel] = r.channel_tri
                for k, v in r.stats.items():
                    stats[k] = stats.get(k, 0) + v
                spawned.append(r.spawned)
            rays = Rays.concat(spawned)
            stats["secondary_rays"] += len(rays)


def _lift(transform: FrameTransform, p: np.ndarray, tp: np.ndarray, normal: np.ndarray,
          distance: float):
    """Rest-frame points p (N, 3) at times tp (N,), moved `distance` along normal (N, 3)
    at the same rest time -> events (x (N, 3), t (N,)) in S."""
    return apply(transform.camera_from_object, p + distance * normal, tp)


def _doppler_local(ctx: _Context, rays: Rays, ut_f, loc, color, ambient, terms):
    """Spectral local colour (len(loc), 3) of hits loc: D = rays.doppler * ut / ut_f."""
    from tbuffer.spectral import doppler_rgb_direct
    log_d = np.log(rays.doppler[loc] * rays.ut[loc] / ut_f[loc])
    return doppler_rgb_direct(color[loc], log_d, ambient, terms, ctx.searchlight)


def _step(ctx: _Context, rays: Rays) -> _StepResult:
    """Intersect one chunk of rays, shade the hits, and return the rays they spawn."""
    stats = {"intersect_s": 0.0, "shade_s": 0.0, "shadow_s": 0.0, "queries": 0,
             "shadow_rays": 0}
    t0 = time.perf_counter()
    lam, tri, queries = ctx.scenes.nearest(rays.x, rays.t, rays.u, rays.ut)
    stats["queries"] += queries
    t1 = time.perf_counter()
    stats["intersect_s"] += t1 - t0

    chan = np.nonzero(rays.channel)[0]
    out_pix, out_rgb, spawned = [], [], []
    live = rays.weight.max(axis=1) > 0.0
    miss = np.nonzero(live & (tri < 0))[0]
    if len(miss):
        out_pix.append(rays.pixel[miss])
        out_rgb.append(rays.weight[miss] * ctx.background)

    hit = np.nonzero(live & (tri >= 0))[0]
    frame_of_hit = ctx.scenes.frame_of_tri[tri[hit]]
    for f in np.unique(frame_of_hit):
        idx = hit[frame_of_hit == f]
        pix, rgb, new = _shade_frame(ctx, int(f), rays.take(idx), lam[idx], tri[idx], stats)
        out_pix.append(pix)
        out_rgb.append(rgb)
        spawned.extend(new)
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
    normal = face_forward(n_geo, incident)

    alpha = ctx.opacity_of_tri[tri]
    rho = ctx.reflectivity_of_tri[tri]
    tau = ctx.transmission_of_tri[tri]
    color = ctx.color_of_tri[tri]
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
            receivers = Receivers(f, x_cam, t_cam, p[loc], normal[loc], x_sh, t_sh)
            if ctx.doppler:
                terms = [(*light.spectrum, weight, log_dl) for light, weight, log_dl
                         in ctx.shader.light_terms(receivers, stats)]
                local = _doppler_local(ctx, rays, ut_f, loc, color, ctx.ambient, terms)
            else:
                local = color[loc] * (ctx.ambient + ctx.shader.irradiance(receivers, stats))
        elif ctx.doppler:
            local = _doppler_local(ctx, rays, ut_f, loc, color, 1.0, [])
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
