"""Shadow T-Buffers: the raster pipeline run from each light along forward null rays.

For a light at rest in frame S_L, the receiver event e_P is lit by the photon emitted at the
retarded event of the light; the shadow test is that photon's null segment against every
occluder in its own rest frame (DESIGN.md section 2). Two kinds of maps (cube maps of six
90-degree faces of Time-Buffer keys; the key's distance is the first occluder):

- static: the occluders at rest with the light, rendered in S_L from the light. They do not
  move in S_L, so one map is exact for every emission time; it is cached between frames.
- slabs: the occluders in other frames, rendered for K emission times t_k (light frame)
  spanning those of the visible receivers. A forward null ray from an event is a backward
  ray of the time-reversed world (t -> -t, every beta -> -beta, rest coordinates unchanged),
  so each slab is an ordinary T-Buffer render in S from the light's position at t_k, at
  imaging time -t_k, with the frames' velocities negated. A receiver uses the slab nearest
  its own emission time t_E: the occluders are then seen as they were up to dt/2 = |t_E - t_k|
  away from the right time, so a shadow edge is off by at most v dt/2 (v: the largest
  occluder or light speed in S). That bound is reported as img.info["shadow_error_bound"]
  and added to the depth bias.
"""
from __future__ import annotations

import numpy as np

from ..camera import camera_basis
from .frame_setup import pack_frames, pack_view
from ..relativity import camera_from_object, object_from_camera

FACE_AXES = [((1, 0, 0), (0, 1, 0)), ((-1, 0, 0), (0, 1, 0)), ((0, 1, 0), (0, 0, 1)),
             ((0, -1, 0), (0, 0, 1)), ((0, 0, 1), (0, 1, 0)), ((0, 0, -1), (0, 1, 0))]


def face_bases(position, n: int):
    """The six fov-90 cameras of a cube map at `position` (order: +x -x +y -y +z -z)."""
    position = np.asarray(position, np.float64)
    return [camera_basis(position, position + np.array(f, float), up, 90.0, n, n)
            for f, up in FACE_AXES]


def faces_rows() -> np.ndarray:
    """(18 * 4,) float32: forward, right, up of each face, as cl/tb_shadow.h reads them."""
    rows = np.zeros((6, 3, 4), np.float32)
    for i, b in enumerate(face_bases((0, 0, 0), 2)):
        rows[i, 0, :3], rows[i, 1, :3], rows[i, 2, :3] = b.forward, b.right, b.up
    return rows.ravel()


def no_shadows(lights: int) -> np.ndarray:
    """ShadowInfo rows (at least one) that make every light unshadowed: no maps."""
    rows = np.zeros((max(lights, 1), 2, 4), np.float32)
    rows.view(np.int32)[:, 0] = [-1, -1, 0, 0]
    return rows.ravel()


def faces_near(directions, margin: float = 0.8) -> set[int]:
    """Cube faces (as in cl/tb_shadow.h) that directions (N, 3) fall on, and the faces
    beside them for directions near an edge (within `margin` of the major axis), so the
    receivers between the sampled ones find their face rendered too."""
    a = np.abs(directions)
    major = a.max(axis=1, keepdims=True)
    near = a >= margin * major                                   # (N, 3) candidate axes
    positive = directions > 0
    faces = set()
    for axis in range(3):
        sel = near[:, axis]
        faces |= {2 * axis + (0 if p else 1) for p in np.unique(positive[sel, axis])}
    return faces


class ShadowStage:
    """Renders and keeps the shadow maps of a scene's lights; see the module docstring."""

    def __init__(self, renderer, resolution: int = 512, max_slabs: int = 32,
                 tolerance: float = 0.01):
        self.renderer = renderer
        self.resolution = resolution
        self.max_slabs = max_slabs
        self.tolerance = tolerance      # slab error bound / median light-receiver distance
        self._static_key = None
        self._static: dict[int, np.ndarray] = {}      # light index -> host copy of its faces
        self._static_maps = None                      # their concatenation, when that is all

    def _render_cube(self, basis_position, t_from, betas, enabled, geometry, c, faces=range(6)):
        """Keys (6, N, N) uint64 of one cube map; faces not asked for stay empty (lit)."""
        import pyopencl as cl
        r = self.renderer
        n = self.resolution
        out = np.zeros((6, n, n), np.uint64)
        frames = pack_frames(betas, basis_position, t_from, c, enabled)
        for i, basis in enumerate(face_bases(basis_position, n)):
            if i not in faces:
                continue
            view = pack_view(basis, t_from, geometry.triangle_count, r.tile_height, c)
            tbuf, _ = r.visibility(view, frames, basis, geometry.triangle_count, "shadow_tbuffer")
            cl.enqueue_copy(r.queue, out[i], tbuf)
        return out

    def prepare(self, scene, geometry, receivers):
        """Maps for every light. receivers: (x (P, 3), t (P,)) sampled visible receiver events
        in S, for the slab times. Returns (maps (M, N, N) uint64, info (L, 8) int32/float32
        rows of ShadowInfo, error bound in scene units)."""
        n = self.resolution
        lights = repr([(l.frame, l.position.tolist()) for l in scene.lights])
        key = (self.renderer.geometry_key, lights, n)    # the key prepare() just computed
        if key != self._static_key:
            self._static, self._static_key, self._static_maps = {}, key, None
        maps, info = [], no_shadows(len(scene.lights)).reshape(-1, 2, 4)
        info_int = info.view(np.int32)
        used_frames = set(geometry.used_frames)
        bound = 0.0
        faces = 0
        for li, light in enumerate(scene.lights):
            lf = scene.frame_index(light.frame)
            beta_l = scene.frames[lf].beta
            info_int[li, 0, 3] = n
            if lf in used_frames:
                if li not in self._static:
                    # In the light's frame: its own occluders at rest, the light as camera.
                    betas = np.zeros((len(scene.frames), 3))
                    enabled = [f == lf for f in range(len(scene.frames))]
                    self._static[li] = self._render_cube(light.position, 0.0, betas, enabled,
                                                         geometry, scene.c)
                maps.append(self._static[li])
                info_int[li, 0, 0] = faces
                faces += 6
            others = sorted(used_frames - {lf})
            if not others or len(receivers[0]) == 0:
                continue
            x_l, t_l = object_from_camera(receivers[0], receivers[1], beta_l, scene.c)
            dist_l = np.linalg.norm(x_l - light.position, axis=1)
            t_emit = t_l - dist_l / scene.c
            speed = max(float(np.linalg.norm(scene.frames[f].beta)) for f in others + [lf])
            # Slabs over a little more than the sampled receivers' emission times (for those
            # between the samples), enough that v dt / 2 stays within `tolerance` of the
            # typical distance.
            pad = 0.02 * float(t_emit.max() - t_emit.min())
            t_first, t_last = float(t_emit.min()) - pad, float(t_emit.max()) + pad
            span = t_last - t_first
            dt_goal = 2 * self.tolerance * float(np.median(dist_l)) / max(speed * scene.c, 1e-12)
            k = int(np.clip(np.ceil(span / dt_goal) + 1, 1, self.max_slabs)) if span > 0 else 1
            t_slabs = np.linspace(t_first, t_last, k)
            dt = float(t_slabs[1] - t_slabs[0]) if k > 1 else 0.0
            slab_of = (np.clip(np.round((t_emit - t_first) / dt), 0, k - 1) if dt
                       else np.zeros(len(t_emit)))
            enabled = [f in others for f in range(len(scene.frames))]
            reversed_betas = -np.array([f.beta for f in scene.frames])
            info_int[li, 0, 1], info_int[li, 0, 2] = faces, k
            info[li, 1, :3] = [t_slabs[0], dt, speed]
            for j, t_k in enumerate(t_slabs):
                x_k, t_k_camera = camera_from_object(light.position, t_k, beta_l, scene.c)
                # Only the faces that this slab's receivers (and its neighbours') look up.
                near = np.abs(slab_of - j) <= 1
                used = faces_near(receivers[0][near] - x_k)
                maps.append(self._render_cube(x_k, -float(t_k_camera), reversed_betas, enabled,
                                              geometry, scene.c, used))
                faces += 6
            bound = max(bound, speed * scene.c * dt / 2)
        if faces == len(self._static) * 6 and self._static_maps is not None:
            all_maps = self._static_maps          # static maps only: the same array as before
        else:
            all_maps = np.concatenate(maps) if maps else np.zeros((1, 1, 1), np.uint64)
            if faces == len(self._static) * 6:
                self._static_maps = all_maps
        return all_maps, info.ravel(), bound
