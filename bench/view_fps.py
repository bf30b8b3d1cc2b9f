"""Frames per second that `tbuffer view` shows in headless Chromium while the camera orbits.

`tbuffer view SCENE --no-browser --port 0` in a subprocess; headless Chromium (selenium and
chromedriver, as tests/conftest.py starts it) opens the page and, once the first lossless
frame is shown, turns the camera about look_at a little on every animation frame (the page's
own orbit(), as a drag does): --warmup seconds into the steady state, then --seconds
measured (and on until a frame is shown, at most a minute). The rate is the distinct frames
the page showed in the measured seconds, from window.tbuffer.stats() (engine, fps, frames).
--engine webgl opens the page's in-browser mode (?engine=webgl: the page renders each frame
itself with WebGL2; headless Chromium's is SwiftShader, on the CPU) instead of the stream;
--engine stream,webgl measures both in turn on one server. For reference, the same scene's
in-process render time (one renderer, this process, once the server has stopped).
The goal: >= 30 fps at 512x512 for the teapot on the 2-core VM.

Chromium: for the stream, with its software compositor (--disable-gpu, as the tests' browser
and as headless Chromium runs on a machine without a GPU); --compositor swiftshader composites
with SwiftShader's GL on the CPU instead, which the webgl engine needs for WebGL2 (and costs
the stream 20-100 ms of CPU a frame in Chromium's GPU process). --encoding: the frames the
page asks for (?encoding=: rgba8, raw rows, its choice on loopback; jpeg, JPEG while moving
and PNG at rest, its choice elsewhere); several, comma-separated, are measured in turn,
--rounds times, on one server (an A/B in one run). Each run also gives the CPU time per
frame shown of the server and of each kind of Chromium process (psutil: what a frame costs
on a CPU-bound machine, less sensitive to other load than the rate), the server's own stage
times (render, and render + preview) from the frames' headers, and the load average.

    python3 bench/view_fps.py [--engine stream|webgl|stream,webgl] [--scene teapot] [--size 512]
                              [--seconds 10] [--warmup 1] [--encoding rgba8,jpeg] [--rounds 2]
                              [--compositor swiftshader] [--window 1200x900]
"""
from __future__ import annotations

import argparse
import os
import shutil
import signal
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

ORBIT = """
window.__orbiting = true;
(function step() {
  if (!window.__orbiting) return;
  orbit(0.01, 0);
  requestAnimationFrame(step);
})();
"""


COMPOSITOR_ARGS = {"software": ("--disable-gpu",),
                   "swiftshader": ("--use-angle=swiftshader", "--enable-unsafe-swiftshader")}


WINDOW = (1200, 900)        # the browser window (the page shows a 512 canvas at 768 px)


def browser(compositor: str = "swiftshader", window=WINDOW):
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service
    chromium = (shutil.which("chromium") or shutil.which("chromium-browser")
                or shutil.which("google-chrome"))
    driver = shutil.which("chromedriver")
    if chromium is None or driver is None:
        raise SystemExit("no headless browser: apt-get install chromium chromium-driver")
    opts = webdriver.ChromeOptions()
    opts.binary_location = chromium
    for a in ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage", "--hide-scrollbars",
              *COMPOSITOR_ARGS[compositor]):
        opts.add_argument(a)
    d = webdriver.Chrome(service=Service(driver), options=opts)
    d.set_window_size(*window)
    return d


def wait_for(d, script: str, *args, timeout: float = 120.0):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        value = d.execute_script(script, *args)
        if value:
            return value
        time.sleep(0.05)
    raise SystemExit(f"the page did not get there in {timeout:g} s: {script}")


def in_process_render_s(scene: str, size: int, repeats: int = 10) -> float:
    import tbuffer
    from tbuffer.pipeline.renderer import Renderer
    sc = tbuffer.load_scene(scene, width=size, height=size)
    r = Renderer()
    r.render(sc)
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        r.render(sc)
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def cpu_seconds(server_pid: int) -> dict:
    """CPU seconds so far of this process's children: the server, and Chromium's processes by
    kind (--type=renderer, gpu-process, ...; "browser" the main one)."""
    import psutil
    out: dict = {}
    for p in psutil.Process().children(recursive=True):
        try:
            kind = "server" if p.pid == server_pid else next(
                (a.split("=", 1)[1] for a in p.cmdline() if a.startswith("--type=")), "browser")
            t = p.cpu_times()
            out[kind] = out.get(kind, 0.0) + t.user + t.system
        except psutil.Error:          # (a process that ended meanwhile)
            pass
    return out


SHOWN = """const s = window.tbView.shown;
return [window.tbuffer.stats(), s && s.server_ms, s && s.timings && s.timings.tbuffer &&
        s.timings.tbuffer.total];"""


# The page shows its first lossless frame in the engine asked for, or says why it streams
# instead (its engine note: a scene the in-browser T-Buffer cannot render), whichever comes
# first: a refusal ends the run at once, without waiting for the stream's first frame.
SETTLED = """const s = window.tbView.shown, note = document.getElementById('engine-note').textContent;
return (s && s.lossless && window.tbuffer.stats().engine === arguments[0]) || note;"""


def one_run(url: str, server_pid: int, seconds: float, engine: str, encoding: str,
            compositor: str, warmup: float = 1.0, window=WINDOW) -> dict:
    """Open the page in a fresh Chromium, orbit for `seconds`, and measure."""
    query = "?engine=webgl" if engine == "webgl" else ("?encoding=" + encoding if encoding else "")
    d = browser(compositor, window)
    try:
        d.get(url + query)
        wait_for(d, SETTLED, engine)
        got = d.execute_script("return window.tbuffer.stats().engine")
        if got != engine:
            note = d.execute_script("return document.getElementById('engine-note').textContent")
            raise SystemExit(f"the page runs engine {got}, not {engine}: {note}")
        fmt = d.execute_script("return window.tbView.shown.format")
        d.execute_script(ORBIT)
        time.sleep(warmup)                        # into the steady state
        load = os.getloadavg()[0]
        first, cpu0 = d.execute_script("return window.tbuffer.stats()"), cpu_seconds(server_pid)
        t0 = time.monotonic()
        samples, server_ms, render_ms = [], [], []
        stats = first
        # `seconds`, and on until a frame is shown (a short run on a loaded machine: a rate
        # of one frame or more, not 0; at most a minute)
        while (time.monotonic() - t0 < seconds
               or (stats["frames"] == first["frames"] and time.monotonic() - t0 < 60)):
            time.sleep(0.5)
            stats, srv, ren = d.execute_script(SHOWN)
            samples.append(stats["fps"])
            server_ms += [srv] if srv is not None else []
            render_ms += [ren] if ren is not None else []
        last, cpu1 = d.execute_script("return window.tbuffer.stats()"), cpu_seconds(server_pid)
        elapsed = time.monotonic() - t0
        d.execute_script("window.__orbiting = false;")
    finally:
        d.quit()
    frames = max(last["frames"] - first["frames"], 1)
    med = lambda xs: statistics.median(xs) if xs else float("nan")
    return {"engine": last["engine"],
            "encoding": {"rgba8": "rgba8", "webgl": "webgl"}.get(fmt, "jpeg"),
            "seconds": elapsed, "fps": (last["frames"] - first["frames"]) / elapsed,
            "fps_samples_median": med(samples),
            "cpu_ms_per_frame": {k: (v - cpu0.get(k, 0.0)) * 1000 / frames
                                 for k, v in cpu1.items() if k not in ("zygote", "utility")},
            "server_ms": med(server_ms), "render_ms": med(render_ms),
            "load": (load, os.getloadavg()[0])}


def default_compositor(engine: str) -> str:
    return "software" if engine == "stream" else "swiftshader"


def measure(scene: str = "teapot", size: int = 512, seconds: float = 10.0,
            engine: str = "stream", encodings=("",), rounds: int = 1,
            compositor: str | None = None, warmup: float = 1.0, window=WINDOW) -> dict:
    """The first run's figures at the top level (fps, engine, ...), every run in "runs".
    `engine` may name both, comma-separated ("stream,webgl": an A/B on one server); the
    encodings are the stream's (the webgl engine renders in the page: one run a round)."""
    from tbuffer.tools.view import launch
    engines = engine.split(",")
    proc, url, _, _ = launch(scene, "--port", "0", "--width", size, "--height", size,
                             timeout=600)
    if url is None:
        proc.kill()
        raise SystemExit(f"tbuffer view did not start (exit {proc.wait()})")
    try:
        runs = [one_run(url, proc.pid, seconds, e, enc, compositor or default_compositor(e),
                        warmup, window) | {"compositor": compositor or default_compositor(e)}
                for _ in range(rounds) for e in engines
                for enc in (encodings if e == "stream" else ("",))]
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(30)
    render_s = in_process_render_s(scene, size)         # (no server running)
    return runs[0] | {"scene": scene, "size": size, "render_s": render_s, "runs": runs}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="teapot")
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--warmup", type=float, default=1.0,
                    help="seconds of orbiting before the measured ones (into the steady state)")
    ap.add_argument("--engine", default="stream",
                    help="stream: the server renders; webgl: the page renders (WebGL2); "
                         "stream,webgl: both in turn, on one server")
    ap.add_argument("--encoding", default="",
                    help="stream: rgba8, jpeg or both comma-separated (default: the page's choice)")
    ap.add_argument("--rounds", type=int, default=1, help="measure each encoding this many times")
    ap.add_argument("--compositor", choices=tuple(COMPOSITOR_ARGS),
                    help="Chromium's compositing (default: software for the stream, swiftshader "
                         "for webgl, which needs it)")
    ap.add_argument("--window", default="x".join(map(str, WINDOW)),
                    help="the browser window, WIDTHxHEIGHT (Chromium composites all of it on "
                         "the CPU every frame: a larger window costs its GPU process more)")
    a = ap.parse_args(argv)
    try:
        window = tuple(int(v) for v in a.window.lower().split("x"))
    except ValueError:
        window = ()
    if len(window) != 2 or min(window) < 100:
        ap.error(f"--window takes WIDTHxHEIGHT of at least 100x100, got {a.window!r}")
    encodings = a.encoding.split(",")
    if not set(encodings) <= {"", "rgba8", "jpeg"}:
        ap.error(f"--encoding takes rgba8 and jpeg, got {a.encoding!r}")
    engines = a.engine.split(",")
    if not engines or not set(engines) <= {"stream", "webgl"} or len(set(engines)) < len(engines):
        ap.error(f"--engine takes stream, webgl or both comma-separated, got {a.engine!r}")
    res = measure(a.scene, a.size, a.seconds, a.engine, encodings, max(a.rounds, 1), a.compositor,
                  max(a.warmup, 0.0), window)
    print(f"{a.scene} {a.size}x{a.size} in headless Chromium ({window[0]}x{window[1]} window), "
          f"engine {a.engine}; goal >= 30 fps")
    for r in res["runs"]:
        cpu = ", ".join(f"{k} {v:.1f}" for k, v in sorted(r["cpu_ms_per_frame"].items()))
        print(f"  {r['engine']} ({r['compositor']} compositing) {r['encoding']:6s} orbiting for {r['seconds']:.1f} s: shown {r['fps']:.1f} fps "
              f"(the page's 1-s counter: median {r['fps_samples_median']:.0f}); CPU ms per frame: "
              f"{cpu}; server: render {r['render_ms']:.1f} ms, render + preview "
              f"{r['server_ms']:.1f} ms; load average {r['load'][0]:.1f} -> {r['load'][1]:.1f}")
    print(f"in-process render for reference: {res['render_s'] * 1000:.1f} ms "
          f"({1 / res['render_s']:.0f} fps)")
    return res


if __name__ == "__main__":
    main()
