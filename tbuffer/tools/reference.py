"""Independent textbook reference for the tests and `tbuffer validate`.

Written from the formulas alone, with numpy and math only: nothing here imports tbuffer, so a
mistake in tbuffer.relativity or tbuffer.camera (which the renderer's host code uses) cannot
also be in the expected values computed here (tests/test_reference.py checks the imports).

Frames: the camera frame S and an object frame S' moving with velocity beta (3,) (units of c)
relative to S, axes parallel. The frame's rest origin is at S position `origin` at S time
`origin_time` (default: the frames coincide at t = t' = 0); every boost here is about that
event: x' = Boost(x - origin, t - origin_time). Names carry their frame:
x_camera, t_camera in S; x_object, t_object in S'.
"""
from __future__ import annotations

import math

import numpy as np


def gamma(beta) -> float:
    """Lorentz factor 1 / sqrt(1 - |beta|^2) of a velocity beta (3,)."""
    b = np.asarray(beta, dtype=np.float64)
    return 1.0 / math.sqrt(1.0 - float(b @ b))


def boost(x_camera, t_camera, beta, c: float = 1.0, origin=(0.0, 0.0, 0.0),
          origin_time: float = 0.0):
    """Events S -> S' (paper eq. 1), V = beta c, about the origin event:

        X' = X + [(g - 1)/|V|^2 (X.V) - g t] V,    t' = g (t - X.V / c^2),
        X = x - origin, t = t - origin_time.

    x_camera (..., 3), t_camera (...) -> (x_object (..., 3), t_object (...)).
    """
    x = np.asarray(x_camera, dtype=np.float64) - np.asarray(origin, dtype=np.float64)
    t = np.asarray(t_camera, dtype=np.float64) - float(origin_time)
    v = np.asarray(beta, dtype=np.float64) * c
    g = gamma(beta)
    v2 = float(v @ v)
    x_dot_v = x @ v
    along = (g - 1.0) / v2 * x_dot_v if v2 > 0 else np.zeros_like(x_dot_v)
    x_object = x + (along - g * t)[..., None] * v
    t_object = g * (t - x_dot_v / (c * c))
    return x_object, t_object


def unboost(x_object, t_object, beta, c: float = 1.0, origin=(0.0, 0.0, 0.0),
            origin_time: float = 0.0):
    """Events S' -> S: the inverse boost, S moves with -beta relative to S', then the origin
    event added back. Shapes as boost."""
    x, t = boost(x_object, t_object, -np.asarray(beta, dtype=np.float64), c)
    return x + np.asarray(origin, dtype=np.float64), t + float(origin_time)


def backward_ray(x_from, t_from, d_camera, beta, c: float = 1.0, origin=(0.0, 0.0, 0.0),
                 origin_time: float = 0.0):
    """The backward null ray from the imaging event (x_from (3,), t_from) along unit S-directions
    d_camera (..., 3), in S': boosts two events of the null line, (x_from, t_from) and
    (x_from + d, t_from - 1/c), one S-distance unit back.

    Returns (x_from_object (3,), t_from_object, dir_object (..., 3)): the line is
    x'(s) = x_from_object + s dir_object with s the S-distance (not unit; |dir_object| = 1/D).
    """
    x_from_object, t_from_object = boost(x_from, t_from, beta, c, origin, origin_time)
    d = np.asarray(d_camera, dtype=np.float64)
    x_back_object, _ = boost(np.asarray(x_from, dtype=np.float64) + d,
                             np.full(d.shape[:-1], t_from - 1.0 / c), beta, c, origin,
                             origin_time)
    return x_from_object, t_from_object, x_back_object - x_from_object


def camera_direction(n_object, beta, c: float = 1.0) -> np.ndarray:
    """Inverse aberration: unit S'-direction(s) n_object (..., 3) of a backward ray -> unit
    S-direction(s) (..., 3), by unboosting two events of the null line, (0, 0) and (n', -1/c)."""
    n = np.asarray(n_object, dtype=np.float64)
    x0, _ = unboost(np.zeros(3), 0.0, beta, c)
    x1, _ = unboost(n, np.full(n.shape[:-1], -1.0 / c), beta, c)
    d = x1 - x0
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def aberrate_cos(cos_camera, speed: float):
    """Einstein aberration: cos(theta') = (cos(theta) + |beta|) / (1 + |beta| cos(theta)), theta
    the S-angle between the backward ray and beta, theta' the same angle in S'. Any shape."""
    cos_camera = np.asarray(cos_camera, dtype=np.float64)
    return (cos_camera + speed) / (1.0 + speed * cos_camera)


def doppler(d_camera, beta):
    """Doppler factor D = nu_obs / nu_emit = 1 / (gamma (1 + d.beta)) of a source at rest in S'
    seen along the unit backward-ray S-direction(s) d_camera (..., 3) -> (...)."""
    d = np.asarray(d_camera, dtype=np.float64)
    return 1.0 / (gamma(beta) * (1.0 + d @ np.asarray(beta, dtype=np.float64)))


def camera_axes(position, look_at, up, fov_degrees):
    """Pinhole axes in S: (forward, right, up') (3,) each and tan(fov/2), with
    forward = normalize(look_at - position), right = normalize(forward x up),
    up' = right x forward; fov is the vertical field of view in degrees."""
    forward = np.asarray(look_at, dtype=np.float64) - np.asarray(position, dtype=np.float64)
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, np.asarray(up, dtype=np.float64))
    right /= np.linalg.norm(right)
    return forward, right, np.cross(right, forward), math.tan(math.radians(fov_degrees) / 2.0)


def pixel_rays(position, look_at, up, fov_degrees, width: int, height: int) -> np.ndarray:
    """Unit S-directions (height, width, 3) through the pixel centres (x + .5, y + .5):
    forward + ((x+.5)/W*2 - 1) th (W/H) right + (1 - (y+.5)/H*2) th up', normalised."""
    forward, right, up_camera, th = camera_axes(position, look_at, up, fov_degrees)
    y, x = np.mgrid[0:height, 0:width].astype(np.float64) + 0.5
    sx = (x / width * 2.0 - 1.0) * th * (width / height)
    sy = (1.0 - y / height * 2.0) * th
    d = forward + sx[..., None] * right + sy[..., None] * up_camera
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def pixel_of(d_camera, position, look_at, up, fov_degrees, width: int, height: int):
    """Continuous pixel coordinates (..., 2) as (x, y), 0 at the left/top edge, of S-direction(s)
    d_camera (..., 3) in front of the camera: the inverse of pixel_rays."""
    forward, right, up_camera, th = camera_axes(position, look_at, up, fov_degrees)
    d = np.asarray(d_camera, dtype=np.float64)
    sx, sy = (d @ right) / (d @ forward), (d @ up_camera) / (d @ forward)
    x = (sx / (th * width / height) + 1.0) * 0.5 * width
    y = (1.0 - sy / th) * 0.5 * height
    return np.stack([x, y], axis=-1)


def camera_rays(camera) -> np.ndarray:
    """pixel_rays of a scene camera (anything with position, look_at, up, fov, width, height)."""
    return pixel_rays(camera.position, camera.look_at, camera.up, camera.fov,
                      camera.width, camera.height)


def retarded_event(x_rest, beta, x_camera, t_camera, c: float = 1.0, origin=(0.0, 0.0, 0.0),
                   origin_time: float = 0.0):
    """The event on the worldline of a point at rest at x_rest (3,) in S' whose light reaches
    the camera event (x_camera, t_camera): in S the point is at p(t) = p0 + v t, v = beta c,
    p0 = unboost(x_rest, 0) - v t0; solve |x_camera - p(t)| = c (t_camera - t), t <= t_camera
    (a quadratic). Returns (unit S-direction from the camera to it (3,), S emission time)."""
    v = np.asarray(beta, dtype=np.float64) * c
    xa, ta = unboost(np.asarray(x_rest, np.float64), 0.0, beta, c, origin, origin_time)
    p0 = xa - v * ta                                   # the S position at S time 0
    w = np.asarray(x_camera, np.float64) - p0 - v * t_camera   # x_cam - p(t_cam)
    # with tau = t_camera - t >= 0: |w + v tau|^2 = c^2 tau^2
    a = c * c - float(v @ v)
    b = -2.0 * float(w @ v)
    cc = -float(w @ w)
    tau = (-b + math.sqrt(b * b - 4.0 * a * cc)) / (2.0 * a)
    t = t_camera - tau
    d = (p0 + v * t) - np.asarray(x_camera, np.float64)
    return d / np.linalg.norm(d), t
