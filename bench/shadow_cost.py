"""What moving-occluder shadows cost on a new user's scene: a cube passing at 0.8c behind a
sphere at rest on a floor, one lamp at rest with the floor, 512x384 (SCENE below).

One renderer. First its first frame without shadows (the main kernels' builds), then its
first frame with shadows (the shadow kernels' builds and the static cube map of the sphere
and floor: a user's first shadowed frame), then --frames imaging times of an animation, a
new time each frame, without and with shadows alternating frame by frame (load drifts hit
both alike). Medians, the stage times (Image.timings) of both, and the ratio: per imaging
time the frame with shadows over the one without it rendered just before, their median
(on the 2-core VM it varied 1.81-1.87x over four runs of 30 times, the medians' ratio
1.74-1.83x, which 20 times had let swing 1.68-2.41x). The goal: a frame with shadows at
most 2x the frame without.

    python3 bench/shadow_cost.py [--frames 30]
"""
from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

SCENE = """
description = "a cube passing at 0.8c behind a sphere at rest on a floor, one lamp at rest"
c = 1.0
[camera]
position = [0.0, 4.0, 10.0]
look_at = [0.0, 0.5, 0.0]
up = [0.0, 1.0, 0.0]
fov = 55.0
width = 512
height = 384
time = 14.0
[render]
shading = "lambert"
ambient = 0.1
shadows = true
[[frames]]
name = "cube"
beta = [0.8, 0.0, 0.0]
[[objects]]
shape = "plane"
center = [0.0, 0.0, 0.0]
size = [24.0, 16.0]
color = [0.8, 0.8, 0.8]
[[objects]]
shape = "sphere"
center = [0.0, 1.0, 0.0]
radius = 1.0
color = [0.3, 0.6, 0.8]
[[objects]]
shape = "box"
frame = "cube"
center = [-8.0, 1.0, -2.5]
size = [1.5, 1.5, 1.5]
color = [0.8, 0.4, 0.3]
[[lights]]
position = [2.0, 8.0, 3.0]
intensity = [80.0, 80.0, 80.0]
"""


def stages(img) -> dict:
    return {k: v for k, v in img.timings.items() if isinstance(v, float)}


def measure(frames: int = 30) -> dict:
    import tbuffer
    from tbuffer.pipeline.renderer import Renderer
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "moving_shadow.toml"
        path.write_text(SCENE)
        scene = tbuffer.load_scene(path)
    r = Renderer()
    off = scene.copy()
    off.render.shadows = False
    r.render(off)
    built = dict(r.programs.build_seconds)
    t = time.perf_counter()
    first = r.render(scene)
    first_s = time.perf_counter() - t
    first_builds = sum(v for k, v in r.programs.build_seconds.items() if k not in built)
    times = {False: [], True: []}
    stage_times = {False: [], True: []}
    for i in range(frames):
        for shadows in (False, True):
            sc = scene.copy()
            sc.camera.time = 10.0 + 8.0 * i / max(frames - 1, 1)
            sc.render.shadows = shadows
            t = time.perf_counter()
            img = r.render(sc)
            times[shadows].append(time.perf_counter() - t)
            stage_times[shadows].append(stages(img))
    med = {k: statistics.median(v) for k, v in times.items()}
    # per imaging time, the frame with shadows over the one without it, rendered just before
    # (a drift of the machine's speed over the run hits both alike)
    pairs = [w / wo for w, wo in zip(times[True], times[False])]

    def stage_medians(rows):
        return {k: statistics.median(row.get(k, 0.0) for row in rows) for k in rows[0]}
    return {"frames": frames, "device": r.device_name, "without_s": med[False],
            "with_s": med[True], "ratio": statistics.median(pairs),
            "ratio_of_medians": med[True] / med[False],
            "stages_without": stage_medians(stage_times[False]),
            "stages_with": stage_medians(stage_times[True]),
            "first_with_s": first_s, "first_stages": stages(first),
            "first_builds_s": first_builds, "exact": first.info.get("shadow_exact")}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=30)
    a = ap.parse_args(argv)
    res = measure(a.frames)
    ms = lambda d: ", ".join(f"{k} {v * 1000:.1f}" for k, v in d.items())   # noqa: E731
    print(f"cube at 0.8c past a sphere on a floor, one lamp, 512x384; {res['device']}")
    print(f"first frame with shadows: {res['first_with_s'] * 1000:.0f} ms (kernel builds "
          f"{res['first_builds_s'] * 1000:.0f} ms; stages: {ms(res['first_stages'])})")
    print(f"without shadows: {res['without_s'] * 1000:.1f} ms ({ms(res['stages_without'])})")
    print(f"with shadows:    {res['with_s'] * 1000:.1f} ms ({ms(res['stages_with'])})")
    print(f"ratio: {res['ratio']:.2f}x (goal <= 2x; the median over {a.frames} imaging times of "
          f"the frame with shadows over the one without, rendered just before it; the medians' "
          f"ratio {res['ratio_of_medians']:.2f}x)")
    return res


if __name__ == "__main__":
    main()
