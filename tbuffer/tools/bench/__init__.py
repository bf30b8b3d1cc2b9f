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

One module per job: config (constants, BenchConfig), machine, scenes, measure (cases,
warm-up, animation frames, run_bench, the runtime comparison), goals, tables (result
tables, Markdown), plots, output (files), cli (the command).

API: `run_bench(BenchConfig.quick()) -> dict` (the JSON document), `to_markdown(results)`,
`write_plots(results, folder)`, `check_goals(results)`.
"""
from .config import (FLOOR_RATIO, GOAL_SIZE, RENDERERS, SCHEMA, STAGES, TABLES,
                     TRACER_FLOOR_RATIO, BenchConfig)
from .machine import _git_commit, machine_info, peak_rss_bytes, reset_peak_rss
from .scenes import FEATURES, scene_beta, sphere_grid_scene, table_scene
from .measure import (Progress, load_compare, load_raytracer, measure_case, merge_cases,
                      run_bench, runtime_comparison, unavailable_case)
from .goals import case_total, check_goals, find_case
from .tables import (Table, goal_summary, machine_lines, measured_ratios, ratio_lines,
                     ratio_table, result_tables, to_markdown)
from .plots import write_plots
from .output import _json_default, check_output_file, prepare_folder, write_json, write_text
from .cli import command
