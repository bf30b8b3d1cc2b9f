"""`tbuffer paper --out DIR`: the paper's Figures 3-8, Tables 1-3 and the renderer diffs, and
a textured example of our own (fig9: textures, smooth normals, anti-aliasing at 0.9c).

For every figure the T-Buffer renders the hero image at `--size`; the ray tracer renders the
same scene at `--rt-size`, and a T-Buffer image at that size makes the pair that
`tbuffer.diff.compare` measures. Then the quick benchmark tables and sweep plots, and
DIR/index.html that shows it all. Layout of DIR (bench/README.md):

    index.html  paper.json  diffs.json
    figures/<fig>_tbuffer.{exr,png}  <fig>_raytrace.{exr,png}  <fig>_tbuffer_<n>.exr  <fig>_diff.png
    bench/results.json  bench/results.md  bench/plots/*.png
"""
from __future__ import annotations

import datetime as _dt
import math
import time
from dataclasses import dataclass
from pathlib import Path

import click
import numpy as np

from .bench import (BenchConfig, Progress, load_compare, load_raytracer, machine_lines,
                    measured_ratios, prepare_folder, ratio_lines, ratio_table, result_tables,
                    run_bench, to_markdown, write_json, write_plots, write_text)
from ..errors import TBufferError
from ..image import atomic_output, preview_rgb8, write_png


@dataclass
class Figure:
    id: str
    title: str
    scene: str
    beta: tuple | None = None      # --beta override (None: the scene's own velocity)
    blur: bool = False             # 0.05 shutter, 8 samples (bars_blur, or bars + shutter)
    tbuffer: bool = True           # hero image with the T-Buffer
    raytrace: bool = True          # hero image with the ray tracer (always made for the diff)
    caption: str = ""


FIGURES = [
    Figure("fig3", "Figure 3: bars at rest", "bars", beta=(0.0, 0.0, 0.0),
           caption="The 112-bar array at rest: the reference geometry."),
    Figure("fig4", "Figure 4: bars passing at 0.9c", "bars", beta=(0.9, 0.0, 0.0),
           caption="Light-travel time and aberration: the array looks rotated and stretched."),
    Figure("fig5", "Figure 5: bars at 0.9c, 0.05 shutter", "bars", beta=(0.9, 0.0, 0.0), blur=True,
           caption="Motion blur: imaging times spread over a 0.05 shutter, RGB averaged."),
    Figure("fig6", "Figure 6: bars towards the viewer at 0.99c", "bars_approach",
           caption="Coming straight at the camera: the array appears far away and spread out."),
    Figure("fig7", "Figures 7-8: teapot at 0.9c (T-Buffer / ray tracer)", "teapot",
           beta=(0.9, 0.0, 0.0),
           caption="The Newell teapot flying past at 0.9c with both renderers."),
    Figure("fig9", "Textured box and sphere at 0.9c (smooth normals, spp 4)", "textured",
           caption="Our own example, not the paper's: a checker-textured box and a "
                   "globe-textured smooth sphere passing at 0.9c over a checker floor at rest, "
                   "anti-aliased with 4 sub-pixel positions. The globe's red marker faces the "
                   "camera in the sphere's rest frame; aberration turns it aside (Terrell)."),
]
BLUR_SHUTTER, BLUR_SAMPLES = 0.05, 8
STEADY_TBUFFER, STEADY_RAYTRACE = 2, 1     # repeat renders timed after the first (warm-up) one


def steady_timings(render, scene, first, repeats: int) -> dict:
    """{"first": s, "steady": median s of `repeats` further renders, "repeats": n}: the first
    frame pays for kernel work-group builds, BVHs and caches; the steady state is what a
    frame costs after that."""
    times = [render(scene).timings["total"] for _ in range(repeats)]
    return {"first": first.timings["total"],
            "steady": float(np.median(times)) if times else first.timings["total"],
            "repeats": len(times)}


def view_command(fig: Figure) -> str:
    """The `tbuffer view` command that opens the figure's scene in the interactive viewer."""
    if fig.blur:
        return "tbuffer view bars_blur"
    beta = f" --beta {','.join(f'{b:g}' for b in fig.beta)}" if fig.beta is not None else ""
    return f"tbuffer view {fig.scene}{beta}"


def figure_scene(fig: Figure, size: int):
    from ..scene import builtin_names, load_scene
    name = fig.scene
    if fig.blur and "bars_blur" in builtin_names():
        scene = load_scene("bars_blur", width=size, height=size)
        return scene
    scene = load_scene(name, width=size, height=size, beta=fig.beta)
    if fig.blur:
        scene.camera.shutter = BLUR_SHUTTER
        scene.camera.samples = BLUR_SAMPLES
    return scene


def load_heatmap():
    """tbuffer.diff.write_heatmap(path, a, b, metric, title), or None without the diff module."""
    try:
        from .diff import write_heatmap
    except ImportError:
        return None
    return write_heatmap


DIFF_KEYS = ["prim_agreement", "obj_agreement", "t_max_abs", "t_p99_abs", "psnr", "ssim",
             "flip_mean"]


def _scalars(d) -> dict:
    """The JSON-friendly scalar entries of a diff result (arrays are left out)."""
    out = {}
    for k, v in (d or {}).items():
        if isinstance(v, (bool, int, str)) or v is None:
            out[k] = v
        elif isinstance(v, float) or isinstance(v, np.floating):
            out[k] = float(v) if math.isfinite(float(v)) else str(float(v))
        elif isinstance(v, np.integer):
            out[k] = int(v)
        elif isinstance(v, dict):
            out[k] = _scalars(v)
    return out


def diff_png(path: Path, a, b) -> Path:
    """Absolute luminance difference (x4, clipped) with coverage mismatches in red."""
    w = np.array([0.2126, 0.7152, 0.0722], np.float32)
    la = np.nan_to_num(a.rgb @ w)
    lb = np.nan_to_num(b.rgb @ w)
    d = np.clip(np.abs(la - lb) * 4.0, 0.0, 1.0)
    rgb = np.stack([d, d, d], axis=-1)
    mismatch = a.covered != b.covered
    rgb[mismatch] = (1.0, 0.0, 0.0)
    write_png(path, preview_rgb8(rgb))
    return path


def render_figures(out: Path, size: int, rt_size: int, device=None, threads=None,
                   raytrace: bool = True, progress: bool = True) -> tuple[list, dict]:
    from ..pipeline.renderer import Renderer
    figdir = prepare_folder(out / "figures", "--out")
    renderer = Renderer(device=device)
    rt, rt_reason = load_raytracer(threads) if raytrace else (None, "switched off (--no-raytrace)")
    compare = load_compare()
    steps = len(FIGURES) * (1 + (3 if rt is not None else 0))
    bar = Progress(steps, progress, "figures", "image")
    figures = []
    try:
        for fig in FIGURES:
            entry = {"id": fig.id, "title": fig.title, "caption": fig.caption, "scene": fig.scene,
                     "view": view_command(fig),
                     "files": {}, "timings": {}, "diff": None, "notes": []}
            scene = figure_scene(fig, size)
            entry["scene"] = scene.name
            entry["size"] = [scene.camera.width, scene.camera.height]
            if fig.blur:
                entry["shutter"] = [scene.camera.shutter, scene.camera.samples]
                entry["caption"] += (f" Shutter {scene.camera.shutter:g}, "
                                     f"{scene.camera.samples} samples ({scene.name}).")
            img = renderer.render(scene)
            entry["info"] = {k: v for k, v in img.info.items() if k != "imaging_times"}
            entry["timings"]["tbuffer"] = dict(img.timings)
            entry["frame_seconds"] = {"tbuffer": steady_timings(renderer.render, scene, img,
                                                                STEADY_TBUFFER)}
            for ext in ("exr", "png"):
                p = img.save(figdir / f"{fig.id}_tbuffer.{ext}")
                entry["files"][f"tbuffer_{ext}"] = str(p.relative_to(out))
            bar.step(f"{fig.id} T-Buffer")
            if rt is None:
                entry["notes"].append(f"ray tracer not available: {rt_reason}")
                figures.append(entry)
                continue
            rscene = figure_scene(fig, rt_size)
            try:
                ref = rt.render(rscene)
            except TBufferError as e:
                entry["notes"].append(f"ray tracer failed: {e}")
                figures.append(entry)
                bar.step(f"{fig.id} ray tracer")
                continue
            entry["timings"]["raytrace"] = dict(ref.timings)
            entry["frame_seconds"]["raytrace"] = steady_timings(rt.render, rscene, ref,
                                                                STEADY_RAYTRACE)
            entry["rt_size"] = [rscene.camera.width, rscene.camera.height]
            for ext in ("exr", "png"):
                p = ref.save(figdir / f"{fig.id}_raytrace.{ext}")
                entry["files"][f"raytrace_{ext}"] = str(p.relative_to(out))
            bar.step(f"{fig.id} ray tracer")
            pair = img if rt_size == size else renderer.render(rscene)
            if pair is not img:
                p = pair.save(figdir / f"{fig.id}_tbuffer_{rt_size}.exr")
                entry["files"]["tbuffer_pair_exr"] = str(p.relative_to(out))
            bar.step(f"{fig.id} pair")
            heatmap = load_heatmap() if compare is not None else None
            if heatmap is not None:
                p = heatmap(figdir / f"{fig.id}_diff.png", ref, pair, "flip",
                            f"{fig.id}: FLIP, ray tracer (reference) vs T-Buffer; black: no error")
                entry["diff_image"] = "FLIP error of the T-Buffer against the ray tracer"
            else:
                p = diff_png(figdir / f"{fig.id}_diff.png", pair, ref)
                entry["diff_image"] = "|luminance difference| x4; red: covered by one renderer only"
            entry["files"]["diff_png"] = str(p.relative_to(out))
            if compare is None:
                entry["notes"].append("tbuffer.diff is not installed yet: no diff metrics")
            else:
                # The ray tracer is the reference (FLIP's first image).
                entry["diff"] = _scalars(compare(ref, pair))
            bar.step(f"{fig.id} diff")
            figures.append(entry)
    finally:
        bar.close()
    meta = {"device": renderer.device_name, "kernel_build_seconds": renderer.build_seconds,
            "raytracer": {"available": rt is not None, "note": rt_reason or None},
            "diff_available": compare is not None}
    return figures, meta


# ----------------------------------------------------------------------------- HTML

_TEMPLATE = """<!doctype html>
<html lang="en"><head><meta charset="utf-8">
<title>T-Buffer: the paper's figures and tables</title>
<style>
/* Readable from 800 px to 1920 px: images scale down, wide tables scroll in their wrapper. */
*, *::before, *::after { box-sizing: border-box; }
body { font-family: system-ui, sans-serif; margin: 2em auto; max-width: 1300px; padding: 0 1em; color: #222; overflow-wrap: anywhere; }
h1 { margin-bottom: 0.2em; } .sub { color: #666; margin-top: 0; }
.fig { border-top: 1px solid #ddd; padding: 1em 0; }
.imgs { display: flex; flex-wrap: wrap; gap: 1em; align-items: flex-start; }
.imgs figure { margin: 0; flex: 1 1 240px; max-width: 512px; min-width: 0; }
img { max-width: 100%; height: auto; }
.imgs img { width: 100%; image-rendering: pixelated; border: 1px solid #ccc; }
figcaption { font-size: 0.85em; color: #555; }
/* A table wider than the page scrolls sideways in its own box: a scroll bar that stays,
   shadows at the edge that has more columns, and the first column kept in view. */
.scroll { max-width: 100%; overflow-x: auto; margin: 0.5em 0 1em; scrollbar-width: thin;
  background: linear-gradient(to right, #fff 30%, rgba(255,255,255,0)) left / 2em 100% no-repeat local,
              linear-gradient(to left, #fff 30%, rgba(255,255,255,0)) right / 2em 100% no-repeat local,
              radial-gradient(farthest-side at 0 50%, rgba(0,0,0,.25), transparent) left / 0.8em 100% no-repeat scroll,
              radial-gradient(farthest-side at 100% 50%, rgba(0,0,0,.25), transparent) right / 0.8em 100% no-repeat scroll; }
.scroll::-webkit-scrollbar { height: 10px; } .scroll::-webkit-scrollbar-thumb { background: #bbb; border-radius: 5px; }
table { border-collapse: collapse; font-size: 0.85em; }
th, td { border: 1px solid #ccc; padding: 3px 6px; overflow-wrap: normal; } td.num { text-align: right; font-variant-numeric: tabular-nums; white-space: nowrap; }
td.long { min-width: 16em; font-size: 0.9em; }
th { background: #f3f3f3; } .note { font-size: 0.8em; color: #555; margin: 0.2em 0; }
.wide tr > :first-child { position: sticky; left: 0; background: #f3f3f3; }
.pass { color: #070; font-weight: bold; } .fail { color: #b00; font-weight: bold; }
.plots figure { max-width: 620px; flex-basis: 320px; }
</style></head><body>
<h1>T-Buffer: the paper's figures and tables</h1>
<p class="sub">Hsiung, Thibadeau &amp; Wu (1990), "T-buffer: fast visualization of relativistic effects
in spacetime", re-rendered by tbuffer {{ version }} (commit {{ commit }}) on {{ created }} ({{ wall }} s).
Frame times are the steady state (median of repeat renders); the first frame, which pays for
kernel builds, BVHs and caches, is given apart.</p>
<ul>{% for line in machine %}<li>{{ line }}</li>{% endfor %}</ul>
{% for n in notes %}<p class="note">{{ n }}</p>{% endfor %}

<h2>Figures</h2>
{% for f in figures %}
<div class="fig"><h3>{{ f.title }}</h3><p>{{ f.caption }}</p>
<div class="imgs">
  <figure><img src="{{ f.files.tbuffer_png }}" alt="{{ f.id }} T-Buffer"><figcaption>T-Buffer {{ f.size[0] }}x{{ f.size[1] }},
  {{ f.frame_text.tbuffer }}
  (<a href="{{ f.files.tbuffer_exr }}">EXR</a>)</figcaption></figure>
  {% if f.files.raytrace_png %}
  <figure><img src="{{ f.files.raytrace_png }}" alt="{{ f.id }} ray tracer"><figcaption>ray tracer {{ f.rt_size[0] }}x{{ f.rt_size[1] }},
  {{ f.frame_text.raytrace }}
  (<a href="{{ f.files.raytrace_exr }}">EXR</a>)</figcaption></figure>
  <figure><img src="{{ f.files.diff_png }}" alt="{{ f.id }} difference"><figcaption>{{ f.diff_image }} at
  {{ f.rt_size[0] }}x{{ f.rt_size[1] }}{% if f.flip_note %}. {{ f.flip_note }}{% endif %}</figcaption></figure>
  {% endif %}
</div>
{% if f.diff %}<div class="scroll"><table><tr>{% for k in f.diff_keys %}<th>{{ k }}</th>{% endfor %}</tr>
<tr>{% for k in f.diff_keys %}<td class="num">{{ f.diff_fmt[k] }}</td>{% endfor %}</tr></table></div>{% endif %}
{% for n in f.notes %}<p class="note">{{ n }}</p>{% endfor %}
{% if f.view %}<p class="note">Interactive: <code>{{ f.view }}</code> opens this scene in the viewer (docs/viewer.md).</p>{% endif %}
</div>
{% endfor %}

{% if tables %}<h2>Tables</h2>
<p class="note">Full numbers: <a href="bench/results.json">results.json</a>,
<a href="bench/results.md">results.md</a>.</p>
{% for t in tables %}<h3>{{ t.title }}</h3>
<div class="scroll"><table{% if t.headers|length > 8 %} class="wide"{% endif %}><tr>{% for h in t.headers %}<th>{{ h }}</th>{% endfor %}</tr>
{% for r in t.rows %}<tr>{% for x in r %}<td class="{{ ('long' if x|string|length > 24 else 'num') if loop.index > t.left else '' }}{{ ' pass' if x == 'PASS' else '' }}{{ ' fail' if x == 'FAIL' else '' }}">{{ x }}</td>{% endfor %}</tr>
{% endfor %}</table></div>
{% for n in t.notes %}<p class="note">{{ n }}</p>{% endfor %}
{% endfor %}{% endif %}

{% if plots %}<h2>Scaling</h2><div class="plots imgs">
{% for p in plots %}<figure><img src="{{ p }}" alt="{{ p }}"></figure>{% endfor %}</div>{% endif %}
</body></html>
"""


def _fmt(v):
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def frame_text(fs: dict | None, total: float | None) -> str:
    """Caption text for one renderer's frame time: steady state, first frame apart."""
    if not fs:
        return "" if total is None or not math.isfinite(total) else f"{total * 1000:.1f} ms"
    return (f"{fs['steady'] * 1000:.1f} ms a frame (steady state, median of {fs['repeats']}; "
            f"first frame {fs['first'] * 1000:.1f} ms with warm-up)")


def flip_note(mean) -> str:
    """The heat map's caption: its scale, and why it is black where the renderers agree
    (a map of zeros reads as a broken image otherwise)."""
    if mean is None or not math.isfinite(mean):
        return "The colour bar runs from 0 (black: no error) to 1"
    text = f"The colour bar runs from 0 (black: no error) to 1; mean error {mean:.2g}"
    if mean < 1 / 256:
        text += (", below the bar's first step (1/256): an all-black map means the renderers "
                 "agree, it is not a broken image")
    return text


def paper_mode(mode: str, size: int, rt_size: int, tables: str) -> str:
    """What the report header says about the run ("mode" alone named only the bench preset,
    "quick" on a full paper run)."""
    return (f"paper {'--quick' if mode == 'quick' else 'full run'}: figures {size} px, "
            f"ray tracer {rt_size} px, benchmark tables: the {tables!r} preset of tbuffer bench")


def write_index(out: Path, figures, meta, results, plots, wall) -> Path:
    import jinja2
    env = jinja2.Environment(autoescape=True, undefined=jinja2.StrictUndefined)
    figs = []
    for f in figures:
        f = dict(f)
        f.setdefault("rt_size", f["size"])
        f["files"] = {"tbuffer_png": "", "tbuffer_exr": "", "raytrace_png": "", "raytrace_exr": "",
                      "diff_png": ""} | f["files"]
        f["timings"] = {"raytrace": {"total": float("nan")}} | f["timings"]
        fs = f.get("frame_seconds") or {}
        f["frame_text"] = {k: frame_text(fs.get(k), f["timings"][k].get("total"))
                           for k in ("tbuffer", "raytrace")}
        diff = {k: v for k, v in (f.get("diff") or {}).items() if not isinstance(v, dict)}
        shown = [k for k in DIFF_KEYS if k in diff] or list(diff)
        diff = {k: diff[k] for k in shown}
        f.setdefault("diff_image", "")
        f.setdefault("view", "")
        f["flip_note"] = flip_note(diff.get("flip_mean")) if "FLIP" in f["diff_image"] else ""
        f["diff_keys"] = list(diff)
        f["diff_fmt"] = {k: _fmt(v) for k, v in diff.items()}
        f["diff"] = diff
        figs.append(f)
    notes = []
    if not meta["raytracer"]["available"]:
        notes.append(f"Ray tracer: {meta['raytracer']['note']}.")
    if not meta["diff_available"]:
        notes.append("tbuffer.diff is not installed in this build: the pairs show a difference "
                     "image but no metrics.")
    from .. import __version__
    from .bench import _git_commit
    html = env.from_string(_TEMPLATE).render(
        version=__version__, commit=(meta.get("commit") or _git_commit()),
        created=_dt.datetime.now().isoformat(timespec="seconds"), wall=f"{wall:.0f}",
        machine=(machine_lines(results, meta.get("mode")) if results
                 else [f"device: {meta['device']}"] + ([meta["mode"]] if meta.get("mode") else [])),
        notes=notes, figures=figs,
        tables=([ratio_table(results)] + result_tables(results)) if results else [],
        plots=plots)
    path = out / "index.html"
    with atomic_output(path) as tmp:
        tmp.write_text(html)
    return path


def run_paper(out, size=512, rt_size=None, tables="quick", device=None, threads=None,
              raytrace=True, progress=True, mode="full") -> dict:
    """Everything `tbuffer paper` does; returns the paper.json document. mode: "full" or
    "quick" (`--quick`), for the report's header."""
    t0 = time.perf_counter()
    rt_size = size if rt_size is None else rt_size
    out = prepare_folder(out, "--out")
    figures, meta = render_figures(out, size, rt_size, device, threads, raytrace, progress)
    meta["mode"] = paper_mode(mode, size, rt_size, tables)
    results, plots = None, []
    if tables != "none":
        presets = {"quick": BenchConfig.quick, "full": BenchConfig.full, "tiny": BenchConfig.tiny}
        # (the other OpenCL runtimes' frames and issue 27's anchors are tbuffer bench's:
        # each costs a kernel build)
        config = presets[tables](device=device, threads=threads, raytrace=raytrace,
                                 runtimes=False, anchors=False)
        results = run_bench(config, progress=progress)
        # The pass/fail speed goals belong to `tbuffer bench` (they depend on the machine);
        # the paper reports the ratios it measured instead.
        results.pop("goals", None)
        bdir = prepare_folder(out / "bench", "--out")
        plots = [str(p.relative_to(out)) for p in write_plots(results, bdir / "plots")]
        results["plots"] = plots
        write_json(bdir / "results.json", results)
        write_text(bdir / "results.md", to_markdown(results))
    diffs = {f["id"]: f.get("diff") for f in figures}
    write_json(out / "diffs.json", diffs)
    wall = time.perf_counter() - t0
    doc = {"figures": figures, "meta": meta, "size": size, "rt_size": rt_size, "tables": tables,
           "ratios": measured_ratios(results) if results else None,
           "ratio_lines": ratio_lines(results) if results else None, "wall_seconds": wall}
    write_json(out / "paper.json", doc)
    write_index(out, figures, meta, results, plots, wall)
    return doc


@click.command("paper")
@click.option("--out", "out", required=True, type=click.Path(path_type=Path),
              help="Output folder (created; its parent must exist).")
@click.option("--size", type=int, default=None,
              help="T-Buffer figure resolution (square)  [default: 512; 96 with --quick].")
@click.option("--rt-size", type=int, default=None,
              help="Ray-tracer resolution (default: --size); each pair is diffed at this size.")
@click.option("--tables", type=click.Choice(["quick", "full", "tiny", "none"]), default=None,
              help="Which benchmark tables to run  [default: quick; tiny with --quick].")
@click.option("--quick", is_flag=True,
              help="Smoke run in seconds: 96 px figures, 48 px ray tracing, tiny tables "
                   "(an explicit --size, --rt-size or --tables wins).")
@click.option("--no-raytrace", is_flag=True, help="T-Buffer only.")
@click.option("--device", help="OpenCL device for the T-Buffer.")
@click.option("--threads", type=int, help="Ray-tracer threads (default: every core).")
def command(out, size, rt_size, tables, quick, no_raytrace, device, threads):
    """Render the paper's Figures 3-8, run Tables 1-3, diff the renderers: OUT/index.html."""
    # --quick only supplies defaults: a flag given explicitly beside it wins.
    if quick:
        size = 96 if size is None else size
        rt_size = min(48, size) if rt_size is None else rt_size
        tables = "tiny" if tables is None else tables
    size = 512 if size is None else size
    tables = "quick" if tables is None else tables
    if rt_size is None:
        rt_size = size
    for name, v in (("--size", size), ("--rt-size", rt_size)):
        if v < 8 or v > 8192:
            raise TBufferError(f"{name} must be between 8 and 8192 pixels, got {v}")
    doc = run_paper(out, size=size, rt_size=rt_size, tables=tables, device=device,
                    threads=threads, raytrace=not no_raytrace,
                    mode="quick" if quick else "full")
    if doc.get("ratio_lines"):
        click.echo(doc["ratio_lines"], err=True)
    click.echo(f"paper: T-Buffer on {doc['meta']['device']}; "
               f"{len(doc['figures'])} figures in {doc['wall_seconds']:.0f} s -> "
               f"{Path(out) / 'index.html'}", err=True)
