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
                                               scene.c, frame.origin,
                                               frame.origin_time)       # dp (P, 3)
        v0 = g.v0[idx].astype(np.float64)
        e1 = g.v1[idx] - v0
        e2 = g.v2[idx] - v0
        for k0 in range(0, len(idx), 256):
            sl = slice(k0, k0 + 256)
            rows = _rays_near(x_from, dp, v0[sl], e1[sl], e2[sl])   # the others miss them all
            if not len(rows):
                continue
            dr = dp[rows]
            pvec = np.cross(dr[:, None, :], e2[None, sl])         # (P, K, 3)
            det = np.einsum("pkj,kj->pk", pvec, e1[sl])
            with np.errstate(divide="ignore", invalid="ignore"):
                inv = 1.0 / det
                tvec = x_from - v0[sl]
                u = np.einsum("pkj,kj->pk", pvec, tvec) * inv
                qv = np.cross(tvec, e1[sl])                           # (K, 3)
                v = (dr @ qv.T) * inv
                s = (e2[sl] * qv).sum(1)[None, :] * inv
            hit = (det != 0) & (u >= 0) & (v >= 0) & (u + v <= 1) & (s > 0)
            s = np.where(hit, s, np.inf)
            k = np.argmin(s, axis=1)
            sk = s[np.arange(len(rows)), k]
            better = sk < best_s[rows]
            best_s[rows[better]] = sk[better]
            best_i[rows[better]] = idx[sl][k[better]]
    return best_s.reshape(cam.height, cam.width), best_i.reshape(cam.height, cam.width), g


def _rays_near(x_from, dp, v0, e1, e2):
    """Indices of the rays x_from + s dp that pass within the bounding sphere of the
    triangles (v0, v0 + e1, v0 + e2), with a margin: a ray farther off hits none of them, so
    brute_force tests every triangle only against these (the same answer, a fraction of the
    work for a chunk of a mesh)."""
    corners = np.concatenate([v0, v0 + e1, v0 + e2])
    centre = 0.5 * (corners.min(0) + corners.max(0))
    radius = np.sqrt(((corners - centre) ** 2).sum(1).max())
    w = centre - x_from
    along = np.maximum(dp @ w, 0.0)                 # a ray pointing away: nearest at x_from
    miss2 = (w @ w) - along * along / (dp * dp).sum(1)            # squared distance
    margin = 1e-6 * (radius + np.sqrt(w @ w))
    return np.nonzero(miss2 <= (radius + margin) ** 2)[0]


def brute_force_rows(scene, rows, margin=2.0):
    """The nearest triangle (index, -1 nothing) along every pixel of `rows` (R, W), for
    scenes of many small triangles: candidates are the triangles whose vertices, seen from
    the imaging event (reference inverse aberration), project within `margin` pixels of the
    pixel (their images' curvature is negligible at that size). One frame per triangle."""
    cam = scene.camera
    g = build_geometry(scene)
    out = np.full((len(rows), cam.width), -1)
    rays = reference.camera_rays(cam)
    for f, frame in enumerate(scene.frames):
        idx = g.frame_triangles(f)
        if not len(idx):
            continue
        x_from, _ = reference.boost(cam.position, cam.time, frame.beta, scene.c, frame.origin,
                                    frame.origin_time)
        verts = np.stack([g.v0[idx], g.v1[idx], g.v2[idx]], 1).astype(np.float64) - x_from
        n = reference.camera_direction(verts / np.linalg.norm(verts, axis=2, keepdims=True),
                                       frame.beta, scene.c)
        pix = reference.pixel_of(n, cam.position, cam.look_at, cam.up, cam.fov, cam.width,
                                 cam.height) - 0.5                     # (K, 3, 2) centre index
        lo, hi = pix.min(1) - margin, pix.max(1) + margin
        v0 = g.v0[idx].astype(np.float64)
        e1, e2 = g.v1[idx] - v0, g.v2[idx] - v0
        for r, y in enumerate(rows):
            xo, _, dp = reference.backward_ray(cam.position, cam.time, rays[y], frame.beta,
                                               scene.c, frame.origin, frame.origin_time)
            in_row = np.nonzero((lo[:, 1] <= y) & (hi[:, 1] >= y))[0]
            for x in range(cam.width):
                c = in_row[(lo[in_row, 0] <= x) & (hi[in_row, 0] >= x)]
                if not len(c):
                    continue
                pv = np.cross(dp[x], e2[c])
                det = (pv * e1[c]).sum(1)
                tv = xo - v0[c]
                with np.errstate(divide="ignore", invalid="ignore"):
                    u = (pv * tv).sum(1) / det
                    qv = np.cross(tv, e1[c])
                    v = (qv @ dp[x]) / det
                    s = (e2[c] * qv).sum(1) / det
                hit = (u >= 0) & (v >= 0) & (u + v <= 1) & (s > 0)
                if hit.any():
                    out[r, x] = idx[c[np.argmin(np.where(hit, s, np.inf))]]
    return out, g
