"""Local shading: the shared Lambert model of the README, with shadow rays.

Matches cl/resolve.cl term by term. In the receiver's rest frame S_f, with the triangle
normal n turned to face the viewer (for normals = "smooth", the vertex normals interpolated
at the hit, turned with the triangle's, and no light from behind the triangle's own plane),
each point light at rest in frame S_L lights
the receiver event e_P by the photon emitted at the retarded event of its worldline,
t_E = t_P - |x_P - x_L| / c in S_L. That photon's displacement (emission -> reception),
carried from S_L through S into S_f, gives the incident direction and the distance r it
travelled in S_f:  rgb = color * (ambient + sum_l I_l * max(0, cos) / r^2 * visibility_l).

Shadows: the photon's path is the straight (null) segment from the emission event to the
receiver event. It is tested against every occluder in the occluder's own rest frame (the
segment is transformed into each frame; see embree_scene.FrameScenes). Each surface it
crosses passes (1 - opacity) of the light; mirrors and glass are opaque to shadow rays
(caustics are not traced).

Doppler shading (render.doppler) uses light_terms: per light the same weight and the
photon's Doppler factor D_L onto the receiver; tracer.py integrates the shifted spectra
directly (tbuffer.spectral.doppler_rgb_direct, docs/doppler.md).
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from .frames import FrameTransform, apply
from .optics import dot

# Most surfaces a shadow ray may cross (partly opaque ones) before it counts as blocked.
MAX_SHADOW_LAYERS = 32


@dataclass
class LightSource:
    """A point light at rest in frame `frame`: position (3,) in that frame, rgb (3,);
    spectrum: (shape key, scale k) of tbuffer.spectral.light_spectrum, for Doppler shading."""
    frame: int
    position: np.ndarray
    rgb: np.ndarray
    spectrum: tuple | None = None


@dataclass
class Receivers:
    """Surface points to light, all at rest in one frame f. N points.

    x_camera (N, 3), t_camera (N,): the receiver events in S. x_object (N, 3): the same
    points in S_f. normal (N, 3): unit, facing the viewer, in S_f: the cosine law's (smooth
    or the triangle's). facing (N, 3) or None (the same as normal): the triangle's own normal
    turned to the viewer; lights behind it give nothing. x_shadow_camera (N, 3),
    t_shadow_camera (N,): start events of shadow rays in S (the receiver lifted off its
    surface along the normal, against self-shadowing).
    """
    frame: int
    x_camera: np.ndarray
    t_camera: np.ndarray
    x_object: np.ndarray
    normal: np.ndarray
    x_shadow_camera: np.ndarray
    t_shadow_camera: np.ndarray
    facing: np.ndarray | None = None


class LambertShader:
    def __init__(self, lights: list[LightSource], transforms: list[FrameTransform], c: float,
                 scenes, opacity_of_tri: np.ndarray, shadows: bool, eps: float):
        self.lights = lights
        self.transforms = transforms
        self.c = c
        self.scenes = scenes
        self.opacity_of_tri = opacity_of_tri
        self.all_opaque = bool(np.all(opacity_of_tri >= 1.0))
        self.shadows = shadows
        self.eps = eps

    def irradiance(self, r: Receivers, stats: dict) -> np.ndarray:
        """sum_l I_l max(0, cos) / r^2 (x visibility) at the receivers -> (N, 3) float64."""
        total = np.zeros((len(r.t_camera), 3))
        for light, weight, _ in self.light_terms(r, stats):
            total += weight[:, None] * light.rgb
        return total

    def light_terms(self, r: Receivers, stats: dict):
        """Per light: (light, weight (N,) = max(0, cos) / r^2 x visibility, log_dl (N,)).

        log_dl = ln D_L, the photon's frequency in the receiver's frame over that in the
        light's: the ratio of its path lengths (null: of its time spans) in the two frames."""
        c = self.c
        to_object = self.transforms[r.frame].object_from_camera
        for light in self.lights:
            lt = self.transforms[light.frame]
            x_p_light, t_p_light = apply(lt.object_from_camera, r.x_camera, r.t_camera)
            photon = x_p_light - light.position                 # emission -> reception, in S_L
            dist = np.linalg.norm(photon, axis=1)
            if light.frame == r.frame:
                to_light = light.position - r.x_object
                log_dl = np.zeros(len(dist))
            else:
                ph_camera, ph_t_camera = apply(lt.camera_from_object, photon, dist / c)
                ph_object, _ = apply(to_object, ph_camera, ph_t_camera)
                to_light = -ph_object
                with np.errstate(divide="ignore", invalid="ignore"):
                    log_dl = np.nan_to_num(np.log(np.linalg.norm(ph_object, axis=1) / dist))
            r2 = dot(to_light, to_light)
            with np.errstate(divide="ignore", invalid="ignore"):
                cos_in = dot(r.normal, to_light) / np.sqrt(r2)
                lit = cos_in > 0.0
                if r.facing is not None:
                    lit &= dot(r.facing, to_light) > 0.0
                weight = np.where(lit, cos_in / r2, 0.0)
            weight = np.nan_to_num(weight, nan=0.0, posinf=0.0)
            if self.shadows:
                lit = np.nonzero(weight > 0.0)[0]
                if len(lit):
                    # The emission event in S; the shadow segment runs from the lifted
                    # receiver to it (lam 0 -> 1).
                    x_e, t_e = apply(lt.camera_from_object,
                                     np.broadcast_to(light.position, (len(lit), 3)),
                                     t_p_light[lit] - dist[lit] / c)
                    vis = self.visibility(r.x_shadow_camera[lit], r.t_shadow_camera[lit],
                                          x_e - r.x_shadow_camera[lit],
                                          t_e - r.t_shadow_camera[lit], stats)
                    weight[lit] *= vis
            yield light, weight, log_dl

    def visibility(self, x, t, u, ut, stats: dict) -> np.ndarray:
        """Fraction (N,) of light passing the segments (x + lam u, t + lam ut), 0 < lam < 1.

        Adds to stats: shadow_rays, queries (Embree), shadow_s (seconds)."""
        t_start = time.perf_counter()
        try:
            return self._visibility(x, t, u, ut, stats)
        finally:
            stats["shadow_rays"] = stats.get("shadow_rays", 0) + len(t)
            stats["shadow_s"] = stats.get("shadow_s", 0.0) + time.perf_counter() - t_start

    def _visibility(self, x, t, u, ut, stats: dict) -> np.ndarray:
        if self.all_opaque:
            blocked, q = self.scenes.occluded(x, t, u, ut, end_gap=self.eps)
            stats["queries"] = stats.get("queries", 0) + q
            return (~blocked).astype(np.float64)
        vis = np.ones(len(t))
        lam0 = np.zeros(len(t))
        active = np.arange(len(t))
        for _ in range(MAX_SHADOW_LAYERS):
            if len(active) == 0:
                break
            xa = x[active] + lam0[active, None] * u[active]
            ta = t[active] + lam0[active] * ut[active]
            lam, tri, q = self.scenes.nearest(xa, ta, u[active], ut[active],
                                              lam_max=1.0 - lam0[active], end_gap=self.eps)
            stats["queries"] = stats.get("queries", 0) + q
            hit = tri >= 0
            rows = active[hit]
            vis[rows] *= 1.0 - self.opacity_of_tri[tri[hit]]
            # Step past the surface: eps in space, in the frame of the surface crossed.
            f_hit = self.scenes.frame_of_tri[tri[hit]]
            speed = np.empty(len(rows))
            for f in np.unique(f_hit):
                sel = f_hit == f
                u_f, _ = apply(self.transforms[f].object_from_camera, u[rows[sel]], ut[rows[sel]])
                speed[sel] = np.linalg.norm(u_f, axis=1)
            lam0[rows] += lam[hit] + self.eps / speed.clip(1e-300)
            active = rows[(vis[rows] > 0.0) & (lam0[rows] < 1.0)]
        else:
            vis[active] = 0.0
        return vis
