"""Pinhole camera in the camera frame S (docs/conventions.md, "Camera"), shared by both renderers."""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np


@dataclass(frozen=True)
class CameraBasis:
    """Orthonormal camera axes in S and the pixel-to-direction map.

    The unnormalised direction through pixel (x, y) is p = p00 + x * px + y * py, with
    p00 the centre of pixel (0, 0); all (3,) float64. aspect, px, py and p00 are computed
    once, when the basis is made: the stages read them as plain fields every frame.
    """
    position: np.ndarray
    forward: np.ndarray
    right: np.ndarray
    up: np.ndarray
    tan_half_fov: float
    width: int
    height: int
    aspect: float = field(init=False, repr=False)
    px: np.ndarray = field(init=False, repr=False)
    py: np.ndarray = field(init=False, repr=False)
    p00: np.ndarray = field(init=False, repr=False)

    def __post_init__(self):
        th, a = self.tan_half_fov, self.width / self.height
        derived = {"aspect": a,
                   "px": self.right * (2.0 * th * a / self.width),
                   "py": self.up * (-2.0 * th / self.height),
                   "p00": (self.forward + (1.0 / self.width - 1.0) * th * a * self.right
                           + (1.0 - 1.0 / self.height) * th * self.up)}
        for name, value in derived.items():
            if isinstance(value, np.ndarray):
                value.flags.writeable = False      # the basis is cached and shared
            object.__setattr__(self, name, value)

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
    """fwd = normalize(look_at - position), right = normalize(fwd x up), up' = right x fwd.
    Kept for the last few cameras (each frame of an animation with a still camera, every
    benchmark frame asks again); its arrays are read-only."""
    return _camera_basis(*(tuple(float(x) for x in np.ravel(v)) for v in (position, look_at, up)),
                         float(fov_degrees), int(width), int(height))


@lru_cache(maxsize=64)
def _camera_basis(position, look_at, up, fov_degrees, width, height) -> CameraBasis:
    position = np.asarray(position, dtype=np.float64)
    forward = np.asarray(look_at, dtype=np.float64) - position
    forward = forward / np.linalg.norm(forward)
    right = np.cross(forward, np.asarray(up, dtype=np.float64))
    right = right / np.linalg.norm(right)
    up_ortho = np.cross(right, forward)
    for a in (position, forward, right, up_ortho):
        a.flags.writeable = False
    return CameraBasis(position, forward, right, up_ortho,
                       float(np.tan(np.radians(fov_degrees) / 2.0)), int(width), int(height))


def imaging_times(camera) -> np.ndarray:
    """Imaging times of the exposure: `time` alone, or with shutter > 0 one time in each of
    `samples` equal strata of [time - shutter, time], jittered deterministically by `seed`.
    Sorted ascending, so the last is the latest."""
    return exposure_times(camera.time, camera.shutter, camera.samples, camera.seed)


def exposure_times(time: float, shutter: float, samples: int, seed: int) -> np.ndarray:
    """imaging_times of a camera at `time` with this shutter, samples and seed (the frame
    driver's entry: a prepared scene keeps the rest of the camera)."""
    if shutter <= 0.0:
        return np.array([time])
    n = samples
    jitter = np.random.default_rng(seed).random(n)
    return np.sort(time - shutter + shutter * (np.arange(n) + jitter) / n)


# Mixed into the seed so the sub-pixel stream differs from the imaging-time stream.
_JITTER_STREAM = 0x52415954


def radical_inverse_base2(i: np.ndarray) -> np.ndarray:
    """Van der Corput sequence in base 2 for integer indices (N,) -> (N,) float64 in [0, 1)."""
    i = np.asarray(i, dtype=np.uint64)
    out = np.zeros(i.shape)
    scale = 0.5
    while np.any(i):
        out += (i & np.uint64(1)) * scale
        i = i >> np.uint64(1)
        scale *= 0.5
    return out


def hammersley(n: int) -> np.ndarray:
    """n points (n, 2) in [0, 1)^2: ((i + 0.5) / n, radical_inverse_2(i))."""
    i = np.arange(n)
    return np.stack([(i + 0.5) / n, radical_inverse_base2(i)], axis=1)


def subpixel_offsets(camera, spp: int, time_index: int) -> np.ndarray:
    """(spp, 2) float64 sample positions (x, y) inside a pixel, (0, 0) its top-left corner,
    the same in every pixel of one imaging time: the centre (0.5, 0.5) when spp == 1, else
    the Hammersley set of spp points shifted by one random toroidal offset per imaging time
    (Cranley-Patterson rotation, seeded by camera.seed): stratified and deterministic.

    One offset for the whole image (not one per pixel) makes each sample an ordinary pinhole
    image with its pixel grid shifted, which the T-Buffer renders exactly like the centred
    one (its one-pixel triangles, tile bins and exact shadow lists all work on the grid)."""
    if spp == 1:
        return np.array([[0.5, 0.5]])
    rng = np.random.default_rng([int(camera.seed), _JITTER_STREAM, int(time_index)])
    return np.mod(hammersley(spp) + rng.random(2), 1.0)
