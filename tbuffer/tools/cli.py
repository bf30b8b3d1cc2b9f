"""The `tbuffer` command line. User errors print one line and exit 2, without a traceback."""
from __future__ import annotations

import math
import sys
from pathlib import Path

import click
import numpy as np

from ..errors import DeviceError, TBufferError
from ..image import OUTPUT_TYPES, check_writable


def parse_number(text: str, what: str) -> float:
    """A finite number written in ASCII (float() alone also takes 'nan', 'inf' and other
    scripts' digits, such as Arabic-Indic ones)."""
    try:
        v = float(text) if text.isascii() else math.nan
    except ValueError:
        v = math.nan
    if not math.isfinite(v):
        raise TBufferError(f"{what} must be a finite number, got {text!r}")
    return v


def parse_vector(text: str, what: str, names: str = "x,y,z") -> list[float]:
    """Three comma-separated finite numbers (parse_number each)."""
    parts = text.split(",")
    if len(parts) != 3:
        raise TBufferError(f"{what} must be three comma-separated numbers ({names}), got {text!r}")
    return [parse_number(p, what) for p in parts]


def parse_beta(values) -> tuple[list[float] | None, dict[str, list[float]]]:
    """--beta, repeatable: `bx,by,bz` for every moving frame (at most once), `NAME=bx,by,bz`
    for the frame NAME (once per name, applied after the bare form). A single string is
    one value. Returns (every frame's beta or None, {name: beta})."""
    from ..relativity import check_beta
    if values is None or isinstance(values, str):
        values = () if values is None else (values,)
    every, named = None, {}
    for text in values:
        if "=" in text:
            name, _, vec = text.partition("=")
            name = name.strip()
            if not name:
                raise TBufferError(f"--beta {text!r}: the form is NAME=bx,by,bz with a frame "
                                   "name before '='")
            if name in named:
                raise TBufferError(f"--beta {name}= given more than once")
            named[name] = check_beta(parse_vector(vec, f"--beta {name}", "bx,by,bz"),
                                     f"--beta {name}").tolist()
        else:
            if every is not None:
                raise TBufferError("--beta bx,by,bz (every frame) given more than once; "
                                   "use --beta NAME=bx,by,bz for one frame")
            every = check_beta(parse_vector(text, "--beta", "bx,by,bz"), "--beta").tolist()
    return every, named


def parse_time(text, animation: bool = False):
    """--time: a number, or with `animation` a range A:B (the first and last frames' times).
    Returns a float, or a (A, B) tuple."""
    from ..scene import VECTOR_LIMIT

    def number(t, what):
        v = parse_number(t, what)
        if abs(v) > VECTOR_LIMIT:                # the scene's limit, named as the flag
            raise TBufferError(f"{what} must lie within +-{VECTOR_LIMIT:g}, got {t!r}")
        return v
    if text is None:
        return text
    if isinstance(text, (int, float)):         # a click float option (where): nan, inf pass
        return number(repr(float(text)), "--time")
    if animation and ":" in text:
        a, _, b = text.partition(":")
        return number(a, "--time A:B (start)"), number(b, "--time A:B (end)")
    return number(text, "--time")


def scene_options(f=None, *, animation: bool = False):
    """The overrides every command that loads a scene takes (docs/conventions.md, "Command
    line"). With animation (render, raytrace), --time also takes a range A:B, and --frames
    and --fps make a video of it (render_animation)."""
    def add(f):
        time_help = ("Imaging time in the camera frame; A:B with --frames N: N frames from A to "
                     "B, written as a video (-o movie.mp4 or .gif)." if animation
                     else "Imaging time in the camera frame.")
        opts = [
            click.option("--width", type=int, help="Image width in pixels."),
            click.option("--height", type=int, help="Image height in pixels."),
            click.option("--beta", multiple=True, metavar="[NAME=]BX,BY,BZ",
                         help="Velocity (units of c): bx,by,bz for every moving frame, "
                              "NAME=bx,by,bz for the frame NAME only (repeatable)."),
            click.option("--time", "time_", metavar="T" + ("|A:B" if animation else ""),
                         help=time_help),
        ]
        if animation:
            opts += [click.option("--frames", type=int, help="Frames of the animation "
                                  "(with --time A:B and a video output)."),
                     click.option("--fps", type=float, default=24.0, show_default=True,
                                  help="Frame rate of the animation.")]
        for opt in reversed(opts):
            f = opt(f)
        return f
    return add(f) if f is not None else add


def output_options(f):
    f = click.option("--exposure", default=None,
                     help="PNG preview exposure in stops, or 'auto' (default: 0, or auto for "
                          "searchlight scenes). EXR is never scaled.")(f)
    f = click.option("--tonemap", type=click.Choice(["clip", "reinhard"]), default=None,
                     help="PNG preview tone map (default: clip, or reinhard for searchlight "
                          "scenes).")(f)
    return f


def _exposure(value: str | None, scene=None):
    if value is None:
        return "auto" if _searchlight(scene) else 0.0
    if value == "auto":
        return "auto"
    try:
        return float(value)
    except ValueError:
        raise TBufferError(f"--exposure must be a number of stops or 'auto', got {value!r}") from None


def _searchlight(scene) -> bool:
    """Searchlight brightness spans decades: such scenes preview with auto exposure and
    the Reinhard tone map unless told otherwise."""
    return scene is not None and scene.render.doppler and scene.render.searchlight


def _tonemap(value: str | None, scene) -> str:
    return value or ("reinhard" if _searchlight(scene) else "clip")


def preview_defaults(scene) -> tuple:
    """(exposure, tonemap) of a PNG preview written without --exposure or --tonemap."""
    return _exposure(None, scene), _tonemap(None, scene)


def _save(img, output: Path, exposure, tonemap):
    """Write the image; for a PNG say which exposure and tone map the preview used."""
    img.save(output, exposure=exposure, tonemap=tonemap)
    if output.suffix.lower() == ".png":
        from ..image import exposure_stops
        stops = exposure_stops(img.rgb, exposure)
        how = "auto, log-average luminance -> 0.18" if exposure == "auto" else "fixed"
        click.echo(f"preview {output}: exposure {stops:+.2f} stops ({how}), tone map {tonemap}",
                   err=True)


def check_count_flag(value, flag: str, hi: int | None = None):
    """An integer flag (--width, --threads, ...) at least 1 (and at most hi), its error
    naming the flag rather than the scene it overrides."""
    if value is not None and (value < 1 or (hi is not None and value > hi)):
        rng = f"from 1 to {hi}" if hi is not None else "at least 1"
        raise TBufferError(f"{flag} must be {rng}, got {value}")
    return value


def load_cli_scene(scene, width, height, beta, time_):
    """The scene with the CLI's overrides (beta: --beta's values, as parse_beta takes them)."""
    from ..scene import MAX_IMAGE_SIZE, load_scene
    check_count_flag(width, "--width", MAX_IMAGE_SIZE)
    check_count_flag(height, "--height", MAX_IMAGE_SIZE)
    every, named = parse_beta(beta)
    sc = load_scene(scene, width=width, height=height, beta=every, time=parse_time(time_))
    for name, b in named.items():
        sc.set_frame_beta(name, b, f"--beta {name}=")
    return sc


def _render_command(what, make_renderer, scene, output, width, height, beta, time_, exposure,
                    tonemap, frames=None, fps=24.0, device=None, threads=None, backend="opencl"):
    """render / raytrace: check the output path first, so a bad one costs no render.
    A video output (or --frames, or --time A:B) makes an animation (render_animation)."""
    times = parse_time(time_, animation=True)
    from .batch import VIDEO_SUFFIXES
    if (output.suffix.lower() in VIDEO_SUFFIXES or frames is not None
            or isinstance(times, tuple)):
        return _animation_command(what, scene, output, width, height, beta, times, frames, fps,
                                  exposure, tonemap, device, threads, backend)
    check_writable(output, OUTPUT_TYPES)
    sc = load_cli_scene(scene, width, height, beta, times)
    exposure, tonemap = _exposure(exposure, sc), _tonemap(tonemap, sc)
    img = make_renderer().render(sc)
    _save(img, output, exposure, tonemap)
    _report(img, output, what)
    # an empty image says why (an empty scene has had its warning already)
    if sc.objects and not np.any(np.asarray(img.obj_id) != 0xFFFFFFFF):
        from ..apparent import nothing_visible
        click.echo(nothing_visible(sc), err=True)


def _animation_command(what, scene, output, width, height, beta, times, frames, fps, exposure,
                       tonemap, device, threads, backend="opencl"):
    """`tbuffer render|raytrace SCENE --frames N --time A:B -o movie.mp4`: the batch
    machinery renders the frames (resumable), then they become one video."""
    from .batch import VIDEO_SUFFIXES, render_animation
    if output.suffix.lower() not in VIDEO_SUFFIXES:
        raise TBufferError(f"-o {output}: an animation (--frames, --time A:B) is written as a "
                           f"video: use one of {', '.join(VIDEO_SUFFIXES)}")
    if frames is None or not isinstance(times, tuple):
        raise TBufferError(f"-o {output}: a video needs --frames N and --time A:B (the "
                           "imaging times of the first and last frames)")
    if frames < 1:
        raise TBufferError(f"--frames must be at least 1, got {frames}")
    if not (fps > 0 and math.isfinite(fps)):
        raise TBufferError(f"--fps must be a positive number, got {fps:g}")
    check_writable(output)
    sc = load_cli_scene(scene, width, height, beta, None)
    exposure, tonemap = _exposure(exposure, sc), _tonemap(tonemap, sc)
    renderer = ("opengl" if backend == "opengl" else "tbuffer") if what == "render" else "raytrace"
    n = render_animation(sc, output, renderer, frames, times, fps=fps, exposure=exposure,
                         tonemap=tonemap, device=device, threads=threads)
    click.echo(f"{what}: {n} frames, {sc.camera.width}x{sc.camera.height}, time "
               f"{times[0]:g} to {times[1]:g} -> {output}", err=True)


def _report(img, out: Path, what: str):
    t = img.timings
    stages = " ".join(f"{k}={v * 1000:.1f}ms" for k, v in t.items())
    click.echo(f"{what}: {img.info.get('triangles', '?')} triangles, {img.width}x{img.height} "
               f"-> {out} [{stages}]", err=True)


class LazyGroup(click.Group):
    """Commands that live in their own module (`command` attribute), imported on use."""

    lazy = {"diff": "tbuffer.tools.diff", "validate": "tbuffer.tools.validate",
            "bench": "tbuffer.tools.bench", "paper": "tbuffer.tools.paper", "batch": "tbuffer.tools.batch",
            "where": "tbuffer.tools.where", "view": "tbuffer.tools.view"}
    # Their one-line help, so that `tbuffer --help` imports none of them (aiohttp, dask,
    # matplotlib: most of a second). tests/test_cli_new.py holds these equal to the modules'.
    summaries = {
        "diff": "Compare two EXR images A and B (B against A, the reference).",
        "validate": "Render the cross-check suite with two renderers, diff every case, write a "
                    "report.",
        "bench": "Tables 1-3 of the paper with both renderers, the speed goals and scaling "
                 "sweeps.",
        "paper": "Render the paper's Figures 3-8, run Tables 1-3, diff the renderers: "
                 "OUT/index.html.",
        "batch": "Render every frame of JOB.toml: a sweep over time, velocity or camera path.",
        "where": "Where each object of SCENE appears at the camera time: the apparent direction "
                 "of its centre (the retarded event), its emission time, its pixel, and whether "
                 "it is in view.",
        "view": "Interactive viewer of SCENE in the browser (T-Buffer and ray tracer, live "
                "controls).",
    }

    def list_commands(self, ctx):
        return sorted(set(super().list_commands(ctx)) | set(self.lazy))

    def format_commands(self, ctx, formatter):
        """click's own, but the lazy commands' help comes from `summaries` (no import)."""
        from click.utils import make_default_short_help
        names = self.list_commands(ctx)
        limit = formatter.width - 6 - max(map(len, names))
        rows = []
        for name in names:
            if name in self.lazy:
                rows.append((name, make_default_short_help(self.summaries[name], limit)))
            else:
                cmd = super().get_command(ctx, name)
                if cmd is not None and not cmd.hidden:
                    rows.append((name, cmd.get_short_help_str(limit)))
        with formatter.section("Commands"):
            formatter.write_dl(rows)

    def get_command(self, ctx, name):
        if name in self.lazy:
            import importlib
            try:
                return importlib.import_module(self.lazy[name]).command
            except ModuleNotFoundError as e:
                if e.name != self.lazy[name]:
                    raise TBufferError(f"'tbuffer {name}' needs the Python package {e.name!r}, "
                                       "which is not installed (pip install it)") from None
                return None
        return super().get_command(ctx, name)


@click.group(cls=LazyGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="tbuffer")
def cli():
    """T-Buffer: what a camera records when things move near the speed of light."""


@cli.command()
@click.argument("scene")
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False, path_type=Path),
              help="Output .exr (all channels) or .png (preview).")
@scene_options(animation=True)
@output_options
@click.option("--device", help="OpenCL device: 'platform:device' or a name substring "
                               "(default: PYOPENCL_CTX, else PoCL on the CPU).")
@click.option("--backend", type=click.Choice(["opencl", "opengl"]), default="opencl",
              show_default=True, help="The T-Buffer on OpenCL, or on OpenGL through EGL "
                                      "(docs/opengl.md).")
def render(scene, output, width, height, beta, time_, frames, fps, exposure, tonemap, device,
           backend):
    """Render SCENE (a built-in name or a .toml file) with the T-Buffer (OpenCL; OpenGL with
    --backend opengl).

    With --frames N --time A:B and a video output (-o movie.mp4 or .gif): an animation of
    N frames from time A to B (resumable: an interrupted run picks up where it stopped)."""
    if backend == "opengl" and device is not None:
        raise TBufferError("--device picks an OpenCL device; the opengl backend uses EGL's")
    def make():
        if backend == "opengl":
            from ..opengl import GLRenderer
            return GLRenderer()
        from ..pipeline.renderer import Renderer
        return Renderer(device=device)
    _render_command("render", make, scene, output, width, height, beta, time_, exposure, tonemap,
                    frames, fps, device=device, backend=backend)


@cli.command()
@click.argument("scene")
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False, path_type=Path),
              help="Output .exr (all channels) or .png (preview).")
@scene_options(animation=True)
@output_options
@click.option("--threads", type=int, default=None, help="Ray-tracing threads (default: all cores).")
def raytrace(scene, output, width, height, beta, time_, frames, fps, exposure, tonemap, threads):
    """Render SCENE with the Embree reference ray tracer (full optics).

    --frames N --time A:B -o movie.mp4 makes an animation, as for `tbuffer render`."""
    check_count_flag(threads, "--threads")
    def make():
        from raytrace_ref import RayTracer
        return RayTracer(threads=threads)
    _render_command("raytrace", make, scene, output, width, height, beta, time_, exposure,
                    tonemap, frames, fps, threads=threads)


@cli.command()
@click.argument("file", metavar="FILE.toml", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--force", is_flag=True, help="Overwrite FILE.toml if it exists.")
def new(file, force):
    """Write a commented starter scene to FILE.toml (it renders as it is)."""
    from importlib import resources
    from ..image import atomic_output
    if file.suffix.lower() != ".toml":
        raise TBufferError(f"{file}: a scene file's name ends in .toml")
    if file.exists() and not force:
        raise TBufferError(f"{file} exists; --force overwrites it")
    check_writable(file)
    text = resources.files("tbuffer.data").joinpath("starter.toml").read_text()
    with atomic_output(file) as tmp:
        tmp.write_text(text)
    click.echo(f"wrote {file}: try `tbuffer render {file} -o {file.with_suffix('.png')}` "
               "(every key: docs/scenes.md)", err=True)


@cli.command()
def scenes():
    """List the built-in scenes."""
    from ..scene import builtin_description, builtin_names
    names = builtin_names()
    width = max(len(n) for n in names)
    for name in names:
        click.echo(f"{name:<{width}}  {builtin_description(name)}".rstrip())


@cli.command()
@click.option("--device", help="OpenCL device to build the kernels for (default: the first "
                               "whose probe passes; see 'tbuffer render --help').")
def info(device):
    """List every OpenCL device with its probe result (probed afresh), mark the one the
    renderer uses, and build its kernels."""
    import os
    import time
    from ..pipeline import devices
    from ..pipeline.opencl import kernel_dir
    fallback = devices.register_fallback()
    found = devices.candidates()
    spec = device if device is not None else os.environ.get("PYOPENCL_CTX") or None
    pool, single = devices.select(spec, found)
    results = {c.index: devices.probe(c, use_cache=False) for c in found}
    chosen = next((c for c in pool if results[c.index].ok), None)
    click.echo("OpenCL devices (* = the one the renderer uses; it takes the first that passes "
               "the probe: GPUs, then PoCL on the CPU, then other CPU runtimes):")
    for c in found:
        r = results[c.index]
        kind = "GPU" if c.is_gpu else "CPU" if c.is_cpu else "accelerator"
        status = "builds" if r.ok else f"fails: {r.reason}"
        click.echo(f"{'*' if c is chosen else ' '} [{c.index}] {c.label} | {kind}, "
                   f"{c.device.max_compute_units} compute units, "
                   f"{c.device.global_mem_size / 2**30:.1f} GiB | {status}")
    click.echo(fallback)
    click.echo(f"probe results cached in {devices.ProbeCache().path}")
    click.echo(f"kernel sources: {kernel_dir()}")
    click.echo(f"PoCL kernel cache: {os.environ.get('POCL_CACHE_DIR', '~/.cache/pocl/kcache (default)')}")
    if chosen is None:
        if not pool:
            raise TBufferError(f"no OpenCL device matches {spec!r}")
        raise DeviceError(devices.no_device_message(
            [(c, results[c.index]) for c in pool], spec, single))
    from ..pipeline.renderer import Renderer
    t0 = time.perf_counter()
    r = Renderer(device=chosen.index)
    click.echo(f"using: [{chosen.index}] {chosen.label}")
    for name, seconds in r.programs.build_seconds.items():
        click.echo(f"  built {name}: {seconds * 1000:.0f} ms")
    click.echo(f"kernels ready in {time.perf_counter() - t0:.2f} s "
               "(a second run reads PoCL's cache and is faster)")


def _one_line_warning(message, category, filename, lineno, line=None):
    """Warnings reach the user as one line, like errors (no source line, no path)."""
    return f"warning: {message}\n"


def main(argv=None):
    import warnings
    warnings.formatwarning = _one_line_warning
    try:
        cli.main(args=argv, standalone_mode=False)
    except click.exceptions.Abort as e:
        # a batch run says how far it got and how to resume (tools/batch.py)
        cause = e.__cause__
        click.echo(str(cause) if type(cause).__name__ == "BatchInterrupted" else "aborted",
                   err=True)
        sys.exit(130)
    except click.ClickException as e:
        e.show()
        sys.exit(e.exit_code)
    except TBufferError as e:
        click.echo(f"error: {e}", err=True)
        sys.exit(2)
    except MemoryError:
        click.echo("error: out of host memory (reduce the resolution or the scene)", err=True)
        sys.exit(2)
    except Exception as e:
        if type(e).__module__.split(".")[0] != "pyopencl":   # a bug: keep the traceback
            raise
        click.echo(f"error: OpenCL: {e}", err=True)
        sys.exit(2)
    except KeyboardInterrupt:
        click.echo("interrupted", err=True)
        sys.exit(130)


if __name__ == "__main__":
    main()
