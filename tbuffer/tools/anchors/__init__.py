"""The strongest CPU anchors of issue 27, measured beside the T-Buffer by `tbuffer bench`:
Embree's coherent-packet primary pass (embree_packets.py, the floor of any ray tracer on
this CPU) and Mesa llvmpipe's classical frame (llvmpipe.py, plain rasterization through
OpenGL). Both take the scene's triangles at rest (the classical picture: no relativity),
its camera and its pixels. They live apart from tools/floor.py (embreex's one-ray-a-call
floor) because each needs an optional part of its own (numba and Embree's C library;
moderngl and Mesa's EGL) and each says why it is unavailable.

measure_packets / measure_llvmpipe -> a record like floor.measure_floor's: {'status' ('ok',
'unavailable' or 'error'), 'note', 'seconds' (median frame), 'seconds_min',
'frame_seconds', 'build_seconds', 'threads', 'triangles', 'width', 'height', ...}.
"""
from __future__ import annotations

import statistics
import time

from ...errors import TBufferError
from ..floor import warm_up

ANCHOR_THREADS = 2           # issue 27's anchors run on 2 threads (the dev VM's 2 cores)


def _timed(frame, repeats, warmup, max_seconds, warmup_min_seconds) -> dict:
    """Median and minimum of `repeats` calls of frame() -> seconds after the warm-up."""
    warm_up(frame, warmup, warmup_min_seconds)
    frames = []
    t1 = time.perf_counter()
    for _ in range(max(repeats, 1)):
        frames.append(float(frame()))
        if max_seconds is not None and time.perf_counter() - t1 > max_seconds:
            break
    return {"status": "ok", "seconds": float(statistics.median(frames)),
            "seconds_min": min(frames), "frame_seconds": frames}


def measure_packets(scene, repeats=5, warmup=1, threads=ANCHOR_THREADS, max_seconds=None,
                    warmup_min_seconds=0.0) -> dict:
    """Embree's coherent-packet pass over `scene` (embree_packets.EmbreePackets)."""
    from .embree_packets import EmbreePackets, packets_available
    ok, why = packets_available()
    if not ok:
        return {"status": "unavailable", "note": why, "seconds": None}
    try:
        with EmbreePackets(scene, threads=threads) as ep:
            out = _timed(lambda: ep.frame()[0], repeats, warmup, max_seconds,
                         warmup_min_seconds)
            out.update(build_seconds=ep.build_seconds, threads=ep.threads, packet=ep.packet,
                       hits=ep.frame()[1], rays=ep.rays, triangles=ep.triangles,
                       width=ep.width, height=ep.height, embree_version=ep.version,
                       rays_per_second=ep.rays / out["seconds"] if out["seconds"] else None)
            return out
    except TBufferError as e:
        return {"status": "error", "note": str(e), "seconds": None}


def measure_llvmpipe(scene, repeats=5, warmup=1, threads=ANCHOR_THREADS, max_seconds=None,
                     warmup_min_seconds=0.0) -> dict:
    """Mesa llvmpipe's classical frame of `scene` (llvmpipe.Llvmpipe)."""
    from .llvmpipe import Llvmpipe, llvmpipe_available
    ok, why = llvmpipe_available(threads)
    if not ok:
        return {"status": "unavailable", "note": why, "seconds": None}
    try:
        with Llvmpipe(scene, threads=threads) as lp:
            out = _timed(lp.frame, repeats, warmup, max_seconds, warmup_min_seconds)
            out.update(build_seconds=lp.upload_seconds, threads=lp.threads,
                       renderer=lp.renderer_name, triangles=lp.triangles,
                       closed_triangles=lp.closed_count, width=lp.width, height=lp.height)
            return out
    except TBufferError as e:
        return {"status": "error", "note": str(e), "seconds": None}
