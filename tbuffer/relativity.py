"""Special relativity for T-Buffer, vectorised over numpy arrays (docs/conventions.md, Physics).

Frames: the camera frame is S; an object frame S' moves with velocity beta (units of c)
relative to S. Axes are parallel; a frame's rest origin is at S position ``origin`` at S time
``origin_time`` (default 0, 0: all frames coincide at t = t' = 0), and its rest coordinates
are the Lorentz transformation about that event (docs/scenes.md). Events are given as
positions ``x`` (..., 3) and times ``t`` (...). Names carry their frame: ``object_from_camera``
maps S coordinates to S' coordinates.

Mirrored for the kernels in ``cl/tb_relativity.h``.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from .errors import SceneError


def check_beta(beta, what: str = "beta") -> np.ndarray:
    """Validate a velocity (3,) in units of c: finite and |beta| < 1."""
    beta = np.asarray(beta, dtype=np.float64)
    if beta.shape != (3,):
        raise SceneError(f"{what} must be 3 numbers, got {beta.tolist()!r}")
    if not np.all(np.isfinite(beta)):
        raise SceneError(f"{what} must be finite, got {beta.tolist()!r}")
    # a component of 1 or more is too fast already (and 1e308 would overflow the norm)
    speed = float(np.linalg.norm(beta)) if np.abs(beta).max() < 1.0 else math.hypot(*beta)
    if speed >= 1.0:
        raise SceneError(f"{what} = {beta.tolist()} has |beta| = {speed:.6g} >= 1: "
                         "nothing moves at or above the speed of light")
    return beta


def gamma_of(beta):
    """Lorentz factor 1/sqrt(1 - |beta|^2) of a velocity (3,) (a float), or of each row of
    (..., 3) (an array)."""
    beta = np.asarray(beta, dtype=np.float64)
    if beta.ndim == 1:
        return gamma_of_speed2(float(beta @ beta))
    return gamma_of_speed2(np.einsum("...i,...i->...", beta, beta))


def gamma_of_speed2(speed2):
    """Lorentz factor 1/sqrt(1 - speed2) of |beta|^2 (a float or an array)."""
    return 1.0 / np.sqrt(1.0 - speed2)


def boost_matrix(beta) -> np.ndarray:
    """Spatial part A = I + (gamma - 1) b b^T of the boost, b = beta/|beta|. Shape (3, 3)."""
    beta = np.asarray(beta, dtype=np.float64)
    speed2 = float(beta @ beta)
    if speed2 == 0.0:
        return np.eye(3)
    g = gamma_of(beta)
    return np.eye(3) + (g - 1.0) / speed2 * np.outer(beta, beta)


def object_from_camera(x_camera, t_camera, beta, c: float = 1.0, origin=None,
                       origin_time: float = 0.0, terms: "BoostTerms | None" = None):
    """Lorentz transformation S -> S' (paper eq. 1), about the frame's origin event.

    x_camera (..., 3), t_camera (...) -> (x_object (..., 3), t_object (...)). beta (3,), or
    (..., 3) with origin (..., 3) and origin_time (...): one frame per row (each row's
    numbers those of its own call).
    X' = X + [(gamma-1)/|V|^2 (X.V) - gamma t] V,  t' = gamma (t - X.V/c^2), V = beta c,
    with X = x - origin, t = t - origin_time (origin None: the frames coincide at 0, 0).
    terms: boost_terms(x_camera, beta, c, origin), from a caller that transforms one position
    at many times (the T-Buffer's camera at each frame's imaging time): only the time's part
    is computed then, to the same bits.
    """
    if terms is None:
        terms = boost_terms(x_camera, beta, c, origin)
    t = np.asarray(t_camera, dtype=np.float64)
    if np.ndim(origin_time):          # (a row's 0 or -0.0 subtracts nothing, as a call's)
        origin_time = np.asarray(origin_time, dtype=np.float64)
        t = np.where(origin_time == 0.0, t, t - origin_time)
    elif origin_time:
        t = t - float(origin_time)
    x_object = terms.x + (terms.k - terms.gamma_c * t)[..., None] * terms.beta
    t_object = terms.gamma * (t - terms.x_dot_beta_c)
    return x_object, t_object


class BoostTerms(NamedTuple):
    """object_from_camera's terms that depend on no time: X = x - origin, beta, gamma,
    k = (gamma-1)/|beta|^2 (X.beta), gamma c and (X.beta)/c."""
    x: np.ndarray
    beta: np.ndarray
    gamma: object
    k: object
    gamma_c: object
    x_dot_beta_c: object


def boost_terms(x_camera, beta, c: float = 1.0, origin=None) -> BoostTerms:
    """The BoostTerms of object_from_camera(x_camera, ., beta, c, origin)."""
    x = np.asarray(x_camera, dtype=np.float64)
    if origin is not None:
        x = x - np.asarray(origin, dtype=np.float64)
    beta = np.asarray(beta, dtype=np.float64)
    if beta.ndim == 1:
        speed2 = float(beta @ beta)
        g = gamma_of_speed2(speed2)
        x_dot_beta = x @ beta
        k = (g - 1.0) / speed2 * x_dot_beta if speed2 > 0 else np.zeros_like(x_dot_beta)
    else:      # a velocity per row: each row's bits those of its own call, in one pass
        speed2 = _row_dot(beta, beta)
        g = gamma_of_speed2(speed2)
        x_dot_beta = _row_dot(x, beta)
        # at rest (speed2 0, gamma 1, x_dot_beta +0) k is 0 / 1 * 0 = 0, the scalar form's 0
        k = (g - 1.0) / np.where(speed2 > 0, speed2, 1.0) * x_dot_beta
    return BoostTerms(x, beta, g, k, g * c, x_dot_beta / c)


class FrameMotions(NamedTuple):
    """The frames' velocities (F, 3), origins (F, 3) and origin times (F,) stacked (zeros
    where a frame coincides with the rendering frame at 0, 0; None and 0.0 where every frame
    does: nothing to subtract), for object_from_camera's row form (one frame per row);
    prepare stacks them once per scene (PreparedScene.frame_motions)."""
    betas: np.ndarray
    origins: np.ndarray | None
    origin_times: np.ndarray | float


def frame_motions(betas, origins=None) -> FrameMotions:
    """FrameMotions of velocities `betas` (F, 3) and origins: None (every frame coincides
    with S at 0, 0) or one (origin (3,) or None, origin_time) per frame."""
    betas = np.asarray(betas, np.float64).reshape(-1, 3)
    pairs = origins or [(None, 0.0)] * len(betas)
    stacked = np.zeros((len(betas), 3))      # (x - 0.0 is x, to the bit)
    for i, (origin, _) in enumerate(pairs):
        if origin is not None:
            stacked[i] = origin
    times = np.array([float(t) for _, t in pairs]).reshape(-1)
    return FrameMotions(betas, stacked if any(o is not None for o, _ in pairs) else None,
                        times if times.any() else 0.0)


def _row_dot(a, b):
    """a . b over the last axis of 3-vectors, to the bit as `@` gives one pair (numpy sums
    three numbers from 0.0 in order, as the 3-vector dot does; tests/test_relativity.py)."""
    return (a * b).sum(-1)


def camera_from_object(x_object, t_object, beta, c: float = 1.0, origin=None,
                       origin_time: float = 0.0):
    """Inverse transformation S' -> S (paper eq. 2): the same with beta -> -beta, then the
    origin event added back."""
    x, t = object_from_camera(x_object, t_object, -np.asarray(beta, dtype=np.float64), c)
    if origin is not None:
        x = x + np.asarray(origin, dtype=np.float64)
    if origin_time:
        t = t + float(origin_time)
    return x, t


def camera_from_frame(frame, x_object, t_object, c: float = 1.0):
    """Rest coordinates of a scene Frame -> S."""
    return camera_from_object(x_object, t_object, frame.beta, c, frame.origin, frame.origin_time)


def event_offset(beta, c: float = 1.0, origin=None, origin_time: float = 0.0) -> np.ndarray:
    """(4,) the linear image M (origin, origin_time) of the origin event under event_matrix:
    rest coordinates are M e - offset, and S events M^-1 (e' + offset)."""
    if origin is None and not origin_time:
        return np.zeros(4)
    o = np.zeros(3) if origin is None else np.asarray(origin, dtype=np.float64)
    return event_matrix(beta, c) @ np.array([*o, float(origin_time)])


def velocity_in_frame(beta, beta_frame, c: float = 1.0) -> np.ndarray:
    """(3,) the velocity, in the rest coordinates of a frame of velocity beta_frame, of a
    point at rest in a frame of velocity beta (both (3,) in units of c, relative to S):
    its four-velocity, (beta c, 1) per unit of S time, boosted by event_matrix (Einstein's
    velocity addition: (beta - beta_frame) c / (1 - beta . beta_frame) where collinear)."""
    u = event_matrix(beta_frame, c) @ np.append(c * np.asarray(beta, dtype=np.float64), 1.0)
    return u[:3] / u[3]


def event_matrix(beta, c: float = 1.0) -> np.ndarray:
    """4x4 matrix M with (x', t') = M @ (x, t) for the S -> S' boost (paper eq. 1)."""
    beta = np.asarray(beta, dtype=np.float64)
    g = gamma_of(beta)
    m = np.zeros((4, 4))
    m[:3, :3] = boost_matrix(beta)
    m[:3, 3] = -g * c * beta
    m[3, :3] = -g * beta / c
    m[3, 3] = g
    return m
