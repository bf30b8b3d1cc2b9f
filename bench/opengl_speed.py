"""The OpenGL back end against the OpenCL T-Buffer (issue 28's speed goal: within 2x on the
same CPU): one scene (default the teapot at 0.9c, 512 x 512), each renderer reused, frames
interleaved (OpenCL, OpenGL, OpenCL, ...) so that both see the same load; medians of the
wall-clock frame times and of the process's CPU time (all threads: PoCL's and llvmpipe's
workers are threads of this process), the OpenGL back end's stages, and the load average
before and after (on a shared machine only ratios measured in one run mean anything).
Every frame is a new imaging time, as in a user's animation and in `tbuffer bench`: each
renderer prepares the scene once and renders render_frame(prepared, time), both at the same
times.

    python bench/opengl_speed.py [--scene teapot] [--beta 0.9,0,0] [--size 512] [--frames 21]
                                 [--parts]

The image pair of the last frame is checked for agreement (same triangle id on covered
pixels) so that a fast but wrong back end cannot pass. --parts then renders as many OpenGL
frames again, alone, with glFinish around each part of the frame (the setup pass and the
index list, the draw, the singles' merge, the resolve, the read-backs: GLRenderer's own
methods, timed from outside), and reports each part's CPU and wall medians: where
llvmpipe's time goes (the finishes cost a little, so the parts' sum exceeds a frame above),
and, on the compacted point path, the pixel centres under the points against the image's
covered pixels.
"""
from __future__ import annotations

import argparse
import functools
import itertools
import json
import os
import statistics
import time

import tbuffer


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="teapot")
    ap.add_argument("--beta", default="0.9,0,0")
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--frames", type=int, default=21)
    ap.add_argument("--parts", action="store_true",
                    help="then time the OpenGL frame's parts (glFinish around each)")
    ap.add_argument("--json", help="also write the numbers here")
    args = ap.parse_args(argv)
    beta = tuple(float(v) for v in args.beta.split(","))
    scene = tbuffer.load_scene(args.scene, width=args.size, height=args.size, beta=beta)
    cl, gl = tbuffer.Renderer(), tbuffer.GLRenderer()
    prepared = {r: r.scenes.prepare(scene) for r in (cl, gl)}
    times_of = animation_times(scene.camera.time)
    t = next(times_of)
    for r in (cl, gl):                  # warm-up: kernels, shaders, geometry uploads
        r.render_frame(prepared[r], t)
    load_before = os.getloadavg()
    times = {"opencl": [], "opengl": []}
    cpu = {"opencl": [], "opengl": []}
    stages: dict[str, list] = {}
    for _ in range(args.frames):
        t = next(times_of)
        for name, r in (("opencl", cl), ("opengl", gl)):
            t0, c0 = time.perf_counter(), time.process_time()
            img = r.render_frame(prepared[r], t)
            times[name].append(time.perf_counter() - t0)
            cpu[name].append(time.process_time() - c0)
            if name == "opengl":
                for k, v in img.timings.items():
                    stages.setdefault(k, []).append(v)
    load_after = os.getloadavg()
    t = next(times_of)
    a, b = cl.render_frame(prepared[cl], t), gl.render_frame(prepared[gl], t)
    covered = a.covered | b.covered
    agree = float((a.prim_id == b.prim_id)[covered].mean()) if covered.any() else 1.0
    med = {k: statistics.median(v) for k, v in times.items()}
    med_cpu = {k: statistics.median(v) for k, v in cpu.items()}
    out = {"scene": args.scene, "beta": beta, "size": args.size, "frames": args.frames,
           "opencl_device": cl.device_name, "opengl_device": gl.device_name,
           "opencl_ms": med["opencl"] * 1e3, "opengl_ms": med["opengl"] * 1e3,
           "ratio": med["opengl"] / med["opencl"], "id_agreement": agree,
           "opencl_cpu_ms": med_cpu["opencl"] * 1e3, "opengl_cpu_ms": med_cpu["opengl"] * 1e3,
           "cpu_ratio": med_cpu["opengl"] / med_cpu["opencl"],
           "opengl_stages_ms": {k: statistics.median(v) * 1e3 for k, v in stages.items()},
           "load_average": [load_before[0], load_after[0]]}
    print(f"{args.scene} {args.size}x{args.size} beta {args.beta}: OpenCL {out['opencl_ms']:.2f} ms "
          f"({cl.device_name}), OpenGL {out['opengl_ms']:.2f} ms ({gl.device_name}): "
          f"{out['ratio']:.2f}x (goal <= 2x); ids agree on {agree:.4%} of covered pixels")
    print(f"CPU time of the process (every thread; steadier on a loaded machine): OpenCL "
          f"{out['opencl_cpu_ms']:.2f} ms, OpenGL {out['opengl_cpu_ms']:.2f} ms: "
          f"{out['cpu_ratio']:.2f}x")
    print("OpenGL stages (median ms): " + ", ".join(f"{k} {v:.2f}" for k, v in
                                                    out["opengl_stages_ms"].items()))
    print(f"load average {out['load_average'][0]:.1f} -> {load_after[0]:.1f} (other jobs "
          f"share the cores: compare ratios measured in one run)")
    if args.parts:
        out["opengl_parts_ms"] = parts = frame_parts(gl, prepared[gl], times_of, args.frames)
        print(f"OpenGL frame parts (median ms, CPU / wall, glFinish around each; "
              f"{gl.last_points} {'quads' if gl.last_quads else 'points'} drawn, compacted path: "
              f"{gl.compacted}): " +
              ", ".join(f"{k} {v['cpu']:.2f} / {v['wall']:.2f}" for k, v in parts.items()))
        if gl.compacted:
            out["opengl_fragments"] = frags = drawn_centres(gl, b)
            held = ("the quads' tiles hold {squares} pixel centres before their clipping or scissoring"
                    if gl.last_quads else
                    "the points' squares hold {squares} pixel centres (their boxes {boxes})")
            print(held.format(**frags) + f", the image covers {frags['covered']} "
                  f"({frags['covered'] / args.size ** 2:.1%} of its pixels)")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)
    return out


def drawn_centres(gl, image) -> dict:
    """The pixel centres under the compacted path's points or quads in gl's last frame
    (a point a square of side max(box sides) + 0.5: glsl/tb_compact.glsl point_start; a
    quad its tile, before its clipping or scissoring: glsl/visibility_tiles.vert), under
    their boxes
    (tiles), and the image's covered pixels: the fragments drawn against the true
    coverage."""
    import numpy as np
    from tbuffer.opengl.renderer import ROW_VEC4S
    total = gl.last_points
    if not total:                               # (nothing drawn: no index list)
        return {"squares": 0, "boxes": 0, "covered": int(image.covered.sum())}
    rows = np.frombuffer(gl._buffers["setup_rows"].read(), np.float32).reshape(-1, ROW_VEC4S, 4)
    if gl.last_quads:                           # (draw slot, tile) pairs
        pairs = np.frombuffer(gl._buffers["tile_pairs"].read(size=total * 8),
                              np.uint32).reshape(-1, 2)
        box = rows[pairs[:, 0], 4].astype(np.int64)  # borders x_lo, y_lo, x_hi + 1, y_hi + 1
        wide = (box[:, 2:] - box[:, :2]).max(1) > gl.point_box
        # the grid from the box's first pixel, or (scissored tiles) from the image's tile
        # it lies in, every box tiled (tb_compact.glsl grid_tile)
        tiled = wide | gl.last_scissored
        origin = box[:, :2] // gl.point_tile * gl.point_tile if gl.last_scissored else box[:, :2]
        columns = -(-(box[:, 2] - origin[:, 0]) // gl.point_tile)
        lo = origin + gl.point_tile * np.stack([pairs[:, 1] % columns,
                                                pairs[:, 1] // columns], 1)
        tile = np.concatenate([np.maximum(lo, box[:, :2]),
                               np.minimum(lo + gl.point_tile, box[:, 2:])], 1)
        size = np.where(tiled[:, None], tile[:, 2:] - tile[:, :2], box[:, 2:] - box[:, :2])
        area = int(size.prod(1).sum())
        return {"squares": area, "boxes": area, "covered": int(image.covered.sum())}
    index = np.frombuffer(gl._buffers["point_index"].read(size=total * 4), np.uint32)
    box = rows[index, 4]                        # borders x_lo, y_lo, x_hi + 1, y_hi + 1
    size = (box[:, 2:] - box[:, :2]).astype(np.int64)
    return {"squares": int((size.max(1) ** 2).sum()), "boxes": int(size.prod(1).sum()),
            "covered": int(image.covered.sum())}


# GLRenderer's methods that make up a frame's parts; the draw is what _visibility spends
# beyond the setup pass and the merge it calls
PART_METHODS = {"_compacted_points": "setup pass + index list", "_merge_hits": "merge",
                "_resolve": "resolve", "_read_back": "read-backs", "_visibility": None}


def animation_times(t_camera: float):
    """The imaging times of the frames: each a new one, as the bench's animation frames."""
    from tbuffer.tools.bench.measure import ANIMATION_STEP
    return (t_camera + ANIMATION_STEP * k for k in itertools.count(1))


def frame_parts(gl, prepared, times_of, frames: int) -> dict:
    """Median CPU (process, every thread) and wall ms of each part of gl's frame over
    `frames` renders of the prepared scene at the next times of `times_of`, each part
    between two glFinish calls (instance wrappers of PART_METHODS, removed afterwards)."""
    spent: dict[str, list] = {}

    def timed(name, method):
        @functools.wraps(method)
        def run(*a, **k):
            gl.ctx.finish()
            t0, c0 = time.perf_counter(), time.process_time()
            result = method(*a, **k)
            gl.ctx.finish()
            spent[name][-1][0] += time.perf_counter() - t0
            spent[name][-1][1] += time.process_time() - c0
            return result
        return run

    for name in PART_METHODS:
        setattr(gl, name, timed(name, getattr(gl, name)))
    try:
        frame = []
        for _ in range(frames):
            for name in PART_METHODS:
                spent.setdefault(name, []).append([0.0, 0.0])
            t0, c0 = time.perf_counter(), time.process_time()
            gl.render_frame(prepared, next(times_of))
            frame.append((time.perf_counter() - t0, time.process_time() - c0))
    finally:
        for name in PART_METHODS:
            delattr(gl, name)
    per_frame = {label or "draw": [] for label in PART_METHODS.values()}
    per_frame["rest (host)"] = []
    for i, (wall, cpu) in enumerate(frame):
        got = {name: spent[name][i] for name in PART_METHODS}
        draw = [got["_visibility"][k] - got["_compacted_points"][k] - got["_merge_hits"][k]
                for k in (0, 1)]
        for name, label in PART_METHODS.items():
            per_frame[label or "draw"].append(draw if label is None else got[name])
        counted = [got["_visibility"][k] + got["_resolve"][k] + got["_read_back"][k]
                   for k in (0, 1)]
        per_frame["rest (host)"].append([wall - counted[0], cpu - counted[1]])
    return {label: {"wall": statistics.median(v[0] for v in values) * 1e3,
                    "cpu": statistics.median(v[1] for v in values) * 1e3}
            for label, values in per_frame.items()}


if __name__ == "__main__":
    main()
