"""One Embree scene per inertial frame, each holding that frame's triangles at rest.

A query takes rays as events + 4-directions in S (see frames.py), transforms them into
every frame, intersects there and keeps the smallest ray parameter lam over all frames: the
nearest hit along the worldline of the ray, which for a backward light ray is the smallest
S-distance and the latest emission time.

Embree is asked only for the primitive (embreex's primID-only queries run without the GIL;
its `output=1` path takes the GIL for every ray). The hit parameter is then recomputed in
float64 from the triangle's plane, so the hit point is exact to double precision and
independent of Embree's float32 arithmetic.

Fewer queries: a ray goes to a frame's BVH only when that frame's bounding box (padded,
in the frame's rest coordinates) could still hold a hit nearer than the best so far; the
transforms, the float32 inputs and the exact parameter are fused loops (kernels.py).
"""
from __future__ import annotations

import copy

import numpy as np

from tbuffer.geometry import SceneGeometry

from . import kernels
from .frames import FrameTransform

# Embree's "no limit" tfar (it takes float32).
_FAR = np.float32(1e37)
# A frame's bounding box is padded by this fraction of its size (plus an absolute floor),
# far more than Embree's float32 error, so the box test never drops a hit Embree would find.
BOX_PAD_RELATIVE = 1e-4


class FrameScenes:
    """Embree BVHs per frame plus float64 triangle planes for the exact hit parameter.

    tri_of_frame[f]: (T_f,) int64, Embree primID in frame f -> index into the geometry's
    triangle arrays. v0, normal: (T, 3) float64 (normal unit, from the winding v0 v1 v2).
    frame_of_tri: (T,) int64 rest frame of each triangle.
    """

    def __init__(self, geometry: SceneGeometry, transforms: list[FrameTransform] | None = None):
        from embreex import rtcore as rtc
        from embreex import rtcore_scene as rtcs
        from embreex.mesh_construction import TriangleMesh

        self.transforms = transforms or []
        self.frame_of_tri = geometry.frame_index.astype(np.int64)
        self.v0 = geometry.v0.astype(np.float64)
        e1 = geometry.v1.astype(np.float64) - self.v0
        e2 = geometry.v2.astype(np.float64) - self.v0
        n = np.cross(e1, e2)
        self.normal = n / np.linalg.norm(n, axis=1, keepdims=True).clip(1e-300)
        self.device = rtc.EmbreeDevice()
        self.frames: list[tuple[int, object, np.ndarray]] = []   # (frame, scene, tri_of_prim)
        self.boxes: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # frame -> padded (lo, hi)
        self._meshes = []
        for f in range(geometry.frame_count):
            tri = geometry.frame_triangles(f).astype(np.int64)
            if len(tri) == 0:
                continue
            scene = rtcs.EmbreeScene(self.device, robust=True)
            verts = np.stack([geometry.v0[tri], geometry.v1[tri], geometry.v2[tri]], axis=1)
            self._meshes.append(TriangleMesh(scene, np.ascontiguousarray(verts, np.float32)))
            # The first run commits the BVH; do it now, before threads share the scene.
            scene.run(np.zeros((1, 3), np.float32), np.ones((1, 3), np.float32))
            self.frames.append((f, scene, tri))
            pts = verts.reshape(-1, 3).astype(np.float64)
            lo, hi = pts.min(0), pts.max(0)
            pad = BOX_PAD_RELATIVE * max(float(np.abs(pts).max()), float(np.linalg.norm(hi - lo)),
                                         1e-6)
            self.boxes[f] = (lo - pad, hi + pad)
        self.tri_of_prim = {f: np.ascontiguousarray(tri, np.int64) for f, _, tri in self.frames}

    def bind(self, transforms: list[FrameTransform]) -> "FrameScenes":
        """The same BVHs with the frame transforms of one render (frame velocities may
        change between renders while the triangles stay)."""
        if len(transforms) < max((f for f, _, _ in self.frames), default=-1) + 1:
            raise ValueError("fewer frame transforms than frames with triangles")
        bound = copy.copy(self)
        bound.transforms = list(transforms)
        return bound

    def nearest(self, x, t, u, ut, lam_max=None, end_gap: float = 0.0):
        """Nearest hit along rays (x + lam u, t + lam ut), 0 <= lam < lam_max.

        x, u (N, 3), t, ut (N,) float64 in S; lam_max (N,) or None (no limit). end_gap:
        a spatial distance, measured in each occluder's frame, kept clear before lam_max
        (so a shadow ray stops short of the light).
        Returns lam (N,) float64 (inf: no hit), tri (N,) int64 (-1: no hit), and the number
        of Embree ray queries made.
        """
        n = len(t)
        x, t, u, ut = _c64(x), _c64(t), _c64(u), _c64(ut)
        best_lam = np.full(n, np.inf)
        best_tri = np.full(n, -1, np.int64)
        lam_max = _NO_LIMIT if lam_max is None else _c64(lam_max)
        queries = 0
        buf = _Buffers(n)
        for f, scene, _ in self.frames:
            m = self.transforms[f].object_from_camera
            lo, hi = self.boxes[f]
            k = kernels.frame_queries(m, x, t, u, ut, best_lam, lam_max, float(end_gap), lo, hi,
                                      buf.org, buf.dir, buf.tfar, buf.idx)
            if k == 0:
                continue
            prim = scene.run(buf.org[:k], buf.dir[:k], dists=buf.tfar[:k])
            queries += k
            kernels.take_hits(prim, buf.idx, k, self.tri_of_prim[f], self.v0, self.normal, m,
                              x, t, u, ut, best_lam, best_tri)
        return best_lam, best_tri, queries

    def occluded(self, x, t, u, ut, end_gap: float):
        """Any hit with 0 <= lam < 1 - (end_gap in each frame)? Shadow rays of opaque scenes.

        Same arguments as nearest (the segment runs from lam 0 to lam 1). Returns
        (blocked (N,) bool, Embree queries).
        """
        n = len(t)
        x, t, u, ut = _c64(x), _c64(t), _c64(u), _c64(ut)
        blocked = np.zeros(n, bool)
        # Rows still open: tfar limit inf; blocked rows get 0 and are not queried again.
        open_lam = np.full(n, np.inf)
        lam_max = np.ones(n)
        queries = 0
        buf = _Buffers(n)
        for f, scene, _ in self.frames:
            m = self.transforms[f].object_from_camera
            lo, hi = self.boxes[f]
            k = kernels.frame_queries(m, x, t, u, ut, open_lam, lam_max, float(end_gap), lo, hi,
                                      buf.org, buf.dir, buf.tfar, buf.idx)
            if k == 0:
                continue
            geom = scene.run(buf.org[:k], buf.dir[:k], dists=buf.tfar[:k], query="OCCLUDED")
            queries += k
            rows = buf.idx[:k][geom >= 0]
            blocked[rows] = True
            open_lam[rows] = 0.0
        return blocked, queries


_NO_LIMIT = np.zeros(0)


def _c64(a):
    return np.ascontiguousarray(a, np.float64)


class _Buffers:
    """Embree inputs of one query batch: float32 origins, directions, tfar; the rows sent."""

    def __init__(self, n: int):
        self.org = np.empty((n, 3), np.float32)
        self.dir = np.empty((n, 3), np.float32)
        self.tfar = np.empty(n, np.float32)
        self.idx = np.empty(n, np.int64)
