"""Checks that a scene can be rendered as asked, shared by both renderers."""
from __future__ import annotations

import warnings
from dataclasses import dataclass
from functools import lru_cache
from typing import NamedTuple

import numpy as np

from .camera import imaging_times
from .errors import DeviceError, SceneError, caller_stacklevel
from .relativity import object_from_camera

HOST_BYTES_PER_PIXEL = 64      # output channels, keys and working copies, both renderers
SMALL_IMAGE_BYTES = 64 << 20   # images below this need not ask the OS for free memory


def _available_memory() -> int:
    import psutil
    return psutil.virtual_memory().available

# Three fixed, generic directions (no axis, no diagonal of a box face): a ray through an
# edge or a vertex could count a crossing twice or not at all; the majority of three cannot
# be fooled by one such accident.
_PROBE_DIRECTIONS = np.array([[0.5773, 0.6123, 0.5401], [-0.6651, 0.2113, 0.7162],
                              [0.1432, -0.8467, 0.5124]])
_PROBE_DIRECTIONS /= np.linalg.norm(_PROBE_DIRECTIONS, axis=1, keepdims=True)


class EmptySceneWarning(UserWarning):
    """The scene has no objects: the image is the background alone."""


def winding_numbers(points: np.ndarray, v0: np.ndarray, v1: np.ndarray, v2: np.ndarray,
                    direction: np.ndarray) -> np.ndarray:
    """Signed crossings of the rays points + s direction (s > 0) with the triangles.

    points (P, 3); v0, v1, v2 (T, 3) float64, outward wound; direction (3,) unit.
    -> (P,) int: for closed outward-wound surfaces, the number of them the point lies in
    (a ray from inside leaves each surface once more than it enters it; one from outside
    enters and leaves each surface it meets). Triangles whose projection along the ray
    misses the point are dropped first; Moller-Trumbore on the rest.
    """
    helper = np.array([1.0, 0, 0]) if abs(direction[0]) < 0.9 else np.array([0, 1.0, 0])
    a = np.cross(direction, helper)
    a /= np.linalg.norm(a)
    b = np.cross(direction, a)
    ab = np.stack([a, b], axis=1)                         # (3, 2): the plane across the ray
    q0, q1, q2 = v0 @ ab, v1 @ ab, v2 @ ab                # (T, 2) projected vertices
    lo = np.minimum(np.minimum(q0, q1), q2)
    hi = np.maximum(np.maximum(q0, q1), q2)
    out = np.zeros(len(points), np.int64)
    for i, p in enumerate(points):
        pq = p @ ab
        near = np.nonzero(np.all((lo <= pq) & (pq <= hi), axis=1))[0]
        if len(near) == 0:
            continue
        t0, e1, e2 = v0[near], v1[near] - v0[near], v2[near] - v0[near]
        pvec = np.cross(direction, e2)
        det = (e1 * pvec).sum(1)                          # = -d.(e1 x e2)
        ok = np.abs(det) > 1e-300
        inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
        tvec = p - t0
        u = (tvec * pvec).sum(1) * inv
        qvec = np.cross(tvec, e1)
        v = (qvec @ direction) * inv
        s = (qvec * e2).sum(1) * inv
        hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (s > 0)
        out[i] = -int(np.sign(det[hit]).sum())            # det < 0: d.n > 0, leaving
    return out


def points_inside_closed(points: np.ndarray, v0, v1, v2, bounds=None) -> np.ndarray:
    """(P,) bool: is each point (P, 3) inside the closed outward-wound triangle surfaces
    (T, 3) x 3? Bounding-box reject first (bounds: their (lo, hi), if known), then signed
    ray crossings along three directions (majority vote)."""
    points = np.atleast_2d(np.asarray(points, np.float64))
    inside = np.zeros(len(points), bool)
    if len(v0) == 0:
        return inside
    if bounds is None:
        bounds = _bounds(v0, v1, v2)
    lo, hi = bounds
    cand = np.nonzero(np.all((points > lo) & (points < hi), axis=1))[0]
    if len(cand) == 0:
        return inside
    v0, v1, v2 = (np.asarray(x, np.float64) for x in (v0, v1, v2))
    votes = sum((winding_numbers(points[cand], v0, v1, v2, d) > 0).astype(int)
                for d in _PROBE_DIRECTIONS)
    inside[cand] = votes >= 2
    return inside


def _bounds(v0, v1, v2):
    lo = np.minimum(np.minimum(v0, v1), v2).min(0).astype(np.float64)
    hi = np.maximum(np.maximum(v0, v1), v2).max(0).astype(np.float64)
    return lo, hi


def _closed_objects(geometry) -> dict:
    """{object index: (triangle indices, (lo, hi))} of the closed objects, computed once per
    geometry (renderers keep it between frames) and kept on it."""
    cached = geometry.__dict__.get("_closed_objects")
    if cached is None:
        cached = {}
        closed = np.nonzero(np.asarray(geometry.closed, bool))[0]
        objs = np.asarray(geometry.obj_index)[closed]
        order = np.argsort(objs, kind="stable")
        ids, starts = np.unique(objs[order], return_index=True)
        for i, sel in zip(ids.tolist(), np.split(closed[order], starts[1:])):
            cached[i] = (sel, _bounds(geometry.v0[sel], geometry.v1[sel], geometry.v2[sel]))
        geometry.__dict__["_closed_objects"] = cached
    return cached


@dataclass(frozen=True)
class ClosedBoxes:
    """The closed objects' boxes stacked, once per geometry, so that a frame tests them all
    in one numpy expression: objects (K,) their indices, ascending; frame (K,) the index of
    the frame each is at rest in; lo, hi (K, 3) their boxes; frames: the distinct frames."""
    objects: np.ndarray
    frame: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    frames: tuple


def closed_boxes(geometry) -> ClosedBoxes:
    """ClosedBoxes of `geometry` (kept on it). An object's triangles are all at rest in its
    frame (geometry.frame_index), so the frame of its first triangle is the object's."""
    cached = geometry.__dict__.get("_closed_boxes")
    if cached is None:
        closed = _closed_objects(geometry)
        ids = np.array(sorted(closed), np.int64)
        frame_index = np.asarray(geometry.frame_index)
        frame = np.array([int(frame_index[closed[i][0][0]]) for i in ids], np.int64)
        lo = np.array([closed[i][1][0] for i in ids], np.float64).reshape(-1, 3)
        hi = np.array([closed[i][1][1] for i in ids], np.float64).reshape(-1, 3)
        cached = ClosedBoxes(ids, frame, lo, hi, tuple(np.unique(frame).tolist()))
        geometry.__dict__["_closed_boxes"] = cached
    return cached


def check_renderable(scene, geometry) -> None:
    """Raise SceneError when the camera sits inside a closed object at any imaging time of
    the exposure, or DeviceError when the image cannot fit in the host's free memory. Warn
    (EmptySceneWarning) when the scene has no objects at all. (A prepared scene runs the
    first two checks once, tbuffer.prepared.prepare, and the last per frame.)"""
    check_host_memory(scene)
    if warn_if_empty(scene):
        return
    check_camera_outside(scene, geometry)


def check_host_memory(scene) -> None:
    """DeviceError when the image cannot fit in the host's free memory (asked of the OS only
    for images above SMALL_IMAGE_BYTES)."""
    cam = scene.camera
    need = cam.width * cam.height * HOST_BYTES_PER_PIXEL
    if need > SMALL_IMAGE_BYTES and need > _available_memory():
        raise DeviceError(f"{scene.source}: a {cam.width}x{cam.height} image needs about "
                          f"{need / 2**30:.1f} GiB of host memory, "
                          f"{_available_memory() / 2**30:.1f} GiB are free")


def warn_if_empty(scene) -> bool:
    """Warn (EmptySceneWarning, attributed to the caller of the model or renderer) when the
    scene has no objects; returns whether it has none."""
    if scene.objects:
        return False
    warnings.warn(f"{scene.source}: the scene has no [[objects]]: the image is the "
                  "background alone", EmptySceneWarning, stacklevel=caller_stacklevel())
    return True


def check_times_in_range(scene, t: np.ndarray, z: np.ndarray) -> None:
    """Raise SceneError when a visible pixel's emission time T = t - Z/c is beyond float32
    (docs/conventions.md, Numeric range): -inf is the T of nothing visible, so such a T
    would read as the background. Happens only for light travel times Z/c above ~3e38
    (a far object with a tiny c)."""
    bad = np.isfinite(z) & ~np.isfinite(t)
    if bad.any():
        raise SceneError(
            f"{scene.source}: a visible point's emission time is beyond the float32 range of "
            f"the T channel (distance {float(z[bad].max()):.3g} / c = {scene.c:g} gives a "
            f"light travel time above 3.4e38): use a larger c or shorter distances")


# A float32 stage places a point to about 8 roundings of 2^-24 of the largest coordinate
# magnitude M it works with (measured: docs/conventions.md, Numeric range).
FLOAT32_PLACEMENT = 2.0**-21


def vertex_extents(geometry, frames: int) -> np.ndarray:
    """(frames,) the largest |coordinate| of each frame's vertices (0 where it has none);
    the renderers keep it with the geometry."""
    out = np.zeros(frames)
    for f in np.unique(geometry.vertex_frame):
        out[f] = np.abs(geometry.vertices[geometry.vertex_frame == f]).max()
    return out


def coordinates_in_play(scene, extents: np.ndarray, times, linear: bool = False,
                        camera_extents=None) -> np.ndarray:
    """(F,) per frame of the scene: the largest coordinate magnitude its float32 stages
    work with, its vertices' (`extents`, vertex_extents) and the camera's at each imaging
    time, in the frame's rest coordinates about its origin event (the T-Buffer: frame_setup
    re-references in float64) or, linear, in its linear coordinates M e (the ray tracer,
    whose geometry is shifted by the origin offsets: raytrace_ref/frames.py).
    camera_extents: (F,) the camera's part, from a caller that transformed the imaging
    events already (the T-Buffer's frame_setup.frame_events, rest coordinates)."""
    from .relativity import object_from_camera
    out = np.zeros(len(scene.frames))
    n = min(len(out), len(extents))       # (kept geometry: frames without objects added)
    out[:n] = extents[:n]
    if camera_extents is not None:
        return np.maximum(out, camera_extents)
    t = np.asarray(times, np.float64)
    for f, frame in enumerate(scene.frames):
        x, _ = object_from_camera(scene.camera.position, t, frame.beta, scene.c,
                                  None if linear else frame.origin,
                                  0.0 if linear else frame.origin_time)
        out[f] = max(out[f], float(np.abs(x).max()))
    return out


def pixel_angle(cam) -> float:
    """A pixel's angle (radians, small-angle): the image height's tangent span over its
    pixels."""
    return _pixel_angle(float(cam.fov), int(cam.height))


@lru_cache(maxsize=64)
def _pixel_angle(fov: float, height: int) -> float:
    # (kept: every frame's range check asks, right after the frame's wait, where numpy's
    # calls cost the most)
    return 2.0 * np.tan(np.radians(fov) / 2.0) / height


def check_float32_range(scene, in_play: np.ndarray, z: np.ndarray, obj_id: np.ndarray,
                        remedy: str) -> None:
    """Raise SceneError when a visible pixel's point is placed (FLOAT32_PLACEMENT of its
    frame's coordinates in play, `in_play`) worse than a pixel's angle at its distance Z:
    outside the renderer's numeric range (docs/conventions.md), where the image would not
    be exact. The common case is one min over Z."""
    pixel = pixel_angle(scene.camera)
    z_min = float(np.min(z)) if z.size else np.inf
    if not np.isfinite(z_min) or FLOAT32_PLACEMENT * in_play.max() <= pixel * z_min:
        return
    frame_of_object = np.array([scene.frame_index(o.frame) for o in scene.objects])
    seen = np.isfinite(z) & (obj_id < len(frame_of_object))
    m = in_play[frame_of_object[obj_id[seen]]]
    error = FLOAT32_PLACEMENT * m / np.maximum(z[seen], np.finfo(np.float32).tiny)
    worst = int(np.argmax(error))
    if error[worst] > pixel:
        obj = int(obj_id[seen][worst])
        raise SceneError(
            f"{scene.source}: outside the renderers' float32 range: object {obj} "
            f"({scene.objects[obj].shape}) works with coordinates up to {m[worst]:.3g}, "
            f"placed to {FLOAT32_PLACEMENT * m[worst]:.2g}, more than a pixel at its distance "
            f"{float(z[seen][worst]):.3g}; {remedy} (docs/conventions.md, Numeric range)")


class FrameRange(NamedTuple):
    """What check_frame_range works with before it looks at a frame's pixels: the frame's
    coordinates in play (coordinates_in_play), the placement bound of the largest and a
    pixel's angle (pixel_angle)."""
    in_play: np.ndarray
    placement: float
    pixel: float


def frame_range(scene, extents: np.ndarray, times, linear: bool,
                camera_extents=None) -> FrameRange:
    """check_frame_range's FrameRange at the imaging `times`, which needs no pixel: a
    renderer computes it while the device renders the frame (the T-Buffer)."""
    in_play = coordinates_in_play(scene, extents, times, linear, camera_extents)
    return FrameRange(in_play, FLOAT32_PLACEMENT * float(in_play.max()), pixel_angle(scene.camera))


def check_frame_range(scene, extents: np.ndarray, times, t: np.ndarray, z: np.ndarray,
                      obj_id: np.ndarray, linear: bool, remedy: str, screened=None,
                      camera_extents=None, in_range: FrameRange | None = None) -> float:
    """The numeric-range checks of a rendered frame (docs/conventions.md, Numeric range):
    its covered pixels' Z finite (check_covered_finite), its emission times within float32
    (check_times_in_range) and its visible points placed within a pixel
    (check_float32_range of coordinates_in_play at the frame's imaging `times`; extents:
    vertex_extents of the prepared geometry). One call per frame.

    screened: (flags, z_below) from a renderer that screened its pixels as it wrote them
    (the T-Buffer's resolve kernel): flags set where a surface pixel has a non-finite T or
    Z or a Z below z_below (a float32); background pixels are T -inf, Z +inf and no object.
    With no flag set and z_below at or above the Z bound, every check passes: the channels
    are not read (0.4-1 ms of numpy passes at 512x512). camera_extents: coordinates_in_play's.
    in_range: frame_range of these arguments, where the caller has it (then extents, times,
    linear and camera_extents are not looked at).
    Returns the Z bound, below which check_float32_range looks at a pixel (its fast path),
    for the next frame's screening."""
    if in_range is None:
        in_range = frame_range(scene, extents, times, linear, camera_extents)
    in_play, placement, pixel = in_range
    if screened is not None:
        flags, z_below = screened
        # check_float32_range's fast path with z_below, at most every surface pixel's Z
        if placement <= pixel * float(np.float32(z_below)) and not flags.any():
            return placement / pixel
    check_covered_finite(scene, in_play, z, obj_id, remedy)
    check_times_in_range(scene, t, z)
    check_float32_range(scene, in_play, z, obj_id, remedy)
    return placement / pixel


def check_covered_finite(scene, in_play: np.ndarray, z: np.ndarray, obj_id: np.ndarray,
                         remedy: str) -> None:
    """Raise SceneError when a covered pixel's Z is not finite: an object so small
    against the coordinates in play that float32 collapses its triangles (a sphere of radius
    1 seen from 9e8 units, where float32 resolves 64 units), which no per-pixel bound sees."""
    covered = obj_id < len(scene.objects)
    bad = covered & ~np.isfinite(z)
    if not bad.any():
        return
    obj = int(obj_id[bad].flat[0])
    m = float(in_play[scene.frame_index(scene.objects[obj].frame)])
    raise SceneError(
        f"{scene.source}: outside the renderers' float32 range: object {obj} "
        f"({scene.objects[obj].shape}) is seen from coordinates up to {m:.3g}, where float32 "
        f"resolves {float(np.spacing(np.float32(m))):.2g} units, and its distance cannot be "
        f"computed; {remedy} (docs/conventions.md, Numeric range)")


def check_camera_outside(scene, geometry, times=None, time=None, camera_events=None) -> None:
    """SceneError if the camera event at some imaging time (`times` of an exposure ending at
    `time`; default: the camera's own, camera.imaging_times) lies inside a closed object,
    tested in the object's rest frame against its triangles (geometry.closed marks them).
    camera_events: (F, times, 3) those events in each frame's rest coordinates, from a
    caller that transformed them already (the T-Buffer's frame_setup.frame_events).
    Run per frame at a new imaging time (as check_frame_range is): every closed object's box
    at once (closed_boxes), the triangles gathered only for the objects whose box holds a
    camera event (and their verdicts kept per camera event in the object's frame: a bench
    repeats its events)."""
    cam = scene.camera
    times = imaging_times(cam) if times is None else np.asarray(times, np.float64)
    time = cam.time if time is None else time
    boxes = closed_boxes(geometry)
    if not len(boxes.objects):
        return
    # the camera events in each used frame's rest coordinates: (frames, times, 3). (An
    # animation's frames are new events: computed and box-tested every frame, which costs
    # less than a memo of every event and frame motion did, ~0.2 ms a frame.)
    x_in_frame = camera_events
    if x_in_frame is None:
        x_in_frame = np.zeros((len(scene.frames), len(times), 3))
        for f in boxes.frames:
            fr = scene.frames[f]
            x_in_frame[f], _ = object_from_camera(
                np.broadcast_to(cam.position, (len(times), 3)), times, fr.beta, scene.c,
                fr.origin, fr.origin_time)
    x_objects = x_in_frame[boxes.frame]                   # (K, times, 3)
    in_box = np.all((x_objects > boxes.lo[:, None]) & (x_objects < boxes.hi[:, None]), axis=2)
    closed = _closed_objects(geometry)
    for k in np.nonzero(in_box.any(axis=1))[0].tolist():  # ascending object index
        i = int(boxes.objects[k])
        sel, bounds = closed[i]
        x_object = x_objects[k]
        memo = geometry.__dict__.setdefault("_inside_memo", {})
        key = (i, x_object.tobytes())
        inside = memo.get(key)
        if inside is None:
            inside = points_inside_closed(x_object, geometry.v0[sel], geometry.v1[sel],
                                          geometry.v2[sel], bounds)
            if len(memo) > 4096:
                memo.clear()
            memo[key] = inside
        if inside.any():
            obj = scene.objects[i]
            j = int(np.argmax(inside))
            when = (f"at the imaging time {times[j]:g}" if len(times) == 1 else
                    f"at imaging time {times[j]:g} of the shutter "
                    f"[{time - cam.shutter:g}, {time:g}] ({int(inside.sum())} of "
                    f"{len(times)} imaging times)")
            raise SceneError(f"{scene.source}: the camera at {cam.position.tolist()} is inside "
                             f"object {i} ({obj.name}, a closed {obj.shape}) {when}: nothing "
                             "outside it would be visible")
