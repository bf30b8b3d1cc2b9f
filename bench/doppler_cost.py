"""Cost of spectral Doppler shading (issue 7): a scene at 512 x 512 (default the teapot), one
Renderer reused, Doppler (+ searchlight) off and on alternating, medians over frames.

    python bench/doppler_cost.py [--scene teapot] [--frames 21] [--size 512]

Two light setups, each its own block (the Doppler tables stay on the device, as in an
animation): the first light at rest with the objects (same-frame tables) and at rest in the
camera frame (cross-frame: D_L per pixel, 2D tables). Doppler changes only the resolve
kernel; its time is measured with OpenCL profiling events (robust against the noise of a
shared machine), the frame time with the wall clock. Doppler cost = resolve kernel time on
minus off, also given as a share of the frame without Doppler.
"""
from __future__ import annotations

import argparse
import statistics

import tbuffer
from tbuffer.pipeline.renderer import Renderer


class Recorder:
    """Wraps a kernel: keeps the event of its last launch."""

    def __init__(self, kernel):
        self.kernel, self.event = kernel, None

    def __call__(self, *args, **kwargs):
        self.event = self.kernel(*args, **kwargs)
        return self.event


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="teapot")
    ap.add_argument("--frames", type=int, default=21)
    ap.add_argument("--size", type=int, default=512)
    args = ap.parse_args(argv)
    import pyopencl as cl
    r = Renderer()
    r.queue = cl.CommandQueue(r.context, properties=cl.command_queue_properties.PROFILING_ENABLE)
    rgb_kernel = r.resolve.variants[(False, 0, False)] = Recorder(r.resolve.variant(False, 0))
    doppler_kernel = r.resolve.variants[(True, 0, False)] = Recorder(r.resolve.variant(True, 0))

    base = tbuffer.load_scene(args.scene, width=args.size, height=args.size)
    blocks = []
    for light_frame in ("objects", "camera"):
        off = base.copy()
        if light_frame == "camera":
            for light in off.lights:
                light.frame = "camera"
        on = off.copy()
        on.render.doppler, on.render.searchlight = True, True
        blocks.append((light_frame, off, on))

    print(f"{r.device_name}; {args.scene} {args.size}x{args.size}, median of {args.frames} "
          f"frames; {len(base.lights)} light(s)")
    for light_frame, off, on in blocks:
        frame = {"off": [], "on": []}
        kernel = {"off": [], "on": []}
        for sc in (off, on, off, on):            # warm up: kernels, tables, buffers
            r.render(sc)
        for _ in range(args.frames):
            for mode, sc, rec in (("off", off, rgb_kernel), ("on", on, doppler_kernel)):
                img = r.render(sc)
                frame[mode].append(img.timings["total"])
                e = rec.event
                kernel[mode].append((e.profile.end - e.profile.start) * 1e-9)
        f_off, f_on = statistics.median(frame["off"]), statistics.median(frame["on"])
        k_off, k_on = statistics.median(kernel["off"]), statistics.median(kernel["on"])
        where = "lights at rest with the objects" if light_frame == "objects" else \
            "lights at rest in the camera frame"
        print(f"  {where}:")
        print(f"    frame          off {f_off * 1e3:6.2f} ms   on {f_on * 1e3:6.2f} ms")
        print(f"    resolve kernel off {k_off * 1e3:6.2f} ms   on {k_on * 1e3:6.2f} ms   "
              f"Doppler cost {(k_on - k_off) * 1e3:+.2f} ms = "
              f"{(k_on - k_off) / f_off * 100:.1f}% of the frame")


if __name__ == "__main__":
    main()
