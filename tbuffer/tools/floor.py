"""The Embree floor: a bare primary-visibility pass with Embree, the floor of any ray tracer
on this machine (issue 12).

The same triangles as the scene (`tbuffer.geometry.build_geometry`: v0, v1, v2 in their
rest frames, at rest, no relativity; taken from the renderers' SceneCache, so a scene that
the bench renders and floors is built once, untimed as before), one closest-hit query per
pixel-centre ray from the camera position (`scene.camera.basis().pixel_directions()`),
primID-only (embreex runs those without the GIL), on every core through a thread pool over
row chunks. Nothing else: no frame transforms, no float64 hit parameter, no shading, no
image. A renderer that does the relativistic work can be measured against this pass; no ray
tracer doing at least one primary ray per pixel on the same BVH library can beat it.

The BVH build is timed apart and reused across frames; the rays are generated once, before
timing (the floor is the traversal alone). Frame time = the median of `repeats` frames
after `warmup` frames (more until `warmup_min_seconds` have passed since the first: warm_up).

API: `EmbreeFloor(scene, threads)` then `.frame() -> (seconds, hits)`;
`measure_floor(scene, repeats, warmup, threads) -> dict` (a bench case).
"""
from __future__ import annotations

import os
import statistics
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from ..errors import TBufferError
from ..prepared import SceneCache

# Row chunks per thread: a few, so that a chunk of sky and a chunk of dense geometry even out.
CHUNKS_PER_THREAD = 4

# The floor's geometry: the renderers' (a scene built once per process, under its
# geometry_key, whichever of them asks first); the last one is kept for the next measurement.
_SCENES = SceneCache()


def embree_available() -> tuple[bool, str]:
    try:
        from embreex import rtcore_scene  # noqa: F401
    except ImportError as e:
        return False, f"embreex not importable ({e})"
    return True, ""


class EmbreeFloor:
    """One Embree BVH of the scene's rest-frame triangles and the camera's primary rays."""

    def __init__(self, scene, threads: int | None = None):
        from embreex import rtcore as rtc
        from embreex import rtcore_scene as rtcs
        from embreex.mesh_construction import TriangleMesh

        self.threads = max(int(threads or os.cpu_count() or 1), 1)
        g = _SCENES.geometry_of(scene)[0]
        self.triangles = int(len(g.v0))
        if self.triangles == 0:
            raise TBufferError("Embree floor: the scene has no triangles")
        cam = scene.camera
        self.width, self.height = int(cam.width), int(cam.height)
        t0 = time.perf_counter()
        self.device = rtc.EmbreeDevice()
        self.scene = rtcs.EmbreeScene(self.device)
        verts = np.ascontiguousarray(np.stack([g.v0, g.v1, g.v2], axis=1), np.float32)
        self._mesh = TriangleMesh(self.scene, verts)
        # The first run commits (builds) the BVH; do it before threads share the scene.
        self.scene.run(np.zeros((1, 3), np.float32), np.ones((1, 3), np.float32))
        self.build_seconds = time.perf_counter() - t0
        dirs = cam.basis().pixel_directions().astype(np.float32)          # (H, W, 3)
        origin = np.asarray(cam.position, np.float32).reshape(1, 3)
        n_chunks = min(self.height, self.threads * CHUNKS_PER_THREAD)
        self.chunks = []
        for rows in np.array_split(np.arange(self.height), n_chunks):
            d = np.ascontiguousarray(dirs[rows[0]:rows[-1] + 1].reshape(-1, 3))
            o = np.ascontiguousarray(np.broadcast_to(origin, d.shape))
            self.chunks.append((o, d))
        self.pool = ThreadPoolExecutor(max_workers=self.threads)

    @property
    def rays(self) -> int:
        return self.width * self.height

    def _run(self, chunk) -> int:
        o, d = chunk
        return int(np.count_nonzero(self.scene.run(o, d) >= 0))

    def frame(self) -> tuple[float, int]:
        """One pass over every pixel: (seconds, rays that hit a triangle)."""
        t0 = time.perf_counter()
        hits = sum(self.pool.map(self._run, self.chunks))
        return time.perf_counter() - t0, hits

    def close(self):
        self.pool.shutdown(wait=True)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def warm_up(frame, warmup: int, min_seconds: float = 0.0):
    """Calls frame() `warmup` times, and more until min_seconds have passed since the first
    call returned (a new scene's first frame builds and uploads it, which is not warming
    up: the slower frames after it are); returns (frames, seconds) and the last result."""
    t0, done, result = time.perf_counter(), 0, None
    settled = t0
    while done < max(warmup, 0) or (done and time.perf_counter() - settled < min_seconds):
        result = frame()
        done += 1
        if done == 1:
            settled = time.perf_counter()
    return done, time.perf_counter() - t0, result


def measure_floor(scene, repeats: int = 5, warmup: int = 1, threads: int | None = None,
                  max_seconds: float | None = None, warmup_min_seconds: float = 0.0) -> dict:
    """The Embree floor of `scene`: {'status', 'seconds' (frame median), 'seconds_min',
    'frame_seconds', 'build_seconds', 'rays_per_second', 'rays', 'hits', 'triangles',
    'threads'}; status 'unavailable' (with a note) without embreex."""
    ok, why = embree_available()
    if not ok:
        return {"status": "unavailable", "note": why, "seconds": None}
    try:
        with EmbreeFloor(scene, threads) as fl:
            warm_up(fl.frame, warmup, warmup_min_seconds)
            frames, hits = [], 0
            t1 = time.perf_counter()
            for _ in range(max(repeats, 1)):
                s, hits = fl.frame()
                frames.append(s)
                if max_seconds is not None and time.perf_counter() - t1 > max_seconds:
                    break
            med = float(statistics.median(frames))
            return {"status": "ok", "seconds": med, "seconds_min": min(frames),
                    "frame_seconds": frames, "build_seconds": fl.build_seconds,
                    "rays": fl.rays, "hits": hits, "rays_per_second": fl.rays / med if med else None,
                    "triangles": fl.triangles, "threads": fl.threads,
                    "width": fl.width, "height": fl.height}
    except TBufferError as e:
        return {"status": "error", "note": str(e), "seconds": None}
