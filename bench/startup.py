"""Start-up cost of a one-shot `tbuffer render` against the floor of any OpenCL program.

The floor is a fresh Python that imports numpy and pyopencl and makes a PoCL (CPU) context
and queue; the one-shot run is `python -m tbuffer.tools.cli render SCENE -o OUT --width W
--height W` in a fresh process (kernels from PoCL's cache after the warm-up run). Both are
whole-process wall times, medians of --repeats runs. Prints both and their ratio (the
target is at most 2.5x).

    python3 bench/startup.py [--repeats 5] [--scene teapot] [--size 64]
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

FLOOR = """
import numpy, pyopencl as cl
devices = [d for p in cl.get_platforms() if 'portable' in p.name.lower()
           for d in p.get_devices()] or cl.get_platforms()[0].get_devices()
ctx = cl.Context([devices[0]])
queue = cl.CommandQueue(ctx)
queue.finish()
"""
ROOT = Path(__file__).resolve().parents[1]


def _wall(cmd: list[str], env: dict) -> float:
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    return time.perf_counter() - t0


def measure(repeats: int = 5, scene: str = "teapot", size: int = 64) -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT)] + [p for p in [env.get("PYTHONPATH")] if p])
    with tempfile.TemporaryDirectory() as tmp:
        out = str(Path(tmp) / "startup.exr")
        render = [sys.executable, "-m", "tbuffer.tools.cli", "render", scene, "-o", out,
                  "--width", str(size), "--height", str(size)]
        floor = [sys.executable, "-c", FLOOR]
        # warm-up: fills PoCL's kernel cache, and the page cache with what the floor reads
        # too (python, numpy, pyopencl, the OpenCL loader and PoCL: the render imports and
        # makes each), so the floor needs no warm-up run of its own
        _wall(render, env)
        floors, renders = [], []
        for _ in range(repeats):               # interleaved, so load drifts hit both alike
            floors.append(_wall(floor, env))
            renders.append(_wall(render, env))
    f, r = statistics.median(floors), statistics.median(renders)
    return {"floor_s": f, "render_s": r, "ratio": r / f, "floors": floors, "renders": renders,
            "scene": scene, "size": size}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--scene", default="teapot")
    ap.add_argument("--size", type=int, default=64)
    a = ap.parse_args(argv)
    res = measure(a.repeats, a.scene, a.size)
    print(f"floor (python + numpy + pyopencl + PoCL context and queue): {res['floor_s']:.3f} s")
    print(f"one-shot `tbuffer render {a.scene}` at {a.size}x{a.size}: {res['render_s']:.3f} s")
    print(f"ratio: {res['ratio']:.2f}x the floor (target <= 2.5x; medians of {a.repeats})")
    return res


if __name__ == "__main__":
    main()
