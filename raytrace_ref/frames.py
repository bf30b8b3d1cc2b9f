"""Inertial frames as 4x4 event matrices, applied to batches of events and 4-directions.

A ray in the reference tracer is an event plus a 4-direction: the events
(x + lam u, t + lam u_t), lam >= 0. The Lorentz transformation is linear and all frames
coincide at t = t' = 0, so the same matrix maps events and 4-directions, and a ray keeps
its parameter lam in every frame (docs/conventions.md, Physics). For the backward light ray of a
camera pixel, u = d (unit), u_t = -1/c, and lam is the S-distance s.

A frame with an origin event o (docs/scenes.md: `origin`, `origin_time`) has rest coordinates
M (e - o) = M e - k, k = M o (prepared.frame_offset): an affine map. The tracer keeps the linear
matrices M and works in each frame's coordinates M e, in which the frame's rest geometry
and lights sit at their rest positions plus k (a constant 4-translation: for anything at
rest in the frame only its position shifts); see shift_to_linear.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class FrameTransform:
    """object_from_camera (S -> S_f) and camera_from_object (S_f -> S), each (4, 4) float64,
    acting on column vectors (x, y, z, t)."""
    object_from_camera: np.ndarray
    camera_from_object: np.ndarray


def apply(m: np.ndarray, x: np.ndarray, t: np.ndarray):
    """Apply a 4x4 event matrix to events or 4-directions.

    x (N, 3), t (N,) float64 -> (x' (N, 3), t' (N,)) float64.
    """
    x_out = x @ m[:3, :3].T + t[:, None] * m[:3, 3]
    t_out = x @ m[3, :3] + t * m[3, 3]
    return x_out, t_out


def frame_transforms(matrices: np.ndarray) -> list[FrameTransform]:
    """One FrameTransform per frame from prepared.frame_matrices (F, 2, 4, 4): the model's
    event matrices (tbuffer.relativity.event_matrix of beta and -beta)."""
    return [FrameTransform(m[0], m[1]) for m in matrices]


def shift_to_linear(geometry, offsets: np.ndarray):
    """The geometry with each frame's rest vertices moved by its offset k[:3] (rest coordinates
    -> the frame's linear coordinates M e); the same geometry when every offset is zero."""
    import dataclasses
    offsets = np.asarray(offsets, np.float64)
    if not np.any(offsets[:, :3]):
        return geometry
    shift = offsets[:, :3]
    fi = geometry.frame_index
    return dataclasses.replace(
        geometry,
        v0=(geometry.v0 + shift[fi]).astype(geometry.v0.dtype),
        v1=(geometry.v1 + shift[fi]).astype(geometry.v1.dtype),
        v2=(geometry.v2 + shift[fi]).astype(geometry.v2.dtype),
        vertices=(geometry.vertices + shift[geometry.vertex_frame]).astype(geometry.vertices.dtype))
