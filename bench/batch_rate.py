"""`tbuffer batch` against the renderer's own frame rate, on the same animation.

The animation: SCENE (default teapot, 512x512) at --frames imaging times, a new time each
frame as in a user's animation. In-process: one renderer (every core), `render(scene)` of
every frame of the job, one warm-up frame first (the kernel build is not a frame). Batch:
`tbuffer batch JOB.toml --force` in a subprocess on a job with the same frames, writing
EXR (all channels) or PNG. Its frames/s are counted two ways: end to end (the command's
wall time, start-up included) and steady (from the file of frame --skip to the last, by
their modification times: the rate a long job settles at). Its CPU time per frame (all its
processes, sampled while frames --skip to frames - --skip are written) is the figure that
load on a shared machine moves least. The two kinds of run alternate, --rounds times each,
so load drifts hit both alike; medians. The goal: steady batch >= 0.5x the renderer's own
rate. The encoder alone (Image.save of rendered frames with the job's settings) is timed
too: a batch on a CPU that keeps as many cores busy as the renderer reaches at most
render / (render + encode) CPU of its rate, however its writes overlap (render: as a
batch worker renders, a PNG job's frames with the device's 8-bit preview).
--baseline DIR adds a third run each round: the `tbuffer batch` of another checkout
(e.g. a worktree of main), for before/after ratios from one run.

    python3 bench/batch_rate.py [--scene teapot] [--size 512] [--frames 120] [--rounds 2]
                                [--format exr] [--exr-compression zstd] [--png-compression 1]
                                [--baseline DIR]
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


def _tree_cpu(proc) -> dict:
    """CPU seconds (user + system) so far of a batch process and its workers, by part:
    'process' (the batch process: manifest, progress, task hand-out), 'writers' (the
    workers' writer threads, named batch-write_N: encoding and file writes) and 'render'
    (the rest of the workers: the renderer's host code and its PoCL threads, task and
    result hand-offs). A thread that starts and ends between two samples is missed."""
    import psutil
    from tbuffer.tools.batch import WRITER_THREAD
    parts = {"process": 0.0, "writers": 0.0, "render": 0.0}
    for q in [proc, *proc.children(recursive=True)]:
        try:
            threads = q.threads()
        except psutil.Error:
            continue
        for t in threads:
            part = "process" if q.pid == proc.pid else "render"
            if part == "render":
                try:
                    with open(f"/proc/{q.pid}/task/{t.id}/comm") as f:
                        if f.read().startswith(WRITER_THREAD):
                            part = "writers"
                except OSError:
                    pass
            parts[part] += t.user_time + t.system_time
    return parts


def batch_rate(job: Path, frames: int, skip: int, workers: int | None,
               root: Path = ROOT, writers: int | None = None) -> tuple[float, float, dict]:
    """(end-to-end frames/s, steady frames/s, steady CPU ms per frame: 'total', and by
    part as _tree_cpu) of one `tbuffer batch --force` run of the checkout at `root`."""
    import psutil
    args = [sys.executable, "-m", "tbuffer.tools.cli", "batch", str(job), "--force", "-q"]
    if workers:
        args += ["--workers", str(workers)]
    if writers is not None:
        args += ["--writers", str(writers)]
    env = dict(os.environ, PYTHONPATH=str(root) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    out = job.parent / "out"

    def written() -> int:
        try:
            return sum(1 for p in out.iterdir() if p.name.startswith("frame_"))
        except OSError:
            return 0
    for p in out.glob("frame_*"):          # count this run's files only (--force rewrites)
        p.unlink()
    t0 = time.perf_counter()
    proc = subprocess.Popen(args, env=env, cwd=job.parent, stdout=subprocess.DEVNULL)
    ps = psutil.Process(proc.pid)
    marks = []                              # (frames written, CPU seconds) at skip, frames - skip
    for target in (skip, frames - skip):
        while proc.poll() is None and written() < target:
            time.sleep(0.01)
        if proc.poll() is None:
            marks.append((written(), _tree_cpu(ps)))
    if proc.wait() != 0:
        raise SystemExit(f"batch failed (exit code {proc.returncode})")
    wall = time.perf_counter() - t0
    stamps = sorted(p.stat().st_mtime_ns for p in out.iterdir() if p.name.startswith("frame_"))
    if len(stamps) != frames:
        raise SystemExit(f"batch wrote {len(stamps)} of {frames} frames")
    span = (stamps[-1] - stamps[skip]) * 1e-9
    cpu_ms = {k: 1e3 * (marks[1][1][k] - marks[0][1][k]) / (marks[1][0] - marks[0][0])
              if len(marks) == 2 and marks[1][0] > marks[0][0] else float("nan")
              for k in ("process", "writers", "render")}          # nan: too few frames
    cpu_ms["total"] = sum(cpu_ms.values())
    return frames / wall, (frames - 1 - skip) / span if span > 0 else float("inf"), cpu_ms


def batch_render(renderer, job, scene):
    """renderer.render(scene) as a batch worker renders the job's frames: a PNG job's with
    the device's 8-bit preview (batch.device_preview)."""
    from tbuffer.tools.batch import device_previews
    if device_previews("tbuffer", job.output):
        return renderer.render(scene, preview=(job.exposure, job.tonemap))
    return renderer.render(scene)


def render_cpu_ms(renderer, job, scenes) -> float:
    """The renderer's CPU ms per frame over the job's frames (this process), as a batch
    worker renders them (batch_render)."""
    c0 = time.process_time()
    for sc in scenes:
        batch_render(renderer, job, sc)
    return 1e3 * (time.process_time() - c0) / len(scenes)


def encode_cpu_ms(renderer, job, scenes, folder: Path, count: int = 24) -> float:
    """CPU ms per frame of the batch's encoder alone (Image.save with the job's EXR or PNG
    settings, as a batch worker calls it) on up to `count` of the job's frames, rendered
    first as a worker renders them, one warm-up write before; in this process, one thread,
    no render beside it."""
    images = [batch_render(renderer, job, sc) for sc in scenes[:count]]
    suffix = Path(job.output).suffix

    def save(i, img):
        img.save(folder / f"encode_{i % 4}{suffix}", exposure=job.exposure, tonemap=job.tonemap,
                 exr_compression=job.exr_compression, png_compression=job.png_compression)
    save(0, images[0])        # warm-up: the PNG preview's table and the zstd level, once
    c0 = time.process_time()
    for i, img in enumerate(images):
        save(i, img)
    return 1e3 * (time.process_time() - c0) / len(images)


def measure(scene: str = "teapot", size: int = 512, frames: int = 120, rounds: int = 2,
            fmt: str = "exr", exr_compression: str | None = None,
            png_compression: int | None = None, workers: int | None = None,
            baseline: Path | None = None) -> dict:
    from tbuffer.pipeline.renderer import Renderer
    from tbuffer.tools.batch import encoder_description
    from tbuffer.tools.batch_job import expand_job, load_job
    skip = max(1, frames // 10)
    runs = {"batch": ROOT} | ({"baseline": Path(baseline).resolve()} if baseline else {})
    with tempfile.TemporaryDirectory(prefix="batch_rate.") as tmp:
        job = write_job(Path(tmp), scene, size, frames, fmt, exr_compression, png_compression)
        loaded = load_job(job)
        scenes = [f.scene for f in expand_job(loaded)]
        renderer = Renderer()
        renders, render_cpus, encode_cpus = [], [], []
        got = {name: {"end": [], "steady": [], "cpu": [], "ratio": []} for name in runs}
        for _ in range(rounds):
            for name, root in runs.items():
                renders.append(render_rate(renderer, scenes))
                end, steady, cpu = batch_rate(job, frames, skip, workers, root)
                for k, v in (("end", end), ("steady", steady), ("cpu", cpu),
                             ("ratio", steady / renders[-1])):
                    got[name][k].append(v)
                # the renderer's and the encoder's CPU beside each batch run: the same load
                render_cpus.append(render_cpu_ms(renderer, loaded, scenes))
                encode_cpus.append(encode_cpu_ms(renderer, loaded, scenes, Path(tmp)))
    med = statistics.median
    render_fps = med(renders)
    res = {"scene": scene, "size": size, "frames": frames, "rounds": rounds, "format": fmt,
           "exr_compression": exr_compression, "png_compression": png_compression,
           "device": renderer.device_name, "render_fps": render_fps,
           "render_cpu_ms": med(render_cpus), "encoder": encoder_description(loaded),
           "encode_cpu_ms": med(encode_cpus), "load": os.getloadavg()[0]}
    # Every frame of a batch costs at least its render and its encoding in CPU: a batch that
    # keeps as many cores busy as the renderer does reaches at most render / (render +
    # encode) CPU of its rate, however its writes overlap (CPU times: little moved by load).
    res["cpu_bound_ratio"] = res["render_cpu_ms"] / (res["render_cpu_ms"] + res["encode_cpu_ms"])
    for name, g in got.items():
        pre = "" if name == "batch" else "baseline_"
        res |= {f"{pre}batch_end_to_end_fps": med(g["end"]),
                f"{pre}batch_steady_fps": med(g["steady"]),
                f"{pre}batch_cpu_ms": med(c["total"] for c in g["cpu"]),
                f"{pre}batch_cpu_parts_ms": {k: med(c[k] for c in g["cpu"])
                                             for k in ("render", "writers", "process")},
                f"{pre}ratio": med(g["steady"]) / render_fps,
                f"{pre}ratio_end_to_end": med(g["end"]) / render_fps,
                f"{pre}round_ratios": g["ratio"]}
    return res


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
    ap.add_argument("--baseline", type=Path, default=None,
                    help="another checkout whose tbuffer batch runs alternately with this one")
    a = ap.parse_args(argv)
    res = measure(a.scene, a.size, a.frames, a.rounds, a.format, a.exr_compression,
                  a.png_compression, a.workers, a.baseline)
    how = {"exr": f"EXR, compression {a.exr_compression or 'default'}",
           "png": f"PNG, level {a.png_compression if a.png_compression is not None else 'default'}"}
    print(f"{a.scene} {a.size}x{a.size}, {a.frames} imaging times, {how[a.format]}; "
          f"{res['device']}; load average {res['load']:.1f} at the end")
    print(f"renderer's own rate: {res['render_fps']:.1f} frames/s; "
          f"{res['render_cpu_ms']:.1f} ms CPU a frame as a batch worker renders them")
    print(f"encoder alone ({res['encoder']}): {res['encode_cpu_ms']:.1f} ms CPU a frame; "
          f"a batch as busy as the renderer: at most {res['cpu_bound_ratio']:.2f}x "
          f"(render / (render + encode) CPU)")
    for pre, what in (("", "batch"), ("baseline_", f"baseline {a.baseline}")):
        if f"{pre}ratio" not in res:
            continue
        rounds = ", ".join(f"{r:.2f}" for r in res[f"{pre}round_ratios"])
        print(f"{what}, steady: {res[f'{pre}batch_steady_fps']:.1f} frames/s written "
              f"({res[f'{pre}ratio']:.2f}x the renderer; goal >= 0.5x; by round {rounds}), "
              f"{res[f'{pre}batch_cpu_ms']:.1f} ms CPU a frame")   # nan: too few frames
        parts = res[f"{pre}batch_cpu_parts_ms"]
        print(f"{what}, CPU a frame by part: workers' render {parts['render']:.1f} ms "
              f"(renderer, its PoCL threads, hand-offs; the encoding too where a worker "
              f"has no writer threads), writer threads "
              f"{parts['writers']:.1f} ms (encoding, files), batch process "
              f"{parts['process']:.1f} ms")
        print(f"{what}, end to end (start-up included): "
              f"{res[f'{pre}batch_end_to_end_fps']:.1f} frames/s "
              f"({res[f'{pre}ratio_end_to_end']:.2f}x)")
    print(f"medians of {a.rounds} rounds, renderer and batch alternating")
    return res


if __name__ == "__main__":
    main()
