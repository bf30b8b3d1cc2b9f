"""Latency of `tbuffer view`: a GET /frame round trip against the same render in-process.

In-process: one renderer (its kernel build timed apart), `render(scene)` of the scene at
--size, and the same plus the PNG preview /frame makes of it (`preview_rgb8_fast`, zlib
level 1). Served: `tbuffer view SCENE --no-browser --port 0` in a subprocess (start-up and
kernel build timed apart), then GET /frame?width=N&height=N from this process, a new
connection each, until the PNG's last byte. One warm-up each, then --repeats frames of
each, alternating, so load drifts hit both alike; medians. The target is served <= 3x
in-process.

    python3 bench/view_latency.py [--scene teapot] [--size 512] [--repeats 15] [--renderer tbuffer]
"""
from __future__ import annotations

import argparse
import signal
import statistics
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def start_view(scene: str) -> tuple[subprocess.Popen, str, float]:
    """`tbuffer view` in a subprocess: (process, URL, seconds until it served)."""
    from tbuffer.tools.view import launch
    t0 = time.perf_counter()
    proc, url, _, _ = launch(scene, "--port", "0", timeout=600)
    if url is None:
        proc.kill()
        raise SystemExit(f"tbuffer view did not start (exit {proc.wait()})")
    return proc, url, time.perf_counter() - t0


def measure(scene: str = "teapot", size: int = 512, repeats: int = 15,
            renderer: str = "tbuffer") -> dict:
    import tbuffer
    from tbuffer.tools.view import Viewer, encode
    sc = tbuffer.load_scene(scene, width=size, height=size)
    viewer = Viewer(sc)
    t0 = time.perf_counter()
    r = viewer.renderer(renderer)
    build_s = time.perf_counter() - t0
    proc, url, start_s = start_view(scene)
    frame_url = f"{url}frame?width={size}&height={size}&renderer={renderer}"

    def in_process():
        t = time.perf_counter()
        img = r.render(sc)
        rendered = time.perf_counter()
        encode(viewer.preview(img, sc), "png")
        return rendered - t, time.perf_counter() - t

    def served():
        t = time.perf_counter()
        with urllib.request.urlopen(frame_url, timeout=120) as resp:
            resp.read()
        return time.perf_counter() - t

    try:
        in_process(), served()                     # warm-up: work-group builds, caches
        renders, with_png, gets = [], [], []
        for _ in range(repeats):
            a, b = in_process()
            renders.append(a)
            with_png.append(b)
            gets.append(served())
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(30)
        viewer.executor.shutdown()
    render_s, png_s, get_s = (statistics.median(x) for x in (renders, with_png, gets))
    return {"scene": scene, "size": size, "renderer": renderer, "repeats": repeats,
            "build_s": build_s, "start_s": start_s, "render_s": render_s,
            "render_png_s": png_s, "get_s": get_s, "ratio": get_s / render_s}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="teapot")
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--renderer", choices=["tbuffer", "raytrace"], default="tbuffer")
    a = ap.parse_args(argv)
    res = measure(a.scene, a.size, a.repeats, a.renderer)
    n = f"{a.size}x{a.size}"
    print(f"compile/start-up (apart): in-process renderer {res['build_s']:.2f} s, "
          f"`tbuffer view` serving after {res['start_s']:.2f} s")
    print(f"in-process render ({a.renderer}, {a.scene} {n}): {res['render_s'] * 1000:.1f} ms "
          f"(with the PNG preview: {res['render_png_s'] * 1000:.1f} ms)")
    print(f"GET /frame round trip ({a.scene} {n}): {res['get_s'] * 1000:.1f} ms")
    print(f"ratio: {res['ratio']:.2f}x the in-process render (target <= 3x; medians of {a.repeats})")
    return res


if __name__ == "__main__":
    main()
