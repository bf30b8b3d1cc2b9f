"""The `tbuffer bench` command."""
from __future__ import annotations

from pathlib import Path

import click

from ...errors import TBufferError
from .config import BenchConfig
from .goals import case_total
from .measure import run_bench
from .output import check_output_file, prepare_folder, write_json, write_text
from .plots import write_plots
from .tables import _ms, _ratio, goal_summary, to_markdown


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
@click.option("--no-opengl", is_flag=True, help="Skip the OpenGL back end beside the Tables rows.")
@click.option("--device", help="OpenCL device for the T-Buffer.")
@click.option("--threads", type=int, help="Ray-tracer and Embree-floor threads (default: every core).")
@click.option("--anchors", "only_anchors", is_flag=True,
              help="Only issue 27's anchor cases: the T-Buffer beside Embree's coherent packets, "
                   "Mesa llvmpipe and the Embree floor, interleaved (teapot and bars at --size, "
                   "the dense 1080p case).")
@click.option("--scaling", "only_scaling", is_flag=True,
              help="Only goal 6's scaling sweeps: frame time against triangles (1k-10M at "
                   "1080p) and resolution (256^2-4K), with both anchors (with --anchors: both).")
@click.option("--no-anchors", is_flag=True, help="Skip the Embree-packet and llvmpipe anchors.")
@click.option("--no-dense", is_flag=True, help="Skip the dense 1080p anchor case.")
@click.option("--tiny", is_flag=True, hidden=True, help="Seconds-long run for tests.")
def command(quick, json_path, markdown, plots, size, repeats, no_sweeps, no_raytrace, no_floor,
            no_opengl, device, threads, only_anchors, only_scaling, no_anchors, no_dense, tiny):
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
    kw = {"device": device, "threads": threads, "raytrace": not no_raytrace, "floor": not no_floor,
          "opengl": not no_opengl}
    if size:
        kw["size"] = size
    if repeats:
        kw["repeats"] = repeats
    if no_anchors and only_anchors:
        raise TBufferError("--anchors and --no-anchors contradict each other")
    if no_anchors:
        kw["anchors"] = False
    if no_dense:
        kw["dense"] = False
    if no_sweeps or only_anchors or only_scaling:
        kw.update(sphere_subdivisions=[], resolutions=[], betas=[], tile_heights=[], goal_1m=False,
                  features=False, floor_big_subdivisions=None)
    if only_anchors or only_scaling:            # nothing but the parts asked for
        kw.update(shadows=(), shadow_scenes=False, runtimes=False, anchors=only_anchors,
                  scaling=only_scaling, beta_pair_rounds=0)
        if only_anchors and not no_dense:
            kw["dense"] = True                  # the dense case is the point, even in --quick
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
        click.echo(f"bench: {c['device']}: teapot 0.9c {_ms(case_total(c['other']))} ms, "
                   f"{_ratio(c['other_over_main'])} the bench device's", err=True)
    click.echo(f"bench: T-Buffer on {results['machine'].get('device')}; "
               f"{len(results['cases'])} table rows in {results['wall_seconds']:.1f} s", err=True)
