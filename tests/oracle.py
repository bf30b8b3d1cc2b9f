"""An independent brute-force renderer in float64 numpy, for small test images.

Every pixel's backward null ray is transformed into every frame with the independent
tbuffer.tools.reference (not the tbuffer.relativity / tbuffer.camera code the renderer uses)
and intersected with every triangle (Moller-Trumbore); the smallest S-distance wins. Only the
triangle list, the input, comes from tbuffer.geometry.
"""
from __future__ import annotations

import numpy as np

from tbuffer.geometry import build_geometry
from tbuffer.tools import reference


def brute_force(scene):
    """Returns (s (H, W) float64 with inf for nothing, triangle index (H, W) int, -1 nothing)."""
    cam = scene.camera
    d = reference.camera_rays(cam).reshape(-1, 3)
    g = build_geometry(scene)
    best_s = np.full(len(d), np.inf)
    best_i = np.full(len(d), -1)
    for f, frame in enumerate(scene.frames):
        idx = g.frame_triangles(f)
        if not len(idx):
            continue
        x_from, _, dp = reference.backward_ray(cam.position, cam.time, d, frame.beta,
                                               scene.c)                 # dp (P, 3)
        v0 = g.v0[idx].astype(np.float64)
        e1 = g.v1[idx] - v0
        e2 = g.v2[idx] - v0
        for k0 in range(0, len(idx), 256):
            sl = slice(k0, k0 + 256)
            pvec = np.cross(dp[:, None, :], e2[None, sl])         # (P, K, 3)
            det = np.einsum("pkj,kj->pk", pvec, e1[sl])
            with np.errstate(divide="ignore", invalid="ignore"):
                inv = 1.0 / det
                tvec = x_from - v0[sl]
                u = np.einsum("pkj,kj->pk", pvec, tvec) * inv
                qv = np.cross(tvec, e1[sl])                           # (K, 3)
                v = (dp @ qv.T) * inv
                s = (e2[sl] * qv).sum(1)[None, :] * inv
            hit = (det != 0) & (u >= 0) & (v >= 0) & (u + v <= 1) & (s > 0)
            s = np.where(hit, s, np.inf)
            k = np.argmin(s, axis=1)
            sk = s[np.arange(len(d)), k]
            better = sk < best_s
            best_s[better] = sk[better]
            best_i[better] = idx[sl][k[better]]
    return best_s.reshape(cam.height, cam.width), best_i.reshape(cam.height, cam.width), g
