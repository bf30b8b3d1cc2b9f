"""Where the camera sees each object at the imaging time (`tbuffer where`, and the reason an
empty render gives for showing nothing).

For each object the centre of its rest-frame mesh (its `center`, through its transform, or
the middle of its bounding box) is a point at rest in the object's frame; its worldline in S
is a straight line x(t) = x0 + v (t - t0), v = beta c. The camera at (P, t_cam) sees the
light that left the retarded event, the solution t_E <= t_cam of |P - x(t_E)| = c (t_cam -
t_E): the apparent direction is x(t_E) - P (from the camera into the scene), t_E the emission
time, and the camera's projection of the direction the pixel.
"""
from __future__ import annotations

import math

import numpy as np

from .camera import camera_basis
from .errors import SceneError
from .relativity import camera_from_frame


def object_centre(obj) -> np.ndarray:
    """Rest-frame centre (3,) of a scene object: `center` through its transform, else the middle
    of its mesh's bounding box."""
    if "center" in obj.params:
        centre = np.asarray(obj.params["center"], np.float64)
        transform = obj.params.get("transform")
        if transform is not None:
            centre = transform[:3, :3] @ centre + transform[:3, 3]
        return centre
    from .shapes import build_mesh
    v = build_mesh(obj.shape, obj.params).vertices
    return 0.5 * (v.min(axis=0) + v.max(axis=0))


def retarded(frame, x_rest, x_camera, t_camera, c: float = 1.0):
    """(position (3,), S time) of the event on the worldline of the point at rest at x_rest in
    `frame` (a scene Frame) whose light reaches the camera event (x_camera, t_camera)."""
    v = np.asarray(frame.beta, np.float64) * c
    x0, t0 = camera_from_frame(frame, np.asarray(x_rest, np.float64), 0.0, c)
    x0, t0 = np.asarray(x0, np.float64), float(t0)
    w = np.asarray(x_camera, np.float64) - (x0 + v * (t_camera - t0))   # P - x(t_cam)
    # tau = t_cam - t_E >= 0: |w + v tau| = c tau, i.e. (c^2 - v^2) tau^2 - 2 (w.v) tau - w^2 = 0
    a = c * c - float(v @ v)
    b = float(w @ v)
    ww = float(w @ w)
    tau = (b + math.sqrt(b * b + a * ww)) / a
    t_e = t_camera - tau
    return x0 + v * (t_e - t0), t_e


def where(scene) -> list[dict]:
    """Per object: name, frame, apparent unit direction (3,), emission time, distance (the
    S-distance the light travelled), pixel (x, y) as integers (None behind the camera),
    in_view, and status: 'in view', 'out of view', 'behind the camera' or 'has already passed'
    (behind the camera and moving away from the view direction)."""
    cam = scene.camera
    basis = camera_basis(cam.position, cam.look_at, cam.up, cam.fov, cam.width, cam.height)
    rows = []
    for i, obj in enumerate(scene.objects):
        frame = scene.frames[scene.frame_index(obj.frame)]
        try:
            centre = object_centre(obj)
        except SceneError as e:          # a mesh file's: say which scene and object
            raise SceneError(f"{scene.source}: object {i} ({obj.name}): {e}") from None
        x_e, t_e = retarded(frame, centre, cam.position, cam.time, scene.c)
        rel = x_e - np.asarray(cam.position, np.float64)
        dist = float(np.linalg.norm(rel))
        d = rel / dist if dist > 0 else np.asarray(basis.forward, np.float64)
        front = float(d @ basis.forward) > 0
        pix = basis.project(d) if front else np.array([np.nan, np.nan])
        pixel = None
        in_view = False
        if front and np.all(np.isfinite(pix)):
            pixel = [int(math.floor(pix[0])), int(math.floor(pix[1]))]
            in_view = 0 <= pixel[0] < cam.width and 0 <= pixel[1] < cam.height
        if in_view:
            status = "in view"
        elif front:
            status = "out of view"
        elif float(np.asarray(frame.beta) @ basis.forward) < 0:
            status = "has already passed"
        else:
            status = "behind the camera"
        rows.append({"index": i, "name": obj.name or f"object {i}", "shape": obj.shape,
                     "frame": obj.frame, "direction": d.tolist(), "emission_time": float(t_e),
                     "distance": dist, "pixel": pixel, "in_view": bool(in_view),
                     "status": status})
    return rows


def nothing_visible(scene) -> str:
    """One line saying why an empty image shows nothing (from `where`)."""
    rows = where(scene)
    if not rows:
        return "nothing visible: the scene has no objects"
    parts = []
    for r in rows:
        d = "({:+.3f}, {:+.3f}, {:+.3f})".format(*r["direction"])
        why = ("is in view but covers no pixel centre" if r["in_view"] else
               r["status"] if r["status"] == "has already passed" else "is " + r["status"])
        parts.append(f"object {r['name']!r} {why} (apparent direction {d}, "
                     f"emitted at t = {r['emission_time']:.4g})")
    return "nothing visible: " + "; ".join(parts)
