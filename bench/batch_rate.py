"""`tbuffer batch` against the renderer's own frame rate, on the same animation.

The animation: SCENE (default teapot, 512x512) at --frames imaging times, a new time each
frame as in a user's animation. In-process: one renderer (every core), `render(scene)` of
every frame of the job, one warm-up frame first (the kernel build is not a frame). Batch:
`tbuffer batch JOB.toml --force` in a subprocess on a job with the same frames, writing
EXR (all channels) or PNG. Its frames/s are counted two ways: end to end (the command's
wall time, start-up included) and steady (from the file of frame --skip to the last, by
their modification times: the rate a long job settles at). The two kinds of run alternate,
--rounds times each, so load drifts hit both alike; medians. The goal: steady batch
>= 0.5x the renderer's own rate.

    python3 bench/batch_rate.py [--scene teapot] [--size 512] [--frames 120] [--rounds 2]
                                [--format exr] [--exr-compression zstd] [--png-compression 1]
"""
from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def write_job(folder: Path, scene: str, size: int, frames: int, fmt: str,
              exr_compression: str | None, png_compression: int | None) -> Path:
    lines = [f'scene = "{scene}"', f'output = "out/frame_{{index:05d}}.{fmt}"',
             f"width = {size}", f"height = {size}"]
    if exr_compression is not None:
        lines.append(f'exr_compression = "{exr_compression}"')
    if png_compression is not None:
        lines.append(f"png_compression = {png_compression}")
    lines += ["[sweep]", f"time = {{ start = 10.0, stop = 14.0, count = {frames} }}"]
    job = folder / "job.toml"
    job.write_text("\n".join(lines) + "\n")
    return job


def render_rate(renderer, scenes) -> float:
    """Frames/s of one renderer over the job's frames (a warm-up frame first)."""
    renderer.render(scenes[0])
    t0 = time.perf_counter()
    for sc in scenes:
        renderer.render(sc)
    return len(scenes) / (time.perf_counter() - t0)


def batch_rate(job: Path, frames: int, skip: int, workers: int | None) -> tuple[float, float]:
    """(end-to-end frames/s, steady frames/s) of one `tbuffer batch --force` run."""
    args = [sys.executable, "-m", "tbuffer.tools.cli", "batch", str(job), "--force", "-q"]
    if workers:
        args += ["--workers", str(workers)]
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    t0 = time.perf_counter()
    subprocess.run(args, check=True, env=env, cwd=job.parent, stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    out = job.parent / "out"
    stamps = sorted(p.stat().st_mtime_ns for p in out.iterdir() if p.name.startswith("frame_"))
    if len(stamps) != frames:
        raise SystemExit(f"batch wrote {len(stamps)} of {frames} frames")
    span = (stamps[-1] - stamps[skip]) * 1e-9
    return frames / wall, (frames - 1 - skip) / span if span > 0 else float("inf")


def measure(scene: str = "teapot", size: int = 512, frames: int = 120, rounds: int = 2,
            fmt: str = "exr", exr_compression: str | None = None,
            png_compression: int | None = None, workers: int | None = None) -> dict:
    from tbuffer.pipeline.renderer import Renderer
    from tbuffer.tools.batch_job import expand_job, load_job
    skip = max(1, frames // 10)
    with tempfile.TemporaryDirectory(prefix="batch_rate.") as tmp:
        job = write_job(Path(tmp), scene, size, frames, fmt, exr_compression, png_compression)
        scenes = [f.scene for f in expand_job(load_job(job))]
        renderer = Renderer()
        renders, ends, steadies = [], [], []
        for _ in range(rounds):
            renders.append(render_rate(renderer, scenes))
            end, steady = batch_rate(job, frames, skip, workers)
            ends.append(end)
            steadies.append(steady)
    render_fps, end_fps, steady_fps = (statistics.median(x) for x in (renders, ends, steadies))
    return {"scene": scene, "size": size, "frames": frames, "rounds": rounds, "format": fmt,
            "exr_compression": exr_compression, "png_compression": png_compression,
            "device": renderer.device_name, "render_fps": render_fps,
            "batch_end_to_end_fps": end_fps, "batch_steady_fps": steady_fps,
            "ratio": steady_fps / render_fps, "ratio_end_to_end": end_fps / render_fps}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="teapot")
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--frames", type=int, default=120)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--format", choices=["exr", "png"], default="exr")
    ap.add_argument("--exr-compression", default=None, help="job's exr_compression (default: batch's)")
    ap.add_argument("--png-compression", type=int, default=None,
                    help="job's png_compression (default: batch's)")
    ap.add_argument("--workers", type=int, default=None)
    a = ap.parse_args(argv)
    res = measure(a.scene, a.size, a.frames, a.rounds, a.format, a.exr_compression,
                  a.png_compression, a.workers)
    how = {"exr": f"EXR, compression {a.exr_compression or 'default'}",
           "png": f"PNG, zlib level {a.png_compression if a.png_compression is not None else 'default'}"}
    print(f"{a.scene} {a.size}x{a.size}, {a.frames} imaging times, {how[a.format]}; "
          f"{res['device']}")
    print(f"renderer's own rate: {res['render_fps']:.1f} frames/s")
    print(f"batch, steady: {res['batch_steady_fps']:.1f} frames/s written "
          f"({res['ratio']:.2f}x the renderer; goal >= 0.5x)")
    print(f"batch, end to end (start-up included): {res['batch_end_to_end_fps']:.1f} frames/s "
          f"({res['ratio_end_to_end']:.2f}x)")
    print(f"medians of {a.rounds} rounds, renderer and batch alternating")
    return res


if __name__ == "__main__":
    main()
