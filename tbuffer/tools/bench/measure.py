"""Measuring: one case (warm-up, the animation frames, median stage times), the renderers of
a run, and run_bench, which measures every case, sweep and runtime comparison a config asks
for (the JSON document, bench/README.md)."""
from __future__ import annotations

import datetime as _dt
import math
import os
import statistics
import sys
import time
from dataclasses import asdict


from ...errors import TBufferError
from ..floor import warm_up
from .config import BenchConfig, GOAL_1M_SPHERES, SCHEMA, SHADOW_SCENES, STAGES, TABLES
from .goals import case_total, check_goals
from .machine import machine_info, peak_rss_bytes, reset_peak_rss
from .scenes import FEATURES, dense_scene, scene_beta, sphere_grid_scene, table_scene


# ----------------------------------------------------------------------------- renderers

def load_raytracer(threads=None):
    """(RayTracer instance or None, reason). The ray tracer is optional: rows say why it is missing."""
    try:
        import raytrace_ref
    except ImportError as e:
        return None, f"raytrace_ref not importable ({e})"
    cls = getattr(raytrace_ref, "RayTracer", None)
    if cls is None:
        return None, "raytrace_ref.RayTracer is not available in this build"
    try:
        return cls(threads=threads), ""
    except TBufferError as e:
        return None, f"ray tracer unavailable: {e}"


def load_opengl(threads: int):
    """(GLRenderer or None, reason): the T-Buffer's OpenGL back end (tbuffer/opengl), which
    needs moderngl and EGL; rows say why it is missing. llvmpipe's threads are set before
    Mesa loads (LP_NUM_THREADS, once a process: the llvmpipe anchor's `threads` too)."""
    os.environ.setdefault("LP_NUM_THREADS", str(threads))
    try:
        from ...opengl import GLRenderer
        return GLRenderer(), ""
    except ImportError as e:
        return None, f"the opengl backend is not importable ({e})"
    except TBufferError as e:
        return None, str(e)


def load_compare():
    """tbuffer.diff.compare, or None while the diff module is not installed."""
    try:
        from ..diff import compare
    except ImportError:
        return None
    return compare


# ----------------------------------------------------------------------------- measuring

def _median_timings(frames: list[dict]) -> dict:
    keys = []
    for t in frames:
        keys += [k for k in t if k not in keys]
    out = {k: None for k in STAGES}
    for k in keys:
        vals = [t[k] for t in frames if t.get(k) is not None]
        if vals:
            out[k] = float(statistics.median(vals))
    return out


def _with_host(timings: dict) -> dict:
    """The frame's stage times plus 'host': the wall time of the render() call minus the
    device's stage times (the renderer's marker events), i.e. the time the device spends in
    no named stage: host-side checks and setup, uploads, enqueueing and the read-back."""
    t = {k: float(v) for k, v in timings.items() if v is not None}
    named = [v for k, v in t.items() if k != "total"]
    if named and "total" in t:
        t["host"] = max(t["total"] - sum(named), 0.0)
    return t


def _base_case(scene, renderer_name, **extra) -> dict:
    cam = scene.camera
    return {"scene": scene.name, "beta": round(scene_beta(scene), 6),
            "shadows": bool(scene.render.shadows), "renderer": renderer_name,
            "triangles": None, "polygons": None, "width": cam.width, "height": cam.height,
            "seconds": {k: None for k in STAGES}, "polygons_per_second": None,
            "peak_memory_bytes": None, "device": None, "status": "ok", **extra}


# The imaging time advances by this much between timed frames (scene time units): a new
# camera event each frame, so that no per-event cache or upload is skipped, and images that
# differ from the first by a sliver of motion (0.9c * 1e-4 per frame).
ANIMATION_STEP = 1e-4


def animation(renderer, **prepare_kw):
    """measure_case's render_fn for a renderer with the prepared flow (the T-Buffer's, the
    tracer's): the scene prepared once, on the first frame (renderer.scenes.prepare), then
    every frame renderer.render_frame(prepared, imaging time), as a user's animation renders
    (tbuffer/prepared.py): measure_case changes only the camera's time between frames, so
    no frame needs the model's per-scene work again (geometry key, validation, tables)."""
    prepared = {}

    def frame(scene):
        p = prepared.get(id(scene))
        if p is None or p.scene is not scene:
            p = prepared[id(scene)] = renderer.scenes.prepare(scene, **prepare_kw)
        return renderer.render_frame(p, scene.camera.time)
    return frame


def measure_case(render_fn, scene, renderer_name: str, repeats: int, warmup: int,
                 device: str | None = None, device_bytes_fn=None, counts=None,
                 max_seconds: float | None = None, warmup_min_seconds: float = 0.0,
                 **extra) -> dict:
    """Render `scene` warmup + repeats times with `render_fn(scene) -> Image` (more warmup
    frames until warmup_min_seconds have passed after the first: floor.warm_up); median
    stages. With max_seconds, stop
    repeating once the steady-state frames took that long (>= 1 frame)."""
    case = _base_case(scene, renderer_name, **extra)
    reset_peak_rss()
    t_camera = scene.camera.time
    frame_index = iter(range(1, 1 << 30))

    def animation_frame():       # each frame a new imaging time, as in a user's animation
        scene.camera.time = t_camera + ANIMATION_STEP * next(frame_index)
        return render_fn(scene)
    try:
        done, first, img = warm_up(animation_frame, warmup, warmup_min_seconds)
        frames = []
        t1 = time.perf_counter()
        for _ in range(max(repeats, 1)):
            img = animation_frame()
            frames.append(_with_host(img.timings) if renderer_name == "tbuffer"
                          else {k: float(v) for k, v in img.timings.items() if v is not None})
            if max_seconds is not None and time.perf_counter() - t1 > max_seconds:
                break
    except TBufferError as e:
        case.update(status="error", note=str(e), peak_memory_bytes=peak_rss_bytes())
        return case
    finally:
        scene.camera.time = t_camera
    info = img.info
    case.update(
        triangles=info.get("triangles", (counts or {}).get("triangles")),
        polygons=info.get("polygons", (counts or {}).get("polygons")),
        warmup_frames=done, warmup_seconds=first if done else None,
        peak_memory_bytes=peak_rss_bytes(),
        device_buffer_bytes=device_bytes_fn() if device_bytes_fn else None,
        device=device or info.get("device"), frame_seconds=frames)
    _summarise(case)
    if scene.render.shadows and renderer_name == "tbuffer" and "shadows" not in case["seconds"]:
        case["note"] = ("no 'shadows' stage in the T-Buffer's timings: this build may ignore "
                        "shadows")
    if "rays_per_second" in info:
        case["rays_per_second"] = info["rays_per_second"]
    case["info"] = {k: v for k, v in info.items()
                    if isinstance(v, (bool, int, float, str)) and k not in ("scene",)}
    return case


def _summarise(case: dict) -> dict:
    """Medians, minima and rates of a case from its per-frame stage times."""
    frames = case["frame_seconds"]
    seconds = _median_timings(frames)
    total = seconds.get("total")
    tri, poly = case.get("triangles"), case.get("polygons")
    case.update(seconds=seconds, seconds_min={k: min(f[k] for f in frames) for k in frames[0]},
                frames=len(frames),
                polygons_per_second=(poly / total) if (poly and total) else None,
                triangles_per_second=(tri / total) if (tri and total) else None)
    return case


def merge_cases(first: dict, second: dict) -> dict:
    """One case from two measurements of the same scene (frames pooled, memory maxed)."""
    if first.get("status") != "ok" or second.get("status") != "ok":
        return first if first.get("status") != "ok" else second
    merged = dict(first, frame_seconds=first["frame_seconds"] + second["frame_seconds"],
                  peak_memory_bytes=max(first["peak_memory_bytes"], second["peak_memory_bytes"]))
    return _summarise(merged)


def unavailable_case(scene, renderer_name, reason, counts=None, **extra) -> dict:
    case = _base_case(scene, renderer_name, **extra)
    case.update(status="unavailable", note=reason)
    if counts:
        case.update(triangles=counts.get("triangles"), polygons=counts.get("polygons"))
    return case


class Progress:
    """A tqdm bar on stderr (or nothing): step(what) advances it by one."""

    def __init__(self, total: int, enabled: bool, desc: str, unit: str):
        self.bar = None
        if enabled:
            from tqdm import tqdm
            self.bar = tqdm(total=total, desc=desc, unit=unit, file=sys.stderr,
                            dynamic_ncols=True)

    def step(self, what: str):
        if self.bar is not None:
            self.bar.set_postfix_str(what, refresh=False)
            self.bar.update(1)

    def close(self):
        if self.bar is not None:
            self.bar.close()


class _Bench:
    """Holds the renderers of one run and the progress bar."""

    def __init__(self, config: BenchConfig, progress: bool):
        self.config = config
        self.renderers = {}
        self.compile = {}
        if config.runtimes:      # every OpenCL runtime, before the first context (runtime_comparison)
            from ...pipeline.devices import register_fallback
            register_fallback()
        self.main = self.tbuffer(16)
        self.rt, self.rt_reason = (load_raytracer(config.threads) if config.raytrace
                                   else (None, "ray tracer switched off (--no-raytrace)"))
        self.rt_spent = 0.0
        self._gl = None if config.opengl else (None, "the opengl backend switched off "
                                                     "(--no-opengl)")
        self.rt_device = f"{os.cpu_count()} CPU threads (Embree)" if config.threads is None \
            else f"{config.threads} CPU threads (Embree)"
        self.bar = Progress(self.count_cases(), progress, "bench", "case")

    def tbuffer(self, tile_height: int):
        if tile_height not in self.renderers:
            from ...pipeline.renderer import Renderer
            t0 = time.perf_counter()
            r = Renderer(device=self.config.device, tile_height=tile_height)
            self.compile[f"tile_height={tile_height}"] = {
                "renderer_seconds": r.build_seconds, "wall_seconds": time.perf_counter() - t0,
                "programs": dict(r.programs.build_seconds)}
            self.renderers[tile_height] = r
        return self.renderers[tile_height]

    def count_cases(self) -> int:
        c = self.config
        n = len(TABLES) * len(c.shadows) * 2
        n += 2 * (len(c.sphere_subdivisions) + len(c.resolutions) + len(c.betas))
        n += len(c.tile_heights) + (1 if c.goal_1m else 0) + (len(FEATURES) if c.features else 0)
        n += 1 if c.floor_big_subdivisions is not None else 0
        n += 1 if c.beta_pair_rounds else 0
        if c.anchors:
            n += len(c.anchor_scenes) + (1 if c.dense else 0)
        if c.scaling:
            n += len(c.scaling_triangles) + len(c.scaling_resolutions)
        return n

    def step(self, what: str):
        self.bar.step(what)

    def close(self):
        self.bar.close()

    def warm_up_run(self, scene) -> dict:
        """The run's warm-up, before its first case: the T-Buffer and the ray tracer (where
        available) each render `scene` as an animation for config.run_warmup_seconds after its
        first frame, untimed, the T-Buffer's frames half before and half after the tracer's,
        as in a table row. Returns the JSON's run_warmup: {'seconds', 'frames': {renderer:
        frames rendered}}, or {} when switched off (tiny)."""
        c = self.config
        if c.run_warmup_seconds <= 0:
            return {}
        half = c.run_warmup_seconds / 2
        r = self.tbuffer(16)

        def frames(render_fn, seconds):
            return measure_case(render_fn, scene, "warm-up", 1, 1,
                                warmup_min_seconds=seconds).get("warmup_frames") or 0
        done = {"tbuffer": frames(animation(r), half)}
        if self.rt is not None:
            done["raytrace"] = frames(animation(self.rt, doppler_tables=False),
                                      c.run_warmup_seconds)
        done["tbuffer"] += frames(animation(r), half)
        return {"seconds": c.run_warmup_seconds, "frames": done}

    def run_tbuffer(self, scene, repeats=None, warmup=None, tile_height=16, step=True, **extra):
        r = self.tbuffer(tile_height)
        c = self.config
        case = measure_case(animation(r), scene, "tbuffer", repeats or c.repeats,
                            c.warmup if warmup is None else warmup, device=r.device_name,
                            device_bytes_fn=lambda: r.buffers.total_bytes,
                            max_seconds=c.case_seconds, warmup_min_seconds=c.warmup_min_seconds,
                            tile_height=tile_height, **extra)
        if step:
            self.step(f"T-Buffer {scene.name}")
        return case

    def run_tbuffer_around(self, scene, repeats, between, step=True, **extra):
        """The T-Buffer's `repeats` frames half before and half after `between(before)`
        (the other renderers' frames), so that a ratio of the two sees the same spells of
        machine noise; returns (the merged case, what `between` returned)."""
        half = max(repeats // 2, 1)
        before = self.run_tbuffer(scene, repeats=repeats - half, step=step, **extra)
        middle = between(before)
        after = self.run_tbuffer(scene, repeats=half, step=False, **extra)
        return merge_cases(before, after), middle

    def run_tbuffer_alternating(self, scenes, rounds: int, label: str, **extra) -> list[dict]:
        """The T-Buffer's frames of `scenes` in turn, config.repeats // 2 of each a round, for
        `rounds` rounds: a ratio of two of the merged cases (one per scene) sees the same
        spells of machine noise, as the table rows, measured one after another with the
        other renderers between them, do not."""
        merged = [None] * len(scenes)
        for _ in range(rounds):
            for i, scene in enumerate(scenes):
                case = self.run_tbuffer(scene, repeats=max(self.config.repeats // 2, 1),
                                        step=False, **extra)
                merged[i] = case if merged[i] is None else merge_cases(merged[i], case)
        self.step(f"T-Buffer {label}")
        return merged

    def run_raytrace(self, scene, counts=None, repeats=None, capped=None, **extra):
        c = self.config
        if self.rt is None:
            case = unavailable_case(scene, "raytrace", self.rt_reason, counts, **extra)
        elif capped or (c.rt_budget_seconds is not None and self.rt_spent > c.rt_budget_seconds):
            reason = capped or (f"skipped in {c.mode} mode: the ray tracer's time budget of "
                                f"{c.rt_budget_seconds:g} s is spent")
            case = unavailable_case(scene, "raytrace", reason, counts, **extra)
            case["status"] = "skipped"
        else:
            t0 = time.perf_counter()
            case = measure_case(animation(self.rt, doppler_tables=False), scene, "raytrace",
                                repeats or c.rt_repeats,
                                c.rt_warmup, device=self.rt_device, counts=counts,
                                max_seconds=c.case_seconds,
                                warmup_min_seconds=c.warmup_min_seconds,
                                threads=c.threads or os.cpu_count(), **extra)
            self.rt_spent += time.perf_counter() - t0
        self.step(f"ray tracer {scene.name}")
        return case

    def run_opengl(self, scene, counts=None, **extra) -> dict:
        """The scene on the T-Buffer's OpenGL back end (the prepared flow, as the OpenCL
        T-Buffer's cases): status 'unavailable' with the reason where moderngl or EGL is
        missing, 'unsupported' where the back end lacks a feature the scene asks for."""
        if self._gl is None:
            self._gl = load_opengl(self.config.anchor_threads)
        gl, reason = self._gl
        if gl is None:
            return unavailable_case(scene, "opengl", reason, counts, **extra)
        from ...opengl.renderer import unsupported_features
        missing = unsupported_features(scene)
        if missing:
            case = unavailable_case(scene, "opengl", "the opengl backend does not support "
                                    + ", ".join(missing) + " yet", counts, **extra)
            case["status"] = "unsupported"
            return case
        c = self.config
        case = measure_case(animation(gl), scene, "opengl", c.repeats, c.warmup,
                            max_seconds=c.case_seconds, warmup_min_seconds=c.warmup_min_seconds,
                            **extra)
        case["threads"] = os.environ.get("LP_NUM_THREADS")
        return case

    def run_floor(self, scene) -> dict:
        """The Embree floor of `scene` (tools/floor.py), measured now: call it right next to
        the T-Buffer case it stands beside, so that both see the same machine."""
        c = self.config
        if not c.floor:
            return {"status": "skipped", "note": "Embree floor switched off (--no-floor)",
                    "seconds": None}
        from ..floor import measure_floor
        return measure_floor(scene, repeats=c.floor_repeats, warmup=c.floor_warmup,
                             threads=c.threads, max_seconds=c.case_seconds,
                             warmup_min_seconds=c.warmup_min_seconds)

    def anchor_kw(self, repeats=None) -> dict:
        c = self.config
        return dict(repeats=repeats or c.floor_repeats, warmup=c.floor_warmup,
                    threads=c.anchor_threads,
                    max_seconds=c.case_seconds, warmup_min_seconds=c.warmup_min_seconds)

    def run_anchors(self, scene, label: str) -> dict:
        """Issue 27's anchors of `scene`: the Embree floor, Embree's coherent packets and
        llvmpipe between the two halves of the T-Buffer's frames (anchor_record)."""
        from ..anchors import measure_llvmpipe, measure_packets

        def between(before):
            return (self.run_floor(scene), measure_packets(scene, **self.anchor_kw()),
                    measure_llvmpipe(scene, **self.anchor_kw()))
        tb, (floor, packets, gl) = self.run_tbuffer_around(scene, self.config.repeats, between,
                                                           step=False, anchor=label)
        self.step(f"anchors {label}")
        return anchor_record(label, attach_floor(tb, floor), packets, gl)

    def run_scaling_point(self, scene, axis: str) -> dict:
        """One point of a scaling sweep: the T-Buffer, then Embree's packets and llvmpipe."""
        from ..anchors import measure_llvmpipe, measure_packets
        n = self.config.scaling_repeats
        tb = self.run_tbuffer(scene, repeats=n, step=False, sweep=f"scaling_{axis}")
        out = anchor_record(axis, tb, measure_packets(scene, **self.anchor_kw(n)),
                            measure_llvmpipe(scene, **self.anchor_kw(n)))
        self.step(f"scaling {axis} {scene.name} {scene.camera.width}x{scene.camera.height}")
        return out

    def sweep_point(self, scene, sweep: str) -> list[dict]:
        """One point of a resolution or velocity sweep: the T-Buffer case, then the Embree
        floor and the ray tracer (capped by size), each with the floor beside it."""
        tb = self.run_tbuffer(scene, repeats=self.config.sweep_repeats, sweep=sweep)
        floor = self.run_floor(scene)
        rt = self.run_raytrace(scene, _counts(tb), capped=self.rt_cap(_counts(tb), scene),
                               sweep=sweep)
        return [attach_floor(tb, floor), attach_floor(rt, floor)]

    def rt_cap(self, counts, scene) -> str | None:
        c = self.config
        px = scene.camera.width * scene.camera.height
        if counts and (counts.get("triangles") or 0) > c.rt_max_triangles:
            return f"skipped in {c.mode} mode: more than {c.rt_max_triangles:,} triangles"
        if px > c.rt_max_pixels:
            return f"skipped in {c.mode} mode: more than {c.rt_max_pixels:,} pixels"
        return None


def attach_floor(case: dict, floor: dict) -> dict:
    """Put the Embree floor beside a T-Buffer or ray-tracer case: case['floor'] (the floor's
    own record, per-frame times included), case['floor_seconds'] (its median frame) and
    case['floor_ratio'] = the case's median total / the floor's median frame."""
    fs = floor.get("seconds") if floor.get("status") == "ok" else None
    total = case_total(case)
    case.update(floor=floor, floor_seconds=fs,
                floor_ratio=(total / fs) if (total and fs) else None)
    return case


def anchor_record(label: str, tbuffer: dict, packets: dict, llvmpipe: dict) -> dict:
    """One anchor case: the T-Buffer case (its Embree floor attached, where measured),
    Embree's packets and llvmpipe, and the T-Buffer's total over each."""
    t = case_total(tbuffer)

    def over(anchor):
        s = anchor.get("seconds") if anchor.get("status") == "ok" else None
        return (t / s) if (t and s) else None
    return {"case": label, "scene": tbuffer["scene"], "beta": tbuffer["beta"],
            "width": tbuffer["width"], "height": tbuffer["height"],
            "triangles": tbuffer.get("triangles") or packets.get("triangles"),
            "tbuffer": tbuffer, "packets": packets, "llvmpipe": llvmpipe,
            "tbuffer_seconds": t, "floor_seconds": tbuffer.get("floor_seconds"),
            "tbuffer_over_floor": tbuffer.get("floor_ratio"),
            "tbuffer_over_packets": over(packets), "tbuffer_over_llvmpipe": over(llvmpipe)}


def opengl_record(table: int, tbuffer: dict, opengl: dict) -> dict:
    """A Tables 1-3 row's OpenGL back end beside its OpenCL T-Buffer case (issue 28): both
    totals and opengl_over_opencl."""
    t, g = case_total(tbuffer), case_total(opengl)
    return {"table": table, "scene": tbuffer["scene"], "beta": tbuffer["beta"],
            "shadows": tbuffer["shadows"], "width": tbuffer["width"],
            "height": tbuffer["height"], "tbuffer": tbuffer, "opengl": opengl,
            "tbuffer_seconds": t, "opengl_seconds": g,
            "opengl_over_opencl": (g / t) if (t and g) else None}


def _counts(case) -> dict:
    return {"triangles": case.get("triangles"), "polygons": case.get("polygons")}


def shadow_disagreement(a, b) -> float:
    """Fraction of the pixels covered in either image whose RGB differs from b's by more
    than 5% (of b's largest channel, at least 1e-6): issue 13's error measure."""
    import numpy as np
    covered = (a.obj_id != 0xFFFFFFFF) | (b.obj_id != 0xFFFFFFFF)
    rel = np.abs(a.rgb - b.rgb).max(axis=2) / np.maximum(np.abs(b.rgb).max(axis=2), 1e-6)
    return float((rel[covered] > 0.05).mean()) if covered.any() else 0.0


def shadow_case(b: "_Bench", name: str, config: BenchConfig) -> dict:
    """Issue 13's scene `name` (at its own size; 48x32 in tiny mode): the T-Buffer and the
    ray tracer, their ratio and shadow_disagreement, in one run (the T-Buffer's frames half
    before and half after the tracer's, like the table rows)."""
    from ...scene import load_scene
    scene = load_scene(name, **({"width": 48, "height": 32} if config.mode == "tiny" else {}))
    tb, rt = b.run_tbuffer_around(
        scene, config.repeats, lambda before: b.run_raytrace(
            scene, _counts(before), repeats=max(config.rt_repeats, 3), shadow_scene=name),
        shadow_scene=name)
    t, r = case_total(tb), case_total(rt)
    off = None
    if b.rt is not None and rt.get("status") == "ok":
        off = shadow_disagreement(b.tbuffer(16).render(scene), b.rt.render(scene))
    return {"scene": name, "width": scene.camera.width, "height": scene.camera.height,
            "tbuffer": tb, "raytrace": rt, "tbuffer_seconds": t, "raytrace_seconds": r,
            "tbuffer_over_raytrace": (t / r) if (t and r) else None, "off_fraction": off}


def run_bench(config: BenchConfig | None = None, progress: bool = False) -> dict:
    """Measure everything `config` asks for; returns the JSON document (see bench/README.md)."""
    config = config or BenchConfig.full()
    created = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
    t_start = time.perf_counter()
    b = _Bench(config, progress)
    try:
        machine = machine_info(b.main)
        first = next(iter(TABLES))
        run_warmup = b.warm_up_run(table_scene(first[1], first[2], config.size, False))
        cases, opengl_cases = [], []
        for table, name, beta in TABLES:
            for shadows in config.shadows:
                scene = table_scene(name, beta, config.size, shadows)
                # the floor's, the ray tracer's and the OpenGL back end's frames between
                # the T-Buffer's halves
                tb, (floor, rt, gl) = b.run_tbuffer_around(
                    scene, config.repeats, lambda before: (
                        b.run_floor(scene), b.run_raytrace(scene, _counts(before), table=table),
                        b.run_opengl(scene, _counts(before), table=table)),
                    table=table)
                cases += [attach_floor(tb, floor), attach_floor(rt, floor)]
                opengl_cases.append(opengl_record(table, tb, gl))
        # the 0.9c / 0.0c goal's frames, the two velocities alternating
        beta_pair = (b.run_tbuffer_alternating(
            [table_scene("teapot", beta, config.size, False) for beta in (0.0, 0.9)],
            config.beta_pair_rounds, "teapot 0.0c / 0.9c", paired="beta")
            if config.beta_pair_rounds else [])
        sweeps = {"triangles": [], "resolution": [], "beta": [], "tile_height": [], "features": []}
        for s in config.sphere_subdivisions:
            scene = sphere_grid_scene(s, config.size, config.size)
            # the floor goal's sweep: as the tables, the others' frames between the halves
            tb, (floor, rt) = b.run_tbuffer_around(
                scene, config.sweep_repeats, lambda before: (
                    b.run_floor(scene),
                    b.run_raytrace(scene, _counts(before), repeats=config.rt_repeats,
                                   capped=b.rt_cap(_counts(before), scene), sweep="triangles")),
                sweep="triangles")
            sweeps["triangles"] += [attach_floor(tb, floor), attach_floor(rt, floor)]
        for size in config.resolutions:
            sweeps["resolution"] += b.sweep_point(table_scene("teapot", 0.9, size, False),
                                                  "resolution")
        for beta in config.betas:
            sweeps["beta"] += b.sweep_point(table_scene("teapot", beta, config.size, False),
                                            "beta")
        for th in config.tile_heights:
            scene = table_scene("teapot", 0.9, config.size, False)
            tb = b.run_tbuffer(scene, repeats=config.sweep_repeats, tile_height=th,
                               sweep="tile_height")
            sweeps["tile_height"].append(attach_floor(tb, b.run_floor(scene)))
        for label, change in FEATURES if config.features else []:
            scene = table_scene("teapot", 0.9, config.size, False)
            scene = change(scene) or scene
            tb = b.run_tbuffer(scene, repeats=config.sweep_repeats, sweep="features",
                               feature=label)
            sweeps["features"].append(attach_floor(tb, b.run_floor(scene)))
        shadow_cases = []
        for name in SHADOW_SCENES if config.shadow_scenes else []:
            shadow_cases.append(shadow_case(b, name, config))
        runtime_cases = runtime_comparison(b) if config.runtimes else []
        goal_cases = []
        if config.goal_1m:
            w, h = config.goal_1m_size
            scene = sphere_grid_scene(6, w, h, count=GOAL_1M_SPHERES)
            goal_cases.append(b.run_tbuffer(scene, repeats=max(3, min(config.sweep_repeats, 5)),
                                            goal="1m_triangles"))
        if config.floor_big_subdivisions is not None:
            w, h = config.floor_big_size
            scene = sphere_grid_scene(config.floor_big_subdivisions, w, h, 0.9)
            tb = b.run_tbuffer(scene, repeats=max(3, min(config.sweep_repeats, 5)),
                               goal="floor_big")
            goal_cases.append(attach_floor(tb, b.run_floor(scene)))
        anchor_cases = []
        if config.anchors:
            for name, beta in config.anchor_scenes:
                anchor_cases.append(b.run_anchors(table_scene(name, beta, config.size, False),
                                                  f"{name} {config.size}x{config.size} {beta:g}c"))
            if config.dense:
                w, h = config.dense_size
                scene = dense_scene(w, h, 0.9, subdivisions=config.dense_subdivisions)
                anchor_cases.append(b.run_anchors(scene, f"dense {w}x{h} 0.9c"))
        scaling = {"triangles": [], "resolution": []}
        if config.scaling:
            w, h = config.scaling_size
            for subdivisions, count in config.scaling_triangles:
                n = int(math.ceil(math.sqrt(count)))
                scene = sphere_grid_scene(subdivisions, w, h, 0.9, n=n, count=count)
                scaling["triangles"].append(b.run_scaling_point(scene, "triangles"))
            for w, h in config.scaling_resolutions:
                scene = dense_scene(w, h, 0.9, subdivisions=config.dense_subdivisions)
                scaling["resolution"].append(b.run_scaling_point(scene, "resolution"))
    finally:
        b.close()
    machine["load_average_end"] = list(os.getloadavg()) if hasattr(os, "getloadavg") else None
    results = {
        "schema": SCHEMA, "created": created, "mode": config.mode,
        "command": " ".join(["tbuffer"] + sys.argv[1:]) if "tbuffer" in sys.argv[0] else None,
        "machine": machine, "compile": b.compile, "run_warmup": run_warmup,
        "config": {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(config).items()},
        "raytracer": {"available": b.rt is not None, "note": b.rt_reason or None},
        "cases": cases, "sweeps": sweeps, "goal_cases": goal_cases,
        "shadow_cases": shadow_cases, "runtime_cases": runtime_cases,
        "anchor_cases": anchor_cases, "scaling": scaling, "opengl_cases": opengl_cases,
        "beta_pair": beta_pair,
        "wall_seconds": None,
    }
    results["goals"] = check_goals(results)
    results["wall_seconds"] = time.perf_counter() - t_start
    return results


def runtime_comparison(b: "_Bench") -> list[dict]:
    """The teapot at 0.9c on the bench's device and on every other OpenCL device whose probe
    passes (the pip fallback beside PoCL, say), each other device's frames between two halves
    of the main device's. One entry per other device: both cases and their ratio."""
    from ...pipeline import devices
    from ...pipeline.renderer import Renderer
    main = b.main.device
    scene = table_scene("teapot", 0.9, b.config.size, False)
    out = []
    for candidate in devices.select(None, devices.candidates())[0]:   # in order of preference
        if candidate.device == main or not devices.probe(candidate).ok:
            continue
        t0 = time.perf_counter()
        other = Renderer(device=candidate.index)
        build = time.perf_counter() - t0
        c = b.config
        main_case, other_case = b.run_tbuffer_around(scene, c.repeats, lambda before: measure_case(
            animation(other), scene, "tbuffer", c.repeats, c.warmup, device=other.device_name,
            max_seconds=c.case_seconds, warmup_min_seconds=c.warmup_min_seconds),
            runtime="main")
        t_main, t_other = case_total(main_case), case_total(other_case)
        ratio = t_other / t_main if t_main and t_other else None
        out.append({"device": other.device_name, "main_device": b.main.device_name,
                    "build_seconds": build, "main": main_case, "other": other_case,
                    "other_over_main": ratio})
    return out
