"""Cost of textured Doppler shading (issue 15): the built-in `textured` scene with
doppler = true (searchlight), against the same scene with its textures removed (colours
kept), and with the globe's texture replaced by a photo-like one of many colours (quantised
to the palette), at spp 1. One Renderer reused, medians over frames; the resolve kernel's time from
OpenCL profiling events; the Doppler tables' build time (with the reflectance fits) and the
first frame (with the palettes, tbuffer.textures.doppler_palettes) from a fresh Renderer; the ray
tracer at a smaller size (its direct spectral integration is slow).

    python bench/doppler_texture_cost.py [--frames 15] [--size 512] [--tracer-size 160]
"""
from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import tbuffer
from tbuffer.pipeline.renderer import Renderer


sys.path.insert(0, str(Path(__file__).resolve().parent))
from doppler_cost import Recorder  # noqa: E402  (the sibling script's kernel-event wrapper)


BREAKDOWN = "textured, kernel without palettes (timing only)"


def photo_texture(path: Path, size=256):
    from PIL import Image
    y, x = np.mgrid[0:size, 0:size] / size
    rgb = np.stack([0.5 + 0.45 * np.sin(6 * x + 2 * y), 0.5 + 0.45 * np.cos(5 * y - 3 * x * y),
                    0.5 + 0.45 * np.sin(4 * (x + y) ** 2)], axis=-1)
    Image.fromarray(np.round(rgb * 255).astype(np.uint8)).save(path)


def variants(folder: Path, size: int = 512):
    base = tbuffer.load_scene("textured", width=size, height=size * 3 // 4)
    base.render.doppler, base.render.searchlight = True, True
    base.render.spp = 1          # one pass per frame: the recorded kernel is the frame's
    plain = base.copy()
    for o in plain.objects:
        o.texture = None
    photo = base.copy()
    photo_texture(folder / "photo.png")
    photo.objects[0].texture = folder / "photo.png"
    return {"untextured": plain, "textured (checker, globe)": base, "photo-like globe": photo}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=15)
    ap.add_argument("--size", type=int, default=512, help="T-Buffer image width (4:3)")
    ap.add_argument("--tracer-size", type=int, default=160)
    args = ap.parse_args(argv)
    import pyopencl as cl
    from raytrace_ref import RayTracer
    with tempfile.TemporaryDirectory() as tmp:
        scenes = variants(Path(tmp), args.size)
        sc0 = next(iter(scenes.values()))
        from tbuffer.spectral import build_doppler_tables, reflectance
        build_doppler_tables(sc0)              # imports, colorimetry, white(): once
        runs = {}
        # timing only: the textured scene through the kernel without palettes (its triangles'
        # own colours): what the textured geometry and the larger tables cost by themselves
        scenes[BREAKDOWN] = scenes["textured (checker, globe)"]
        for name, sc in scenes.items():        # one Renderer each, frames interleaved below
            reflectance.cache_clear()          # the reflectance fits count, as in a new scene
            r = Renderer()
            r.queue = cl.CommandQueue(r.context,
                                      properties=cl.command_queue_properties.PROFILING_ENABLE)
            textured = name != "untextured"
            rec = r.resolve.variants[(True, 0, textured)] = Recorder(
                r.resolve.variant(True, 0, textured and name != BREAKDOWN))
            t0 = time.perf_counter()
            r.render(sc)
            first = time.perf_counter() - t0
            info = r.render(sc).info["doppler"]
            runs[name] = (r, rec, sc, first, info, [], [])
        print(f"{r.device_name}; {sc0.camera.width}x{sc0.camera.height} spp {sc0.render.spp}, doppler + "
              f"searchlight, median of {args.frames} frames (interleaved)")
        for _ in range(args.frames):
            for r, rec, sc, _, _, frame, kernel in runs.values():
                img = r.render(sc)
                frame.append(img.timings["total"])
                e = rec.event
                kernel.append((e.profile.end - e.profile.start) * 1e-9)
        for name, (r, rec, sc, first, info, frame, kernel) in runs.items():
            if name == BREAKDOWN:
                print(f"  {name}: resolve kernel {statistics.median(kernel) * 1e3:6.2f} ms")
                continue
            small = sc.copy()
            small.camera.width = args.tracer_size
            small.camera.height = args.tracer_size * 3 // 4
            small.render.spp = 1
            tracer = RayTracer()
            tracer.render(small)                       # BVHs, numba
            t_tracer = []
            for _ in range(3):
                t0 = time.perf_counter()
                tracer.render(small)
                t_tracer.append(time.perf_counter() - t0)
            print(f"  {name}: materials {info['materials']}, palette colours "
                  f"{info.get('palette_colors', 0)}; tables {info['build_seconds']:.2f} s "
                  f"(first frame {first:.2f} s)")
            print(f"    T-Buffer frame {statistics.median(frame) * 1e3:7.2f} ms, resolve kernel "
                  f"{statistics.median(kernel) * 1e3:6.2f} ms; ray tracer "
                  f"{small.camera.width}x{small.camera.height} spp 1: "
                  f"{statistics.median(t_tracer):.2f} s")


if __name__ == "__main__":
    main()
