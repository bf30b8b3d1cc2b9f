"""Checks that a scene can be rendered as asked, shared by both renderers."""
from __future__ import annotations

import warnings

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


def check_device_memory(scene, need: dict, global_bytes: int, alloc_bytes: int,
                        device: str) -> None:
    """DeviceError, naming the size and the limit, when the device buffers a render needs
    cannot fit: `need` maps what ('a 8192x8192 image', '5780000 triangles') to (total bytes,
    bytes of its largest single buffer). Checked before anything is allocated, so that no
    allocation fails half-way (PoCL reports CL_MEM_OBJECT_ALLOCATION_FAILURE, or nothing)."""
    mib = 2**20
    for what, (_, largest) in need.items():
        if largest > alloc_bytes:
            raise DeviceError(
                f"{scene.source}: {what}: {largest / mib:.0f} MiB in one device buffer, more "
                f"than the {alloc_bytes / mib:.0f} MiB one allocation may take on {device}: "
                "reduce the resolution or the triangle count")
    total = sum(t for t, _ in need.values())
    if total > global_bytes:
        parts = " and ".join(need)
        raise DeviceError(
            f"{scene.source}: {parts}: about {total / mib:.0f} MiB of device memory, "
            f"more than the {global_bytes / mib:.0f} MiB of {device}: reduce the resolution "
            "or the triangle count")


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


def check_camera_outside(scene, geometry, times=None, time=None) -> None:
    """SceneError if the camera event at some imaging time (`times` of an exposure ending at
    `time`; default: the camera's own, camera.imaging_times) lies inside a closed object, tested in the object's rest
    frame against its triangles (geometry.closed marks them). The one check a frame at a new
    imaging time runs."""
    cam = scene.camera
    times = imaging_times(cam) if times is None else np.asarray(times, np.float64)
    time = cam.time if time is None else time
    # Frames of an animation or a bench repeat the same events: remember the answers (a
    # scene that passed with these camera events and frame motions passes again).
    passed = geometry.__dict__.setdefault("_outside_memo", set())
    events = (np.asarray(cam.position, np.float64).tobytes(), times.tobytes(), float(scene.c),
           tuple((scene.frame_index(o.frame),) for o in scene.objects),
           tuple((tuple(np.ravel(f.beta).tolist()),
                  None if f.origin is None else tuple(np.ravel(f.origin).tolist()),
                  float(f.origin_time)) for f in scene.frames))
    if events in passed:
        return
    x_in_frame = {}              # frame index -> the camera events in its rest coordinates
    for i, (sel, bounds) in sorted(_closed_objects(geometry).items()):
        obj = scene.objects[i]
        f = scene.frame_index(obj.frame)
        if f not in x_in_frame:
            fr = scene.frames[f]
            x_in_frame[f], _ = object_from_camera(
                np.broadcast_to(cam.position, (len(times), 3)), times, fr.beta, scene.c,
                fr.origin, fr.origin_time)
        x_object = x_in_frame[f]
        lo, hi = bounds
        if not np.any(np.all((x_object > lo) & (x_object < hi), axis=1)):
            continue             # outside its box: no need to gather its triangles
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
            k = int(np.argmax(inside))
            when = (f"at the imaging time {times[k]:g}" if len(times) == 1 else
                    f"at imaging time {times[k]:g} of the shutter "
                    f"[{time - cam.shutter:g}, {time:g}] ({int(inside.sum())} of "
                    f"{len(times)} imaging times)")
            raise SceneError(f"{scene.source}: the camera at {cam.position.tolist()} is inside "
                             f"object {i} ({obj.name}, a closed {obj.shape}) {when}: nothing "
                             "outside it would be visible")
    if len(passed) > 4096:
        passed.clear()
    passed.add(events)
