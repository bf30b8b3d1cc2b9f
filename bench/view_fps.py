"""Frames per second that `tbuffer view` shows in headless Chromium while the camera orbits.

`tbuffer view SCENE --no-browser --port 0` in a subprocess; headless Chromium (selenium and
chromedriver, as tests/conftest.py starts it) opens the page and, once the first lossless
frame is shown, turns the camera about look_at a little on every animation frame (the page's
own orbit(), as a drag does) for --seconds. The rate is the distinct frames the page showed
in that time, from window.tbuffer.stats() (engine, fps, frames). --engine webgl opens
the page's in-browser mode (?engine=webgl: the page renders each frame itself with WebGL2;
headless Chromium's is SwiftShader, on the CPU) instead of the stream. For reference, the
same scene's in-process render time (one renderer, this process, before the server starts).
The goal: >= 30 fps at 512x512 for the teapot on the 2-core VM.

    python3 bench/view_fps.py [--engine stream|webgl] [--scene teapot] [--size 512] [--seconds 10]
"""
from __future__ import annotations

import argparse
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


def browser():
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
              "--use-angle=swiftshader", "--enable-unsafe-swiftshader"):    # WebGL2 on the CPU
        opts.add_argument(a)
    d = webdriver.Chrome(service=Service(driver), options=opts)
    d.set_window_size(1200, 900)
    return d


def wait_for(d, script: str, timeout: float = 120.0):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        value = d.execute_script(script)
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


def measure(scene: str = "teapot", size: int = 512, seconds: float = 10.0,
            engine: str = "stream") -> dict:
    from tbuffer.tools.view import launch
    render_s = in_process_render_s(scene, size)
    proc, url, _, _ = launch(scene, "--port", "0", "--width", size, "--height", size,
                             timeout=600)
    if url is None:
        proc.kill()
        raise SystemExit(f"tbuffer view did not start (exit {proc.wait()})")
    d = None
    try:
        d = browser()
        d.get(url + ("?engine=webgl" if engine == "webgl" else ""))
        wait_for(d, "const s = window.tbView.shown; return s && s.lossless")
        got = d.execute_script("return window.tbuffer.stats().engine")
        if got != engine:
            note = d.execute_script("return document.getElementById('engine-note').textContent")
            raise SystemExit(f"the page runs engine {got}, not {engine}: {note}")
        d.execute_script(ORBIT)
        time.sleep(1.0)                           # into the steady state
        first = d.execute_script("return window.tbuffer.stats()")
        t0 = time.monotonic()
        samples = []
        while time.monotonic() - t0 < seconds:
            time.sleep(0.5)
            samples.append(d.execute_script("return window.tbuffer.stats()")["fps"])
        last = d.execute_script("return window.tbuffer.stats()")
        elapsed = time.monotonic() - t0
        d.execute_script("window.__orbiting = false;")
    finally:
        if d is not None:
            d.quit()
        proc.send_signal(signal.SIGINT)
        proc.wait(30)
    fps = (last["frames"] - first["frames"]) / elapsed
    return {"scene": scene, "size": size, "seconds": elapsed, "engine": last["engine"],
            "fps": fps, "fps_samples_median": statistics.median(samples),
            "render_s": render_s}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="teapot")
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--engine", choices=("stream", "webgl"), default="stream",
                    help="stream: the server renders; webgl: the page renders (WebGL2)")
    a = ap.parse_args(argv)
    res = measure(a.scene, a.size, a.seconds, a.engine)
    print(f"{a.scene} {a.size}x{a.size}, orbiting for {res['seconds']:.1f} s in headless "
          f"Chromium, engine {res['engine']}")
    print(f"shown: {res['fps']:.1f} fps (the page's 1-s counter: median "
          f"{res['fps_samples_median']:.0f}; goal >= 30)")
    print(f"in-process render for reference: {res['render_s'] * 1000:.1f} ms "
          f"({1 / res['render_s']:.0f} fps)")
    return res


if __name__ == "__main__":
    main()
