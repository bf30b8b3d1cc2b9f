"""`tbuffer bench`: the paper's Tables 1-3 side by side, speed goals and scaling sweeps.

Measurement model (bench/README.md explains every number):

- One `Renderer` per tile height; its kernel build time is reported apart ("compile").
- A case = one scene at one resolution and velocity, with or without shadows, on one renderer.
  The first `warmup` frames, and more until `warmup_min_seconds` have passed after the first
  of them (which builds and uploads the scene: 4 s at 1.31M triangles), are thrown away
  (geometry upload, PoCL's first launch of a new work-group size, and the slower frames
  that follow a new scene or another renderer's run on this VM: frames 5-8 after a switch
  of geometry measured 15% slower than frames 13-16, and at 1.31M triangles the first ten
  frames after the upload 1.3-2x the later ones); the `repeats` frames after them are
  the steady state, and every stage time is the median over those frames. The ray tracer
  and the Embree floor warm up the same way.
- Peak memory: the process's peak resident set (Linux VmHWM, reset before each case through
  /proc/self/clear_refs; elsewhere the lifetime peak from getrusage), which on PoCL includes
  the device buffers; `device_buffer_bytes` is what the renderer allocated on the device.

API: `run_bench(BenchConfig.quick()) -> dict` (the JSON document), `to_markdown(results)`,
`write_plots(results, folder)`, `check_goals(results)`.
"""
from __future__ import annotations

import datetime as _dt
import json
import math
import os
import platform
import statistics
import subprocess
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import click

from ..errors import TBufferError
from ..image import atomic_output
from .floor import warm_up

SCHEMA = "tbuffer-bench/1"
STAGES = ("scan", "tbuffer", "shading", "total")
RENDERERS = ("tbuffer", "raytrace")
GIB = 2**30
GOAL_SIZE = 512                      # the speed goals are stated at 512x512
GOAL_1M_SPHERES = 13                 # 13 icospheres of 81,920 triangles: 1,064,960 >= 1M
FLOOR_RATIO = 0.5                    # issue 12: T-Buffer frame <= 0.5x the bare Embree pass
TRACER_FLOOR_RATIO = 3.0             # issue 17: ray tracer frame <= 3x the bare Embree pass
RETIRED = ("reported, not judged: set against the first tracer; the reference tracer is now "
           "within 3x of Embree's bare pass (issue 17), so the floor goals judge the T-Buffer")
# Issue 13's moving-occluder scenes (built in, at their own 384x256): T-Buffer frame <= 0.5x
# the ray tracer's, and at most 0.5% of the covered pixels more than 5% off the tracer.
SHADOW_SCENES = ("shadow_box", "shadow_sphere")
SHADOW_SPEED_RATIO = 0.5
SHADOW_OFF_FRACTION = 0.005
FLOOR_BIG_TRIANGLES = 1_310_720      # sphere_grid_scene(6): the 1.31M floor goal case
FLOOR_BIG_SIZE = (1920, 1080)

# The rows of the paper's Tables 1-3: (table, scene, beta along x).
TABLES = [(1, "teapot", 0.0), (2, "teapot", 0.9), (3, "bars", 0.9)]

# The paper's own figures (Hsiung, Thibadeau & Wu 1990, on 1990 hardware), keyed by
# (table, renderer, shadows). Only the figures we know exactly are filled in; every other
# cell prints "n/a". The T-Buffer frame times are taken to be the rows without shadows.
PAPER_POLYGONS = {"teapot": 9121}
PAPER_SECONDS = {
    (1, "tbuffer", False): 12.4,
    (2, "tbuffer", False): 18.9,
}
# The paper states its T-Buffer ran 6-7x faster than its ray tracer in Tables 2-3; that is
# a range over the rows, not a per-row figure.
PAPER_SPEEDUP_TEXT = {2: "6-7x", 3: "6-7x"}
PAPER_SLOWDOWN_09 = 18.9 / 12.4      # 1.52: the paper's 0.9c / 0.0c T-Buffer frame time


# ----------------------------------------------------------------------------- configuration

@dataclass
class BenchConfig:
    """What to measure. `full()`, `quick()` and `tiny()` are the three presets."""
    mode: str = "full"
    size: int = 512                  # width = height of the table rows and goal cases
    repeats: int = 24                # steady-state frames per T-Buffer case
    warmup: int = 4                  # also wakes the VM's idle cores before timing
    warmup_min_seconds: float = 0.25 # ... and at least this long (every renderer, the floor)
    rt_repeats: int = 5              # frames per ray-tracer case
    rt_warmup: int = 1
    shadows: tuple = (False, True)
    # Sweeps (an empty list switches a sweep off).
    sphere_subdivisions: list = field(default_factory=lambda: [1, 2, 3, 4, 5, 6])
    resolutions: list = field(default_factory=lambda: [256, 512, 1024, 2048])
    betas: list = field(default_factory=lambda: [0.0, 0.3, 0.6, 0.8, 0.9, 0.95, 0.99])
    tile_heights: list = field(default_factory=lambda: [8, 16, 32])
    features: bool = True            # the cost of shadows, blur samples, translucency, Doppler
    shadow_scenes: bool = True       # issue 13's scenes against the ray tracer
    runtimes: bool = True            # the teapot frame on every other device whose probe passes
    sweep_repeats: int = 14
    # The ray tracer's sweep points are capped (it is slow at 1M triangles and 2048^2).
    rt_max_triangles: int = 2_000_000
    rt_max_pixels: int = 2048 * 2048
    goal_1m: bool = True             # the 1M-triangle 1920x1080 goal case
    goal_1m_size: tuple = (1920, 1080)
    # The Embree floor (tools/floor.py): a bare primary-visibility pass measured beside every
    # T-Buffer and ray-tracer row. floor_big_*: the 1.31M-triangle floor goal case
    # (sphere_grid_scene(6, 1920, 1080, 0.9); None: not run).
    floor: bool = True
    floor_repeats: int = 15
    floor_warmup: int = 2
    floor_big_subdivisions: int | None = 6
    floor_big_size: tuple = FLOOR_BIG_SIZE
    # Time guards (None: none). A case stops repeating after case_seconds of steady state
    # (at least one frame); the ray tracer's cases are skipped once rt_budget_seconds are spent.
    case_seconds: float | None = None
    rt_budget_seconds: float | None = None
    device: str | None = None
    threads: int | None = None       # ray tracer threads (None: every core)
    raytrace: bool = True            # measure the ray tracer where it is installed

    @classmethod
    def full(cls, **kw):
        return cls(**kw)

    @classmethod
    def quick(cls, **kw):
        base = dict(mode="quick", repeats=5, warmup=1, warmup_min_seconds=0.05, rt_repeats=2, rt_warmup=1,
                    sphere_subdivisions=[1, 2, 3, 4, 5], resolutions=[256, 512, 1024],
                    betas=[0.0, 0.5, 0.9, 0.99], tile_heights=[8, 16, 32], sweep_repeats=3,
                    rt_max_triangles=400_000, rt_max_pixels=512 * 512, case_seconds=8.0,
                    rt_budget_seconds=100.0, floor_repeats=5, floor_warmup=1,
                    floor_big_subdivisions=None)
        base.update(kw)
        return cls(**base)

    @classmethod
    def tiny(cls, **kw):
        """Seconds, for tests: 32x32 tables, one frame, two points per sweep, no 1M case; the
        floor goal case on a small stand-in (1,280 triangles at 64x36: measured, not judged)."""
        base = dict(mode="tiny", size=32, repeats=1, warmup=1, warmup_min_seconds=0.0, rt_repeats=1, rt_warmup=0,
                    sphere_subdivisions=[0, 1], resolutions=[32, 64], betas=[0.0, 0.9],
                    tile_heights=[8, 16], sweep_repeats=1, rt_max_triangles=10_000,
                    rt_max_pixels=64 * 64, goal_1m=False, case_seconds=2.0,
                    rt_budget_seconds=20.0, floor_repeats=2, floor_warmup=1,
                    floor_big_subdivisions=1, floor_big_size=(64, 36), runtimes=False)
        # (the shadow scenes then render at 48x32: measured, not judged)
        base.update(kw)
        return cls(**base)


# ----------------------------------------------------------------------------- memory

_CLEAR_REFS = Path("/proc/self/clear_refs")
_STATUS = Path("/proc/self/status")


def reset_peak_rss() -> bool:
    """Reset the kernel's peak-RSS counter of this process (Linux); False where impossible."""
    try:
        _CLEAR_REFS.write_text("5")
        return True
    except OSError:
        return False


def peak_rss_bytes() -> int:
    """Peak resident set of this process since the last reset (or since start)."""
    try:
        for line in _STATUS.read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) * 1024
    except OSError:
        pass
    import resource
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return int(peak if sys.platform == "darwin" else peak * 1024)


# ----------------------------------------------------------------------------- machine

def _git_commit() -> str:
    """The commit this tbuffer was installed from (tbuffer/_commit.txt, written by setup.py
    at build time); in a source checkout (tests, PYTHONPATH) the checkout's HEAD; else
    "unknown". Never the HEAD of some other repository the install happens to sit in."""
    from importlib import resources
    try:
        stamp = resources.files("tbuffer").joinpath("_commit.txt").read_text().strip()
        if stamp:
            return stamp
    except (OSError, FileNotFoundError):
        pass
    root = Path(__file__).resolve().parents[2]
    if not ((root / "pyproject.toml").is_file() and (root / ".git").exists()):
        return "unknown"
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root,
                             capture_output=True, text=True, timeout=5)
        return out.stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _version(dist: str) -> str | None:
    from importlib import metadata
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return None


def machine_info(renderer=None) -> dict:
    """The machine the numbers come from (recorded in every result file)."""
    import psutil
    info = {
        "cpu": _cpu_model(),
        "logical_cores": os.cpu_count(),
        "physical_cores": psutil.cpu_count(logical=False),
        "memory_bytes": psutil.virtual_memory().total,
        "os": platform.platform(),
        "python": platform.python_version(),
        "numpy": _version("numpy"), "pyopencl": _version("pyopencl"),
        "embreex": _version("embreex"), "tbuffer": _version("tbuffer"),
        "git_commit": _git_commit(),
        "load_average_start": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
    }
    if renderer is not None:
        d = renderer.device
        info.update(device=renderer.device_name, opencl_platform_version=d.platform.version.strip(),
                    device_compute_units=d.max_compute_units,
                    device_memory_bytes=d.global_mem_size)
    return info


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


def load_compare():
    """tbuffer.diff.compare, or None while the diff module is not installed."""
    try:
        from .diff import compare
    except ImportError:
        return None
    return compare


# ----------------------------------------------------------------------------- scenes

def table_scene(name: str, beta: float, size: int, shadows: bool):
    from ..scene import load_scene
    scene = load_scene(name, width=size, height=size, beta=(beta, 0.0, 0.0))
    scene.render.shadows = bool(shadows)
    return scene


def _lamp_in_camera_frame(scene):
    scene.render.shadows = True
    for light in scene.lights:
        light.frame = "camera"


def _issue13_box(scene):
    """Issue 13's scene instead of the teapot: a 2-unit box passing at 0.8c over a floor
    and a cylinder at rest, the lamp at rest with the floor (exact moving-occluder
    shadows), at the teapot's pixel count."""
    from ..scene import load_scene
    pixels = scene.camera.width * scene.camera.height
    w = max(int(round((pixels * 1.5) ** 0.5)), 3)
    return load_scene("shadow_box", width=w, height=max(int(round(w / 1.5)), 2))


def _blur(scene):
    scene.camera.shutter, scene.camera.samples = 0.05, 8


def _translucent(scene):
    for o in scene.objects:
        o.material.opacity = 0.5


def _doppler(scene):
    scene.render.doppler = scene.render.searchlight = True


def _spp(n: int):
    def set_spp(scene):
        scene.render.spp = n
    return set_spp


# Features measured against the plain teapot 0.9c frame: (label, change to the scene, or a
# function returning the scene to use instead).
FEATURES = [
    ("plain", lambda scene: None),
    ("shadows, light at rest with the teapot", lambda scene: setattr(scene.render, "shadows", True)),
    ("shadows, lamp in the camera frame (exact lists)", _lamp_in_camera_frame),
    ("shadows, issue 13 box at 0.8c, lamp with the floor", _issue13_box),
    ("motion blur, 8 imaging times", _blur),
    ("translucency, opacity 0.5", _translucent),
    ("Doppler + searchlight", _doppler),
    ("anti-aliasing, spp 4", _spp(4)),
    ("anti-aliasing, spp 16", _spp(16)),
]


def sphere_grid_scene(subdivisions: int, width: int = 512, height: int = 512, beta: float = 0.9,
                      n: int = 4, count: int | None = None):
    """The first `count` (default n*n) spheres of an n x n grid of icospheres, 20 x 4^s
    triangles each (n = 4: 1,280 at s=1 .. 1,310,720 at s=6; 13 spheres at s=6: 1,064,960),
    at rest in a frame passing at beta, lit like the teapot. Screen coverage does not change
    with s, so the cost grows with the triangle count alone."""
    from ..scene import parse_scene
    spacing = 1.5
    objects = [{"shape": "sphere", "frame": "grid", "radius": 0.6, "subdivisions": int(subdivisions),
                "center": [(i - (n - 1) / 2) * spacing, (j - (n - 1) / 2) * spacing, -12.0],
                "color": [0.8, 0.7, 0.6]}
               for j in range(n) for i in range(n)][:count or n * n]
    data = {"c": 1.0,
            "camera": {"position": [0.0, 0.0, 0.0], "look_at": [0.0, 0.0, -12.0],
                       "up": [0.0, 1.0, 0.0], "fov": 50.0, "width": int(width),
                       "height": int(height), "time": 12.0},
            "render": {"shading": "lambert", "ambient": 0.1},
            "frames": [{"name": "grid", "beta": [float(beta), 0.0, 0.0]}],
            "objects": objects,
            "lights": [{"frame": "grid", "position": [4.0, 12.0, 0.0],
                        "intensity": [200.0, 200.0, 200.0]}]}
    tri = len(objects) * 20 * 4 ** int(subdivisions)
    return parse_scene(data, source=f"bench sphere grid s={subdivisions}",
                       name=f"sphere_grid_{tri}")


def scene_beta(scene) -> float:
    """Speed (|beta|) of the first declared frame, 0 for a scene at rest."""
    if len(scene.frames) < 2:
        return 0.0
    return float(math.sqrt(sum(float(b) ** 2 for b in scene.frames[1].beta)))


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


def _with_other(timings: dict) -> dict:
    """The frame's stage times plus 'other': total minus the named stages (host-side checks,
    uploads of the per-frame setup, read-back), where the renderer names stages at all."""
    t = {k: float(v) for k, v in timings.items() if v is not None}
    named = [v for k, v in t.items() if k != "total"]
    if named and "total" in t:
        t["other"] = max(t["total"] - sum(named), 0.0)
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
            frames.append(_with_other(img.timings) if renderer_name == "tbuffer"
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
            from ..pipeline.devices import register_fallback
            register_fallback()
        self.main = self.tbuffer(16)
        self.rt, self.rt_reason = (load_raytracer(config.threads) if config.raytrace
                                   else (None, "ray tracer switched off (--no-raytrace)"))
        self.rt_spent = 0.0
        self.rt_device = f"{os.cpu_count()} CPU threads (Embree)" if config.threads is None \
            else f"{config.threads} CPU threads (Embree)"
        self.bar = Progress(self.count_cases(), progress, "bench", "case")

    def tbuffer(self, tile_height: int):
        if tile_height not in self.renderers:
            from ..pipeline.renderer import Renderer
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
        return n

    def step(self, what: str):
        self.bar.step(what)

    def close(self):
        self.bar.close()

    def run_tbuffer(self, scene, repeats=None, warmup=None, tile_height=16, step=True, **extra):
        r = self.tbuffer(tile_height)
        c = self.config
        case = measure_case(r.render, scene, "tbuffer", repeats or c.repeats,
                            c.warmup if warmup is None else warmup, device=r.device_name,
                            device_bytes_fn=lambda: r.buffers.total_bytes,
                            max_seconds=c.case_seconds, warmup_min_seconds=c.warmup_min_seconds,
                            tile_height=tile_height, **extra)
        if step:
            self.step(f"T-Buffer {scene.name}")
        return case

    def run_tbuffer_around(self, scene, repeats, between, **extra):
        """The T-Buffer's `repeats` frames half before and half after `between(before)`
        (the other renderers' frames), so that a ratio of the two sees the same spells of
        machine noise; returns (the merged case, what `between` returned)."""
        half = max(repeats // 2, 1)
        before = self.run_tbuffer(scene, repeats=repeats - half, **extra)
        middle = between(before)
        after = self.run_tbuffer(scene, repeats=half, step=False, **extra)
        return merge_cases(before, after), middle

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
            case = measure_case(self.rt.render, scene, "raytrace", repeats or c.rt_repeats,
                                c.rt_warmup, device=self.rt_device, counts=counts,
                                max_seconds=c.case_seconds,
                                warmup_min_seconds=c.warmup_min_seconds,
                                threads=c.threads or os.cpu_count(), **extra)
            self.rt_spent += time.perf_counter() - t0
        self.step(f"ray tracer {scene.name}")
        return case

    def run_floor(self, scene) -> dict:
        """The Embree floor of `scene` (tools/floor.py), measured now: call it right next to
        the T-Buffer case it stands beside, so that both see the same machine."""
        c = self.config
        if not c.floor:
            return {"status": "skipped", "note": "Embree floor switched off (--no-floor)",
                    "seconds": None}
        from .floor import measure_floor
        return measure_floor(scene, repeats=c.floor_repeats, warmup=c.floor_warmup,
                             threads=c.threads, max_seconds=c.case_seconds,
                             warmup_min_seconds=c.warmup_min_seconds)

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
    total = _total(case)
    case.update(floor=floor, floor_seconds=fs,
                floor_ratio=(total / fs) if (total and fs) else None)
    return case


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
    from ..scene import load_scene
    scene = load_scene(name, **({"width": 48, "height": 32} if config.mode == "tiny" else {}))
    tb, rt = b.run_tbuffer_around(
        scene, config.repeats, lambda before: b.run_raytrace(
            scene, _counts(before), repeats=max(config.rt_repeats, 3), shadow_scene=name),
        shadow_scene=name)
    t, r = _total(tb), _total(rt)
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
        cases = []
        for table, name, beta in TABLES:
            for shadows in config.shadows:
                scene = table_scene(name, beta, config.size, shadows)
                # the floor's and the ray tracer's frames between the T-Buffer's halves
                tb, (floor, rt) = b.run_tbuffer_around(
                    scene, config.repeats, lambda before: (
                        b.run_floor(scene), b.run_raytrace(scene, _counts(before), table=table)),
                    table=table)
                cases += [attach_floor(tb, floor), attach_floor(rt, floor)]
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
            scene = table_scene("teapot", 0.9, size, False)
            tb = b.run_tbuffer(scene, repeats=config.sweep_repeats, sweep="resolution")
            floor = b.run_floor(scene)
            sweeps["resolution"].append(attach_floor(tb, floor))
            sweeps["resolution"].append(attach_floor(b.run_raytrace(
                scene, _counts(tb), capped=b.rt_cap(_counts(tb), scene), sweep="resolution"),
                floor))
        for beta in config.betas:
            scene = table_scene("teapot", beta, config.size, False)
            tb = b.run_tbuffer(scene, repeats=config.sweep_repeats, sweep="beta")
            floor = b.run_floor(scene)
            sweeps["beta"].append(attach_floor(tb, floor))
            sweeps["beta"].append(attach_floor(b.run_raytrace(
                scene, _counts(tb), capped=b.rt_cap(_counts(tb), scene), sweep="beta"), floor))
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
    finally:
        b.close()
    machine["load_average_end"] = list(os.getloadavg()) if hasattr(os, "getloadavg") else None
    results = {
        "schema": SCHEMA, "created": created, "mode": config.mode,
        "command": " ".join(["tbuffer"] + sys.argv[1:]) if "tbuffer" in sys.argv[0] else None,
        "machine": machine, "compile": b.compile,
        "config": {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(config).items()},
        "raytracer": {"available": b.rt is not None, "note": b.rt_reason or None},
        "cases": cases, "sweeps": sweeps, "goal_cases": goal_cases,
        "shadow_cases": shadow_cases, "runtime_cases": runtime_cases, "wall_seconds": None,
    }
    results["goals"] = check_goals(results)
    results["wall_seconds"] = time.perf_counter() - t_start
    return results


def runtime_comparison(b: "_Bench") -> list[dict]:
    """The teapot at 0.9c on the bench's device and on every other OpenCL device whose probe
    passes (the pip fallback beside PoCL, say), each other device's frames between two halves
    of the main device's. One entry per other device: both cases and their ratio."""
    from ..pipeline import devices
    from ..pipeline.renderer import Renderer
    main = b.main.device
    scene = table_scene("teapot", 0.9, b.config.size, False)
    out = []
    for candidate in sorted(devices.candidates(), key=devices.Candidate.preference):
        if candidate.device == main or not devices.probe(candidate).ok:
            continue
        t0 = time.perf_counter()
        other = Renderer(device=candidate.index)
        build = time.perf_counter() - t0
        c = b.config
        main_case, other_case = b.run_tbuffer_around(scene, c.repeats, lambda before: measure_case(
            other.render, scene, "tbuffer", c.repeats, c.warmup, device=other.device_name,
            max_seconds=c.case_seconds, warmup_min_seconds=c.warmup_min_seconds),
            runtime="main")
        ratio = (_total(other_case) / _total(main_case)) if _total(other_case) and _total(main_case) else None
        out.append({"device": other.device_name, "main_device": b.main.device_name,
                    "build_seconds": build, "main": main_case, "other": other_case,
                    "other_over_main": ratio})
    return out


# ----------------------------------------------------------------------------- goals

def find_case(cases, **match):
    for c in cases:
        if all(c.get(k) == v for k, v in match.items()):
            return c
    return None


def _total(case):
    if case is None or case.get("status") != "ok":
        return None
    return (case.get("seconds") or {}).get("total")


def _goal(gid, text, measured, threshold, unit, op, note="", applies=True):
    if not applies:
        passed = None
    elif measured is None:
        passed = None
    else:
        passed = bool(measured <= threshold) if op == "<=" else bool(measured >= threshold)
    return {"id": gid, "goal": text, "measured": measured, "threshold": threshold, "unit": unit,
            "passed": passed, "note": note}


def check_goals(results: dict) -> list[dict]:
    """The speed goals of issue 6, each passed True/False, or None where not measured."""
    cases = results.get("cases", [])
    size = (results.get("config") or {}).get("size", 512)
    res = f"{size}x{size}"
    at512 = size == GOAL_SIZE
    off = "" if at512 else f"goal defined at {GOAL_SIZE}x{GOAL_SIZE}, measured at {res}: not judged"
    goals = []
    t09 = _total(find_case(cases, table=2, renderer="tbuffer", shadows=False))
    t00 = _total(find_case(cases, table=1, renderer="tbuffer", shadows=False))
    goals.append(_goal("frame_10ms", f"teapot 0.9c {res}, visibility + Lambert: frame <= 10 ms",
                       t09, 0.010, "s", "<=", off, at512))
    ratio = (t09 / t00) if (t09 and t00) else None
    goals.append(_goal("beta_ratio", "teapot frame at 0.9c <= 1.15x the 0.0c frame "
                                     f"(paper: {PAPER_SLOWDOWN_09:.2f}x)", ratio, 1.15, "x", "<=", off, at512))
    for shadows in (False, True):
        speedups = []
        for table, name, beta in TABLES:
            tb = _total(find_case(cases, table=table, renderer="tbuffer", shadows=shadows))
            rt = _total(find_case(cases, table=table, renderer="raytrace", shadows=shadows))
            if tb and rt:
                speedups.append((rt / tb, f"table {table} {name} {beta}c"))
        worst = min(speedups) if speedups else None
        rt_case = find_case(cases, renderer="raytrace", shadows=shadows)
        note = f"slowest pair: {worst[1]}" if worst else \
            (rt_case or {}).get("note", "ray tracer not measured")
        if not any(c.get("shadows") == shadows for c in cases):
            note = "not measured"
        goals.append(_goal(f"speedup_{'shadows' if shadows else 'noshadows'}",
                           f"T-Buffer >= 10x faster than the ray tracer (all cores), "
                           f"{'with' if shadows else 'without'} shadows, every table row "
                           "(paper: 6-7x)", worst[0] if worst else None, 10.0, "x", ">=",
                           f"{RETIRED}; {note}" if at512 else off, False))
    g1 = find_case(results.get("goal_cases", []), goal="1m_triangles")
    t1 = _total(g1)
    tri = (g1 or {}).get("triangles")
    size1 = f"{g1['width']}x{g1['height']}" if g1 else "1920x1080"
    note = f"{tri:,} triangles" if tri else ("not measured in this mode" if g1 is None else g1.get("note", ""))
    goals.append(_goal("1m_time", f"1M triangles at {size1}: frame < 1 s", t1, 1.0, "s", "<=", note))
    mem = (g1 or {}).get("peak_memory_bytes") if t1 is not None else None
    goals.append(_goal("1m_memory", f"1M triangles at {size1}: peak memory < 2 GiB "
                       "(process peak RSS, device buffers included on PoCL)",
                       mem, 2 * GIB, "bytes", "<=", note))
    rt09 = find_case(cases, table=2, renderer="raytrace", shadows=False)
    goals.append(_goal("tracer_floor", f"teapot 0.9c {res}: ray tracer frame <= "
                       f"{TRACER_FLOOR_RATIO:g}x the Embree floor",
                       (rt09 or {}).get("floor_ratio"), TRACER_FLOOR_RATIO, "x", "<=",
                       _floor_note(rt09) if at512 else off, at512))
    goals += floor_goals(results) + shadow_goals(results)
    return goals


def shadow_goals(results: dict) -> list[dict]:
    """Issue 13 on its two scenes at 384x256: the worst T-Buffer / ray tracer ratio and the
    worst fraction of pixels more than 5% off."""
    sc = results.get("shadow_cases") or []
    judged = bool(sc) and all((c["width"], c["height"]) == (384, 256) for c in sc)
    note = "not measured" if not sc else ("" if judged else "goal defined at 384x256: not judged")
    out = []
    for gid, key, threshold, text in (
            ("shadow_speed", "tbuffer_over_raytrace", SHADOW_SPEED_RATIO,
             f"exact shadows ({', '.join(SHADOW_SCENES)}): T-Buffer frame <= "
             f"{SHADOW_SPEED_RATIO:g}x the ray tracer's (worst scene)"),
            ("shadow_error", "off_fraction", SHADOW_OFF_FRACTION,
             f"exact shadows: at most {SHADOW_OFF_FRACTION:.1%} of the covered pixels more "
             "than 5% off the ray tracer (worst scene)")):
        values = [c.get(key) for c in sc]
        worst = max(values) if values and None not in values else None
        where = ""
        if worst is not None and judged:
            where = f"worst: {sc[values.index(worst)]['scene']}"
        out.append(_goal(gid, text, worst, threshold,
                         "fraction" if key == "off_fraction" else "x", "<=", note or where, judged))
    return out


def _floor_note(case) -> str:
    """Why a case has no floor ratio ('' when it has one)."""
    if case is None:
        return "not measured"
    if case.get("floor_ratio") is not None:
        return ""
    if case.get("status") != "ok":
        return case.get("note") or f"T-Buffer case {case.get('status')}"
    return (case.get("floor") or {}).get("note") or "Embree floor not measured"


def floor_goals(results: dict) -> list[dict]:
    """Issue 12: the T-Buffer frame at most FLOOR_RATIO x the bare Embree pass (the floor of
    any ray tracer on this machine): teapot 512x512 0.9c, 1.31M triangles at 1920x1080 0.9c,
    and every point of the triangle sweep."""
    cases = results.get("cases", [])
    size = (results.get("config") or {}).get("size", 512)
    at512 = size == GOAL_SIZE
    off = f"goal defined at {GOAL_SIZE}x{GOAL_SIZE}, measured at {size}x{size}: not judged"
    goals = []
    tb = find_case(cases, table=2, renderer="tbuffer", shadows=False)
    goals.append(_goal("floor_teapot", f"teapot 0.9c {size}x{size}: T-Buffer frame <= "
                       f"{FLOOR_RATIO:g}x the Embree floor", (tb or {}).get("floor_ratio"),
                       FLOOR_RATIO, "x", "<=", _floor_note(tb) if at512 else off, at512))
    gb = find_case(results.get("goal_cases", []), goal="floor_big")
    if gb is None:
        big_note, big_text, judged = "not measured in this mode", \
            f"{FLOOR_BIG_TRIANGLES:,} triangles {FLOOR_BIG_SIZE[0]}x{FLOOR_BIG_SIZE[1]}", False
    else:
        big_text = f"{gb.get('triangles') or 0:,} triangles {gb['width']}x{gb['height']}"
        judged = (gb.get("triangles") == FLOOR_BIG_TRIANGLES
                  and (gb["width"], gb["height"]) == tuple(FLOOR_BIG_SIZE))
        big_note = _floor_note(gb) if judged else (
            f"goal defined at {FLOOR_BIG_TRIANGLES:,} triangles {FLOOR_BIG_SIZE[0]}x"
            f"{FLOOR_BIG_SIZE[1]}: a small stand-in, not judged")
    goals.append(_goal("floor_1_31m", f"{big_text} 0.9c: T-Buffer frame <= {FLOOR_RATIO:g}x "
                       "the Embree floor", (gb or {}).get("floor_ratio"), FLOOR_RATIO, "x", "<=",
                       big_note, judged))
    pts = [c for c in (results.get("sweeps") or {}).get("triangles", [])
           if c.get("renderer") == "tbuffer"]
    rated = [c for c in pts if c.get("floor_ratio") is not None]
    worst = max(rated, key=lambda c: c["floor_ratio"]) if rated else None
    tris = [c.get("triangles") or 0 for c in pts]
    span = f"{min(tris):,}-{max(tris):,} triangles" if tris else "no sweep"
    if not pts:
        note = "triangle sweep not run"
    elif len(rated) < len(pts):
        note = f"{len(pts) - len(rated)} of {len(pts)} points without a floor ratio " \
               f"({_floor_note(next(c for c in pts if c.get('floor_ratio') is None))})"
    else:
        note = f"worst point: {worst['triangles']:,} triangles"
    if pts and not at512:
        note = off
    # Every point must have its ratio: a missing one leaves the goal unjudged, not passed.
    measured = worst["floor_ratio"] if (worst and len(rated) == len(pts)) else None
    goals.append(_goal("floor_sweep", f"triangle sweep ({span}, {size}x{size}, 0.9c): T-Buffer "
                       f"frame <= {FLOOR_RATIO:g}x the Embree floor at every point (worst point)",
                       measured, FLOOR_RATIO, "x", "<=", note, at512))
    return goals


# ----------------------------------------------------------------------------- tables

def _ms(v):
    return "n/a" if v is None else f"{v * 1000:.1f}"


def _sec(v):
    return "n/a" if v is None else f"{v:g}"


def _int(v):
    return "n/a" if v is None else f"{int(v):,}"


def _rate(v):
    if v is None:
        return "n/a"
    for unit, f in (("G", 1e9), ("M", 1e6), ("k", 1e3)):
        if v >= f:
            return f"{v / f:.2f} {unit}"
    return f"{v:.0f}"


def _ratio(v):
    return "n/a" if v is None else f"{v:.2f}x"


FLOOR_NOTE = ("Embree floor: a bare Embree primary-visibility pass over the same triangles at "
              "rest (one closest-hit primID query per pixel centre, every core, BVH built "
              "apart), measured in this run next to the row; the floor of any ray tracer on "
              "this machine. total / floor = the row's total / that floor (T-Buffer rows: "
              "goal <= 0.5x).")


def _mib(v):
    return "n/a" if v is None else f"{v / 2**20:,.0f}"


def _stage_keys(cases) -> list[str]:
    """The T-Buffer's stage columns (the ray tracer's own stages go in a text column)."""
    keys = ["scan", "tbuffer", "shading"]
    for c in cases:
        if c.get("renderer") != "tbuffer":
            continue
        for k in (c.get("seconds") or {}):
            if k not in keys and k not in ("total", "other"):
                keys.append(k)
    return keys + ["other", "total"]


def _own_stages(case) -> str:
    """A ray-tracer row's own stage times as text ('build 64 / trace 137'); '' otherwise."""
    if case.get("renderer") == "tbuffer" or case.get("status") != "ok":
        return ""
    parts = [f"{k} {v * 1000:.0f}" for k, v in (case.get("seconds") or {}).items()
             if v is not None and k not in STAGES]
    return " / ".join(parts)


@dataclass
class Table:
    title: str
    headers: list
    rows: list
    notes: list = field(default_factory=list)
    left: int = 2            # leading text columns (left-aligned); the rest are numbers


def result_tables(results: dict) -> list[Table]:
    """Tables 1-3 (ours beside the paper's), the goals, the sweeps: shared by Markdown and HTML."""
    cases = results.get("cases", [])
    tables = []
    stage_keys = _stage_keys(cases)
    for table, name, beta in TABLES:
        rows = []
        for c in [c for c in cases if c.get("table") == table]:
            tb = find_case(cases, table=table, renderer="tbuffer", shadows=c["shadows"])
            rt = find_case(cases, table=table, renderer="raytrace", shadows=c["shadows"])
            speed = None
            if c["renderer"] == "tbuffer" and _total(tb) and _total(rt):
                speed = f"{_total(rt) / _total(tb):.1f}x"
            status = "" if c.get("status") == "ok" else f" ({c.get('status')})"
            paper_s = PAPER_SECONDS.get((table, c["renderer"], c["shadows"]))
            paper_speed = PAPER_SPEEDUP_TEXT.get(table) if c["renderer"] == "tbuffer" else None
            rows.append([
                ("T-Buffer" if c["renderer"] == "tbuffer" else "ray tracer") + status,
                "on" if c["shadows"] else "off",
                _int(c.get("polygons")), _int(c.get("triangles")), f"{c['width']}x{c['height']}",
                *[_ms((c.get("seconds") or {}).get(k)) for k in stage_keys],
                _rate(c.get("polygons_per_second")), _mib(c.get("peak_memory_bytes")),
                speed or "n/a", _ms(c.get("floor_seconds")), _ratio(c.get("floor_ratio")),
                _own_stages(c),
                _int(PAPER_POLYGONS.get(name)), _sec(paper_s), paper_speed or "n/a"])
        notes = [f"Stage times in ms: medians over {results.get('config', {}).get('repeats', '?')} "
                 "steady-state T-Buffer frames (ray tracer: "
                 f"{results.get('config', {}).get('rt_repeats', '?')}); scan = setup + binning, "
                 "tbuffer = raster + compare/replace, other = total minus the named stages; "
                 "the ray tracer's own stages are listed apart.",
                 FLOOR_NOTE,
                 "Paper columns: Hsiung, Thibadeau & Wu (1990) on 1990 hardware, in seconds; "
                 "n/a = no exact figure known to us."]
        if table in PAPER_SPEEDUP_TEXT:
            notes.append("Paper speed-up: the paper's stated range for Tables 2-3, not a per-row figure.")
        rt_note = (results.get("raytracer") or {}).get("note")
        if rt_note:
            notes.append(f"Ray tracer: {rt_note}.")
        st_note = next((c["info"]["stage_timings_note"] for c in cases
                        if c.get("table") == table and "stage_timings_note" in (c.get("info") or {})),
                       None)
        if st_note:
            notes.append(f"Ray-tracer stages: {st_note}.")
        tables.append(Table(
            f"Table {table}: {name} at {beta:.1f}c",
            ["renderer", "shadows", "polygons", "triangles", "resolution",
             *[f"{k} ms" for k in stage_keys], "polygons/s", "peak RSS MiB",
             "speed-up vs ray tracer", "Embree floor ms", "total / floor",
             "ray-tracer stages ms", "paper polygons",
             "paper total s", "paper speed-up"],
            rows, notes))
    goals = results.get("goals") or []
    if goals:
        def fmt(g):
            v = g["measured"]
            if v is None:
                return "n/a"
            if g["unit"] == "s":
                return f"{v * 1000:.1f} ms"
            if g["unit"] == "bytes":
                return f"{v / 2**20:,.0f} MiB"
            return f"{v:.3f}x" if v < 10 else f"{v:.1f}x"
        def thr(g):
            return {"s": lambda v: f"{v * 1000:g} ms", "bytes": lambda v: f"{v / GIB:g} GiB"}.get(
                g["unit"], lambda v: f"{v:g}x")(g["threshold"])
        tables.append(Table("Speed goals", ["goal", "measured", "target", "result", "note"],
                            [[g["goal"], fmt(g), thr(g),
                              {True: "PASS", False: "FAIL", None: "not measured"}[g["passed"]],
                              g.get("note") or ""] for g in goals], left=1))
    sweeps = results.get("sweeps") or {}
    axis = {"triangles": ("triangles", lambda c: _int(c.get("triangles"))),
            "resolution": ("resolution", lambda c: f"{c['width']}x{c['height']}"),
            "beta": ("beta", lambda c: f"{c['beta']:g}c"),
            "tile_height": ("tile height", lambda c: str(c.get("tile_height"))),
            "features": ("feature (teapot 0.9c)", lambda c: c.get("feature"))}
    for name, pts in sweeps.items():
        if not pts:
            continue
        label, key = axis[name]
        keys = _stage_keys(pts)
        rows = []
        for c in pts:
            status = "" if c.get("status") == "ok" else f" ({c.get('status')})"
            rows.append([key(c), ("T-Buffer" if c["renderer"] == "tbuffer" else "ray tracer") + status,
                         *[_ms((c.get("seconds") or {}).get(k)) for k in keys],
                         _ms(c.get("floor_seconds")), _ratio(c.get("floor_ratio")),
                         _rate(c.get("triangles_per_second")), _mib(c.get("peak_memory_bytes")),
                         _mib(c.get("device_buffer_bytes"))])
        tables.append(Table(f"Sweep: {label}", [label, "renderer", *[f"{k} ms" for k in keys],
                                                 "Embree floor ms", "total / floor",
                                                 "triangles/s", "peak RSS MiB", "device MiB"], rows,
                            [FLOOR_NOTE]))
    sc = results.get("shadow_cases") or []
    if sc:
        rows = [[c["scene"], f"{c['width']}x{c['height']}", _ms(c["tbuffer_seconds"]),
                 _ms(c["raytrace_seconds"]), _ratio(c["tbuffer_over_raytrace"]),
                 "n/a" if c["off_fraction"] is None else f"{c['off_fraction']:.3%}"] for c in sc]
        tables.append(Table("Exact moving-occluder shadows (issue 13 scenes)",
                            ["scene", "size", "T-Buffer ms", "ray tracer ms",
                             "T-Buffer / ray tracer", "pixels > 5% off"], rows,
                            ["Both renderers in one run; pixels > 5% off: of the pixels covered "
                             "in either image, those whose RGB differs from the ray tracer's by "
                             "more than 5%."]))
    rc = results.get("runtime_cases")
    if rc is not None and results.get("config", {}).get("runtimes", True):
        main_name = (results.get("machine") or {}).get("device")
        rows = [[main_name, _ms(_total(rc[0]["main"])) if rc else "", "1.00x", "(the bench's)"]]
        rows += [[c["device"], _ms(_total(c["other"])), _ratio(c["other_over_main"]),
                  f"{c['build_seconds']:.1f} s"] for c in rc]
        notes = ["Teapot 0.9c, visibility + Lambert, median frame; each device's frames "
                 "between two halves of the bench device's, in one run. Devices whose probe "
                 "fails are not run ('tbuffer info' says why)."]
        if not rc:
            notes.append("No other OpenCL device on this machine passes the probe.")
        tables.append(Table("OpenCL runtimes on this machine", [
            "device", "teapot 0.9c ms", "/ bench device", "kernel build"], rows, notes, left=1))
    gc = [c for c in results.get("goal_cases", []) if c.get("floor") is not None]
    if gc:
        rows = [[c.get("goal"), f"{_int(c.get('triangles'))} triangles {c['width']}x{c['height']}",
                 _ms(_total(c)), _ms(c.get("floor_seconds")), _ratio(c.get("floor_ratio")),
                 _ms((c.get("floor") or {}).get("build_seconds"))] for c in gc]
        tables.append(Table("Goal cases against the Embree floor",
                            ["case", "scene", "T-Buffer total ms", "Embree floor ms",
                             "total / floor", "floor BVH build ms"], rows, [FLOOR_NOTE]))
    return tables


def machine_lines(results: dict, mode: str | None = None) -> list[str]:
    """The machine and run, one line each; `mode` replaces the bench preset's name (the
    paper says what its whole run was)."""
    m = results.get("machine") or {}
    la = m.get("load_average_start")
    lines = [f"CPU: {m.get('cpu')} ({m.get('logical_cores')} logical / "
             f"{m.get('physical_cores')} physical cores), "
             f"{(m.get('memory_bytes') or 0) / GIB:.1f} GiB RAM",
             f"OpenCL device: {m.get('device')} [{m.get('opencl_platform_version')}]",
             f"OS: {m.get('os')}; Python {m.get('python')}, numpy {m.get('numpy')}, "
             f"pyopencl {m.get('pyopencl')}, embreex {m.get('embreex')}",
             f"tbuffer {m.get('tbuffer')} at commit {m.get('git_commit')}; "
             f"{mode or 'mode ' + str(results.get('mode'))}; "
             f"{results.get('created')}"]
    if la:
        end = m.get("load_average_end") or []
        lines.append("Load average (1/5/15 min) at start: " + "/".join(f"{x:.2f}" for x in la)
                     + ("; at end: " + "/".join(f"{x:.2f}" for x in end) if end else "")
                     + " (a load above 0.5 on this machine means the timings are noisy)")
    comp = results.get("compile") or {}
    for k, v in comp.items():
        lines.append(f"Kernel build ({k}): {v['renderer_seconds'] * 1000:.0f} ms "
                     "(PoCL cache warm after the first run; reported apart from frame times)")
    return lines


def to_markdown(results: dict) -> str:
    out = ["# T-Buffer benchmark", ""]
    out += [f"- {line}" for line in machine_lines(results)] + [""]
    for t in result_tables(results):
        out += [f"## {t.title}", ""]
        out.append("| " + " | ".join(t.headers) + " |")
        out.append("|" + "|".join("---" if i < t.left else "---:"
                                  for i in range(len(t.headers))) + "|")
        for r in t.rows:
            out.append("| " + " | ".join(str(x).replace("|", "/") for x in r) + " |")
        out.append("")
        out += [f"*{n}*" for n in t.notes]
        if t.notes:
            out.append("")
    return "\n".join(out).rstrip() + "\n"


def goal_summary(results: dict) -> str:
    lines = []
    for g in results.get("goals", []):
        mark = {True: "PASS", False: "FAIL", None: "----"}[g["passed"]]
        v = g["measured"]
        if v is None:
            vs = "n/a"
        elif g["unit"] == "s":
            vs = f"{v * 1000:.1f} ms"
        elif g["unit"] == "bytes":
            vs = f"{v / 2**20:.0f} MiB"
        elif g["unit"] == "fraction":
            vs = f"{v:.3%}"
        else:
            vs = f"{v:.3f}x" if v < 10 else f"{v:.1f}x"
        lines.append(f"[{mark}] {g['goal']}: {vs}" + (f" ({g['note']})" if g.get("note") else ""))
    return "\n".join(lines)


def measured_ratios(results: dict) -> list[dict]:
    """The ratios this run measured, no pass/fail: per Tables 1-3 row (T-Buffer), its total
    against the ray tracer's and against the Embree floor; then the goal cases with a floor.
    Each entry: what, tbuffer_seconds, raytrace_seconds, floor_seconds, speedup_vs_raytrace
    (ray tracer / T-Buffer), tbuffer_over_floor, raytrace_over_floor (None where unmeasured)."""
    cases = results.get("cases", [])
    out = []
    for table, name, beta in TABLES:
        for shadows in (False, True):
            tb = find_case(cases, table=table, renderer="tbuffer", shadows=shadows)
            if tb is None:
                continue
            rt = find_case(cases, table=table, renderer="raytrace", shadows=shadows)
            t, r = _total(tb), _total(rt)
            out.append({"what": f"Table {table}: {name} {beta:.1f}c {tb['width']}x{tb['height']}, "
                                f"shadows {'on' if shadows else 'off'}",
                        "table": table, "scene": name, "beta": beta, "shadows": shadows,
                        "tbuffer_seconds": t, "raytrace_seconds": r,
                        "floor_seconds": tb.get("floor_seconds"),
                        "speedup_vs_raytrace": (r / t) if (r and t) else None,
                        "tbuffer_over_floor": tb.get("floor_ratio"),
                        "raytrace_over_floor": (rt or {}).get("floor_ratio")})
    for c in results.get("goal_cases", []):
        if c.get("floor") is None:
            continue
        out.append({"what": f"{_int(c.get('triangles'))} triangles {c['width']}x{c['height']} "
                            f"{c.get('beta', 0):.1f}c", "goal": c.get("goal"),
                    "tbuffer_seconds": _total(c), "raytrace_seconds": None,
                    "floor_seconds": c.get("floor_seconds"), "speedup_vs_raytrace": None,
                    "tbuffer_over_floor": c.get("floor_ratio"), "raytrace_over_floor": None})
    return out


def ratio_table(results: dict) -> Table:
    """measured_ratios as a table (no pass/fail column)."""
    rows = [[r["what"], _ms(r["tbuffer_seconds"]), _ms(r["raytrace_seconds"]),
             _ratio(r["speedup_vs_raytrace"]), _ms(r["floor_seconds"]),
             _ratio(r["tbuffer_over_floor"]), _ratio(r["raytrace_over_floor"])]
            for r in measured_ratios(results)]
    return Table("Measured ratios (this run)",
                 ["case", "T-Buffer ms", "ray tracer ms", "ray tracer / T-Buffer",
                  "Embree floor ms", "T-Buffer / floor", "ray tracer / floor"], rows,
                 [ratio_lines(results).splitlines()[0] + ".", FLOOR_NOTE], left=1)


def ratio_lines(results: dict, ratios: list[dict] | None = None) -> str:
    """The measured ratios as text, the devices named (what `tbuffer paper` prints)."""
    m = results.get("machine") or {}
    threads = (results.get("config") or {}).get("threads") or m.get("logical_cores")
    lines = [f"Measured in this run: T-Buffer on {m.get('device')}; ray tracer and Embree floor "
             f"on {threads} CPU threads of {m.get('cpu')} (timings depend on the machine and "
             "its load)"]
    for r in measured_ratios(results) if ratios is None else ratios:
        parts = [f"T-Buffer {_ms(r['tbuffer_seconds'])} ms"]
        if r.get("raytrace_seconds") is not None:
            parts.append(f"ray tracer {_ms(r['raytrace_seconds'])} ms "
                         f"(ray tracer / T-Buffer {_ratio(r['speedup_vs_raytrace'])})")
        elif "table" in r:
            parts.append("ray tracer n/a")
        parts.append(f"Embree floor {_ms(r['floor_seconds'])} ms "
                     f"(T-Buffer / floor {_ratio(r['tbuffer_over_floor'])})")
        lines.append(f"  {r['what']}: " + "; ".join(parts))
    return "\n".join(lines)


# ----------------------------------------------------------------------------- plots

def _xy(pts, renderer, xkey, stage="total"):
    xs, ys = [], []
    for c in pts:
        if c.get("renderer") != renderer or c.get("status") != "ok":
            continue
        y = (c.get("seconds") or {}).get(stage)
        if y is None:
            continue
        xs.append(xkey(c))
        ys.append(y * 1000)
    return xs, ys


def _floor_xy(pts, xkey):
    """The Embree floor beside each T-Buffer point of a sweep, in ms."""
    xs, ys = [], []
    for c in pts:
        if c.get("renderer") == "tbuffer" and c.get("floor_seconds"):
            xs.append(xkey(c))
            ys.append(c["floor_seconds"] * 1000)
    return xs, ys


def write_plots(results: dict, folder) -> list[Path]:
    """One PNG per sweep in `folder` (created if its parent exists); returns the paths."""
    import matplotlib
    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt
    folder = prepare_folder(folder, "--plots")
    sweeps = results.get("sweeps") or {}
    specs = {
        "triangles": ("triangles", lambda c: c["triangles"], True, True,
                      "Cost against triangle count (4x4 sphere grid, 0.9c)"),
        "resolution": ("pixels", lambda c: c["width"] * c["height"], True, True,
                       "Cost against resolution (teapot, 0.9c)"),
        "beta": ("beta (v/c)", lambda c: c["beta"], False, True, "Cost against velocity (teapot)"),
        "tile_height": ("tile height (pixels)", lambda c: c["tile_height"], True, True,
                        "T-Buffer cost against tile height (teapot, 0.9c)"),
    }
    written = []
    for name, pts in sweeps.items():
        if not pts or name not in specs:
            continue
        xlabel, xkey, logx, logy, title = specs[name]
        fig, ax = plt.subplots(figsize=(6.4, 4.4), dpi=110)
        any_line = False
        for renderer, style, label in (("tbuffer", "o-", "T-Buffer total"),
                                       ("raytrace", "s-", "ray tracer total")):
            xs, ys = _xy(pts, renderer, xkey)
            if xs:
                ax.plot(xs, ys, style, label=label, linewidth=2)
                any_line = True
        fx, fy = _floor_xy(pts, xkey)
        if fx:
            ax.plot(fx, fy, "k^-", label="Embree floor (bare primary pass)", linewidth=1.5)
            ax.plot(fx, [y * FLOOR_RATIO for y in fy], color="0.45", linewidth=1.2,
                    linestyle=(0, (6, 2, 1, 2, 1, 2)),
                    label=f"{FLOOR_RATIO:g}x Embree floor (T-Buffer goal)")
        for stage, style in (("scan", ":"), ("tbuffer", "--"), ("shading", "-.")):
            xs, ys = _xy(pts, "tbuffer", xkey, stage)
            if xs and any(y > 0 for y in ys):
                ax.plot(xs, ys, style, label=f"T-Buffer {stage}", linewidth=1, alpha=0.8)
        if not any_line:
            plt.close(fig)
            continue
        if logx:
            ax.set_xscale("log", base=2 if name == "tile_height" else 10)
        if logy:
            ax.set_yscale("log")
        ax.set_xlabel(xlabel)
        ax.set_ylabel("milliseconds per frame (median)")
        ax.set_title(title, fontsize=10)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
        fig.tight_layout()
        path = folder / f"{name}.png"
        with atomic_output(path) as tmp:
            fig.savefig(tmp, format="png")
        plt.close(fig)
        written.append(path)
    return written


# ----------------------------------------------------------------------------- output

def prepare_folder(folder, option: str) -> Path:
    """Create `folder` (its parent must exist); a clear TBufferError when it cannot be used."""
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise TBufferError(f"{option} {folder}: exists and is not a folder")
    if not folder.exists():
        parent = folder.parent if str(folder.parent) else Path(".")
        if not parent.is_dir():
            raise TBufferError(f"{option} {folder}: parent folder {parent} does not exist")
        try:
            folder.mkdir()
        except OSError as e:
            raise TBufferError(f"{option} {folder}: cannot create folder ({e.strerror})") from None
    if not os.access(folder, os.W_OK | os.X_OK):
        raise TBufferError(f"{option} {folder}: folder is not writable")
    return folder


def check_output_file(path, option: str) -> Path:
    path = Path(path)
    if path.is_dir():
        raise TBufferError(f"{option} {path}: is a folder, expected a file name")
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise TBufferError(f"{option} {path}: folder {parent} does not exist")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise TBufferError(f"{option} {path}: folder {parent} is not writable")
    return path


def _json_default(o):
    try:
        import numpy as np
        if isinstance(o, np.generic):
            return o.item()
        if isinstance(o, np.ndarray):
            return o.tolist()
    except ImportError:
        pass
    return str(o)


def write_text(path, text: str) -> Path:
    path = Path(path)
    with atomic_output(path) as tmp:
        tmp.write_text(text)
    return path


def write_json(path, data) -> Path:
    return write_text(path, json.dumps(data, indent=2, default=_json_default) + "\n")


# ----------------------------------------------------------------------------- CLI

@click.command("bench")
@click.option("--quick", is_flag=True, help="Fewer frames and smaller sweeps (under 3 minutes).")
@click.option("--json", "json_path", type=click.Path(path_type=Path), help="Write the results as JSON.")
@click.option("--markdown", type=click.Path(path_type=Path), help="Write the tables as Markdown.")
@click.option("--plots", type=click.Path(path_type=Path), help="Folder for the sweep plots (PNG).")
@click.option("--size", type=int, help="Width = height of the table rows (default 512).")
@click.option("--repeats", type=int, help="Steady-state frames per T-Buffer case.")
@click.option("--no-sweeps", is_flag=True, help="Only Tables 1-3 and the goals.")
@click.option("--no-raytrace", is_flag=True, help="Skip the ray tracer (rows say so).")
@click.option("--no-floor", is_flag=True, help="Skip the Embree floor column (and its goals).")
@click.option("--device", help="OpenCL device for the T-Buffer.")
@click.option("--threads", type=int, help="Ray-tracer and Embree-floor threads (default: every core).")
@click.option("--tiny", is_flag=True, hidden=True, help="Seconds-long run for tests.")
def command(quick, json_path, markdown, plots, size, repeats, no_sweeps, no_raytrace, no_floor,
            device, threads, tiny):
    """Tables 1-3 of the paper with both renderers, the speed goals and scaling sweeps."""
    if json_path:
        check_output_file(json_path, "--json")
    if markdown:
        check_output_file(markdown, "--markdown")
    if plots:
        plots = prepare_folder(plots, "--plots")
    if size is not None and size < 1:
        raise TBufferError(f"--size must be at least 1, got {size}")
    if repeats is not None and repeats < 1:
        raise TBufferError(f"--repeats must be at least 1, got {repeats}")
    kw = {"device": device, "threads": threads, "raytrace": not no_raytrace, "floor": not no_floor}
    if size:
        kw["size"] = size
    if repeats:
        kw["repeats"] = repeats
    if no_sweeps:
        kw.update(sphere_subdivisions=[], resolutions=[], betas=[], tile_heights=[], goal_1m=False,
                  features=False, floor_big_subdivisions=None)
    config = (BenchConfig.tiny if tiny else BenchConfig.quick if quick else BenchConfig.full)(**kw)
    results = run_bench(config, progress=True)
    if plots:
        results["plots"] = [str(p) for p in write_plots(results, plots)]
    if json_path:
        write_json(json_path, results)
    if markdown:
        write_text(markdown, to_markdown(results))
    click.echo(to_markdown(results) if not (json_path or markdown) else "", nl=False)
    click.echo(goal_summary(results), err=True)
    for c in results.get("runtime_cases") or []:
        click.echo(f"bench: {c['device']}: teapot 0.9c {_ms(_total(c['other']))} ms, "
                   f"{_ratio(c['other_over_main'])} the bench device's", err=True)
    click.echo(f"bench: T-Buffer on {results['machine'].get('device')}; "
               f"{len(results['cases'])} table rows in {results['wall_seconds']:.1f} s", err=True)
