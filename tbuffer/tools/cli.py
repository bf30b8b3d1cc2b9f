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


def parse_beta(value: str | None):
    return None if value is None else parse_vector(value, "--beta", "bx,by,bz")


def scene_options(f):
    """The overrides every command that loads a scene takes (docs/conventions.md, "Command line")."""
    for opt in reversed([
        click.option("--width", type=int, help="Image width in pixels."),
        click.option("--height", type=int, help="Image height in pixels."),
        click.option("--beta", help="Velocity bx,by,bz (units of c) for every moving frame."),
        click.option("--time", "time_", type=float, help="Imaging time in the camera frame."),
    ]):
        f = opt(f)
    return f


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


def load_cli_scene(scene, width, height, beta, time_):
    from ..scene import load_scene
    return load_scene(scene, width=width, height=height, beta=parse_beta(beta), time=time_)


def _render_command(what, make_renderer, scene, output, width, height, beta, time_, exposure,
                    tonemap):
    """render / raytrace: check the output path first, so a bad one costs no render."""
    check_writable(output, OUTPUT_TYPES)
    sc = load_cli_scene(scene, width, height, beta, time_)
    exposure, tonemap = _exposure(exposure, sc), _tonemap(tonemap, sc)
    img = make_renderer().render(sc)
    _save(img, output, exposure, tonemap)
    _report(img, output, what)
    # an empty image says why (an empty scene has had its warning already)
    if sc.objects and not np.any(np.asarray(img.obj_id) != 0xFFFFFFFF):
        from ..apparent import nothing_visible
        click.echo(nothing_visible(sc), err=True)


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

    def list_commands(self, ctx):
        return sorted(set(super().list_commands(ctx)) | set(self.lazy))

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
@scene_options
@output_options
@click.option("--device", help="OpenCL device: 'platform:device' or a name substring "
                               "(default: PYOPENCL_CTX, else PoCL on the CPU).")
def render(scene, output, width, height, beta, time_, exposure, tonemap, device):
    """Render SCENE (a built-in name or a .toml file) with the OpenCL T-Buffer."""
    def make():
        from ..pipeline.renderer import Renderer
        return Renderer(device=device)
    _render_command("render", make, scene, output, width, height, beta, time_, exposure, tonemap)


@cli.command()
@click.argument("scene")
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False, path_type=Path),
              help="Output .exr (all channels) or .png (preview).")
@scene_options
@output_options
@click.option("--threads", type=int, default=None, help="Ray-tracing threads (default: all cores).")
def raytrace(scene, output, width, height, beta, time_, exposure, tonemap, threads):
    """Render SCENE with the Embree reference ray tracer (full optics)."""
    def make():
        from raytrace_ref import RayTracer
        return RayTracer(threads=threads)
    _render_command("raytrace", make, scene, output, width, height, beta, time_, exposure,
                    tonemap)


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
    except click.exceptions.Abort:
        click.echo("aborted", err=True)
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
