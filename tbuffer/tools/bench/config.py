"""The bench's constants (the paper's numbers, the goals' thresholds) and its configuration
(BenchConfig: the full, quick and tiny presets)."""
from __future__ import annotations

from dataclasses import dataclass, field




SCHEMA = "tbuffer-bench/1"
STAGES = ("scan", "tbuffer", "shading", "total")
RENDERERS = ("tbuffer", "raytrace")
GIB = 2**30
GOAL_SIZE = 512                      # the speed goals are stated at 512x512
GOAL_1M_SPHERES = 13                 # 13 icospheres of 81,920 triangles: 1,064,960 >= 1M
FLOOR_RATIO = 0.5                    # issue 12: T-Buffer frame <= 0.5x the bare Embree pass
TRACER_FLOOR_RATIO = 3.0             # issue 17: ray tracer frame <= 3x the bare Embree pass
PAPER_SPEEDUP = 6.0                  # issue 27: the paper's 6x over ray tracing, every table row
# Issue 13's moving-occluder scenes (built in, at their own 384x256): T-Buffer frame <= 0.5x
# the ray tracer's, and at most 0.5% of the covered pixels more than 5% off the tracer.
SHADOW_SCENES = ("shadow_box", "shadow_sphere")
SHADOW_SPEED_RATIO = 0.5
SHADOW_OFF_FRACTION = 0.005
FLOOR_BIG_TRIANGLES = 1_310_720      # sphere_grid_scene(6): the 1.31M floor goal case
FLOOR_BIG_SIZE = (1920, 1080)
ANCHOR_RATIO = 0.5                   # issue 27: T-Buffer <= 0.5x Embree packets and llvmpipe
DENSE_SIZE = (1920, 1080)            # issue 27's dense case: over 1M triangles at 1080p
DENSE_SUBDIVISIONS = 5               # scenes.dense_scene: 20 x 6 icospheres, 2,457,600 triangles
# Goal 6: (subdivisions, spheres of a sphere grid) from 1,280 to 10,485,760 triangles, and
# the resolutions from 256^2 to 4K.
SCALING_TRIANGLES = ((1, 16), (2, 16), (3, 16), (4, 16), (5, 16), (6, 16), (7, 16), (7, 32))
SCALING_RESOLUTIONS = ((256, 256), (512, 512), (1024, 1024), (1920, 1080), (2048, 2048),
                       (3840, 2160))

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
    # Before the run's first case the T-Buffer and the ray tracer each render Table 1's scene
    # this long, untimed: a process's first frames are slower on this VM (bench/README.md)
    run_warmup_seconds: float = 1.0
    rt_repeats: int = 5              # frames per ray-tracer case
    rt_warmup: int = 1
    shadows: tuple = (False, True)
    # The 0.9c / 0.0c goal: teapot frames at the two velocities alternating, repeats // 2 of
    # each a round (0: judged from the table rows instead)
    beta_pair_rounds: int = 6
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
    opengl: bool = True              # the OpenGL back end beside every Tables 1-3 row (issue 28)
    # Issue 27's anchors (tools/anchors): Embree's coherent packets and Mesa llvmpipe beside
    # the T-Buffer and the Embree floor, interleaved, on anchor_threads threads; the anchor
    # cases are the table scenes at 0.9c at `size`, then (with dense) the dense case.
    anchors: bool = True
    anchor_scenes: tuple = (("teapot", 0.9), ("bars", 0.9))
    anchor_threads: int = 2
    dense: bool = True
    dense_size: tuple = DENSE_SIZE
    dense_subdivisions: int = DENSE_SUBDIVISIONS
    # Goal 6's scaling sweeps (opt-in: `tbuffer bench --scaling`): frame time against the
    # triangle count (sphere grids at scaling_size) and against the resolution (the dense
    # case), the T-Buffer with both anchors at every point.
    scaling: bool = False
    scaling_size: tuple = DENSE_SIZE
    scaling_triangles: list = field(default_factory=lambda: list(SCALING_TRIANGLES))
    scaling_resolutions: list = field(default_factory=lambda: list(SCALING_RESOLUTIONS))
    scaling_repeats: int = 5         # frames per point and renderer (10M triangles: seconds each)

    @classmethod
    def full(cls, **kw):
        return cls(**kw)

    @classmethod
    def quick(cls, **kw):
        base = dict(mode="quick", repeats=10, warmup=1, warmup_min_seconds=0.05, rt_repeats=3, rt_warmup=1,
                    sphere_subdivisions=[1, 2, 3, 4, 5], resolutions=[256, 512, 1024],
                    betas=[0.0, 0.5, 0.9, 0.99], tile_heights=[8, 16, 32], sweep_repeats=3,
                    rt_max_triangles=400_000, rt_max_pixels=512 * 512, case_seconds=8.0,
                    rt_budget_seconds=100.0, floor_repeats=5, floor_warmup=1,
                    floor_big_subdivisions=None, dense=False,
                    scaling_triangles=[(1, 16), (3, 16), (5, 16), (6, 16)],
                    scaling_resolutions=[(256, 256), (512, 512), (1920, 1080)],
                    scaling_repeats=3)
        base.update(kw)
        return cls(**base)

    @classmethod
    def tiny(cls, **kw):
        """Seconds, for tests: 32x32 tables, one frame, two points per sweep, no 1M case; the
        floor goal case on a small stand-in (1,280 triangles at 64x36: measured, not judged)."""
        base = dict(mode="tiny", size=32, repeats=1, warmup=1, warmup_min_seconds=0.0,
                    run_warmup_seconds=0.0, rt_repeats=1, rt_warmup=0,
                    sphere_subdivisions=[0, 1], resolutions=[32, 64], betas=[0.0, 0.9],
                    tile_heights=[8, 16], sweep_repeats=1, rt_max_triangles=10_000,
                    rt_max_pixels=64 * 64, goal_1m=False, case_seconds=2.0,
                    rt_budget_seconds=20.0, floor_repeats=2, floor_warmup=1,
                    floor_big_subdivisions=1, floor_big_size=(64, 36), runtimes=False,
                    anchor_scenes=(("teapot", 0.9),), dense_size=(64, 36), dense_subdivisions=1,
                    scaling_size=(48, 32), scaling_triangles=[(0, 16), (1, 16)],
                    scaling_resolutions=[(32, 32), (64, 36)], scaling_repeats=1)
        # (the shadow scenes then render at 48x32: measured, not judged)
        base.update(kw)
        return cls(**base)
