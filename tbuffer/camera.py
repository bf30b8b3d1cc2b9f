"""Pinhole camera in the camera frame S (docs/conventions.md, "Camera"), shared by both renderers."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class CameraBasis:
    """Orthonormal camera axes in S and the pixel-to-direction map.

    The unnormalised direction through pixel (x, y) is p = p00 + x * px + y * py, with
    p00 the centre of pixel (0, 0); all (3,) float64.
    """
    position: np.ndarray
    forward: np.ndarray
    right: np.ndarray
    up: np.ndarray
    tan_half_fov: float
    width: int
    height: int

    @property
    def aspect(self) -> float:
        return self.width / self.height

    @property
    def px(self) -> np.ndarray:
        return self.right * (2.0 * self.tan_half_fov * self.aspect / self.width)

    @property
    def py(self) -> np.ndarray:
        return self.up * (-2.0 * self.tan_half_fov / self.height)

    @property
    def p00(self) -> np.ndarray:
        th, a = self.tan_half_fov, self.aspect
        return (self.forward + (1.0 / self.width - 1.0) * th * a * self.right
                + (1.0 - 1.0 / self.height) * th * self.up)

    def pixel_directions(self, x=None, y=None, normalise: bool = True) -> np.ndarray:
        """Backward-ray directions d in S for pixel coordinates (float, centre at +0.5).

        With x, y None: every pixel centre, shape (H, W, 3). Otherwise x, y are arrays of
        continuous pixel coordinates (0 at the left/top edge) of equal shape (...) -> (..., 3).
        """
        if x is None:
            y, x = np.mgrid[0:self.height, 0:self.width].astype(np.float64) + 0.5
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        th, a = self.tan_half_fov, self.aspect
        sx = (x / self.width * 2.0 - 1.0) * th * a
        sy = (1.0 - y / self.height * 2.0) * th
        d = (self.forward + sx[..., None] * self.right + sy[..., None] * self.up)
        if normalise:
            d = d / np.linalg.norm(d, axis=-1, keepdims=True)
        return d

    def project(self, d) -> np.ndarray:
        """S-direction(s) (..., 3) -> continuous pixel coordinates (..., 2) as (x, y).

        Directions behind the camera give NaN.
        """
        d = np.asarray(d, dtype=np.float64)
        f = d @ self.forward
        with np.errstate(divide="ignore", invalid="ignore"):
            sx = (d @ self.right) / f
            sy = (d @ self.up) / f
        th, a = self.tan_half_fov, self.aspect
        x = (sx / (th * a) + 1.0) * 0.5 * self.width
        y = (1.0 - sy / th) * 0.5 * self.height
        out = np.stack([x, y], axis=-1)
        out[f <= 0] = np.nan
        return out


def camera_basis(position, look_at, up, fov_degrees, width, height) -> CameraBasis:
    """fwd = normalize(look_at - position), right = normalize(fwd x up), up' = right x fwd."""
    position = np.asarray(position, dtype=np.float64)
    forward = np.asarray(look_at, dtype=np.float64) - position
    forward = forward / np.linalg.norm(forward)
    right = np.cross(forward, np.asarray(up, dtype=np.float64))
    right = right / np.linalg.norm(right)
    up_ortho = np.cross(right, forward)
    return CameraBasis(position, forward, right, up_ortho,
                       float(np.tan(np.radians(fov_degrees) / 2.0)), int(width), int(height))


def imaging_times(camera) -> np.ndarray:
    """Imaging times of the exposure: `time` alone, or with shutter > 0 one time in each of
    `samples` equal strata of [time - shutter, time], jittered deterministically by `seed`.
    Sorted ascending, so the last is the latest."""
    if camera.shutter <= 0.0:
        return np.array([camera.time])
    n = camera.samples
    jitter = np.random.default_rng(camera.seed).random(n)
    return np.sort(camera.time - camera.shutter + camera.shutter * (np.arange(n) + jitter) / n)
