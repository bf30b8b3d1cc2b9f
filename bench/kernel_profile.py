"""Where a T-Buffer frame's device time goes, kernel by kernel (issue 27's profile).

    python3 bench/kernel_profile.py [--scene dense|teapot] [--width W --height H] [--frames N]
                                    [--beta B] [--subdivisions S]

Renders the scene `--frames` times, each at a new imaging time through the prepared flow
(render_frame, as `tbuffer bench` does),
records every kernel launch's OpenCL profiling event (the queue profiles already; this script
wraps the renderer's kernel launches, launcher.Launcher.__call__, and changes no kernel), and prints the median device time
per kernel and frame beside the renderer's own stage table (scan, tbuffer, shading, host).
Device times of kernels that overlap would add up to more than the stage; on PoCL's in-order
queue they do not overlap.
"""
from __future__ import annotations

import argparse
import statistics
import sys
from collections import defaultdict


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="dense", help="dense (bench's dense case) or a built-in scene")
    ap.add_argument("--width", type=int, default=1920)
    ap.add_argument("--height", type=int, default=1080)
    ap.add_argument("--beta", type=float, default=0.9)
    ap.add_argument("--frames", type=int, default=5)
    ap.add_argument("--subdivisions", type=int, default=5, help="the dense case's spheres")
    args = ap.parse_args(argv)

    from tbuffer.errors import TBufferError
    from tbuffer.pipeline.renderer import Renderer
    from tbuffer.tools.bench.measure import ANIMATION_STEP
    from tbuffer.tools.bench.scenes import dense_scene, table_scene

    from tbuffer.pipeline.launcher import Launcher
    launches = []
    plain_call = Launcher.__call__

    def recording_call(self, *a, **kw):
        event = plain_call(self, *a, **kw)
        launches.append((self.function_name, event))
        return event
    Launcher.__call__ = recording_call
    try:
        scene = (dense_scene(args.width, args.height, args.beta, args.subdivisions)
                 if args.scene == "dense"
                 else table_scene(args.scene, args.beta, args.width, False))
        if args.scene != "dense":
            scene.camera.height = args.height
        r = Renderer()
        t0 = scene.camera.time
        r.render(scene)                                       # upload, first launches
        prepared = r.scenes.prepare(scene)                    # an animation's frames: once
        per_kernel, stages = defaultdict(list), defaultdict(list)
        for i in range(1, args.frames + 1):
            launches.clear()
            img = r.render_frame(prepared, t0 + ANIMATION_STEP * i)
            frame = defaultdict(float)
            for name, ev in launches:
                ev.wait()
                frame[name] += (ev.profile.end - ev.profile.start) * 1e-9
            for name, s in frame.items():
                per_kernel[name].append(s)
            named = 0.0
            for k, v in img.timings.items():
                stages[k].append(v)
                named += v if k != "total" else 0.0
            stages["host"].append(max(img.timings["total"] - named, 0.0))
    except TBufferError as e:
        print(f"kernel_profile: {e}", file=sys.stderr)
        return 1
    finally:
        Launcher.__call__ = plain_call
    total = statistics.median(stages["total"])
    print(f"{scene.name} {args.width}x{args.height} {args.beta:g}c, {img.info['triangles']:,} "
          f"triangles, {r.device_name}; medians of {args.frames} frames")
    print("stage      ms     share")
    for k in ("scan", "tbuffer", "shadows", "shading", "host", "total"):
        if k in stages:
            m = statistics.median(stages[k])
            print(f"{k:<9} {m * 1e3:7.2f}  {m / total:6.1%}")
    print("kernel                      ms     share")
    for name, vals in sorted(per_kernel.items(), key=lambda kv: -statistics.median(kv[1])):
        m = statistics.median(vals)
        print(f"{name:<26} {m * 1e3:7.2f}  {m / total:6.1%}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
