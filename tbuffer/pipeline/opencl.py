"""OpenCL context, kernel sources and program builds.

Kernel sources live in cl/ (shipped in the wheel as tbuffer/cl). Local headers are inlined
before the build so that PoCL's kernel cache (keyed by source and options) sees every change;
the host passes only -D options. Each program is built once per context.
"""
from __future__ import annotations

import os
import re
import time
import warnings
from contextlib import contextmanager
from functools import lru_cache
from importlib import resources
from pathlib import Path

from ..errors import DeviceError
from .launcher import Launcher

INCLUDE = re.compile(r'\s*#\s*include\s+"([^"]+)"\s*')


def hold_queue(queue):
    """Enqueues a marker that holds the commands enqueued after it until release_queue
    (a user event it waits for); returns the marker's event (its end: the release). A
    frame's first commands (uploads, culling, the triangle setup) are short, and PoCL's
    pthread device runs each as soon as it comes: its workers take both cores of a
    2-core machine from the host thread, which enqueues the next one only once they are
    done, and every command wakes them again (~20-40 us of each). Held, they run back to
    back once the frame's first long kernel is enqueued: teapot 0.9c 512x512 frames took
    0.95-0.98x as long, the bars 0.93-0.97x (interleaved in one process, Zen 5, 2 cores:
    docs/limits.md, the third round).
    Whatever would wait on the queue releases it first (wait_idle, DeviceBuffers.upload)."""
    import pyopencl as cl
    release_queue(queue)
    queue.tbuffer_held = cl.UserEvent(queue.context)
    return cl.enqueue_marker(queue, wait_for=[queue.tbuffer_held])


def release_queue(queue) -> None:
    """Lets the commands held by hold_queue run (nothing if none are held)."""
    held = getattr(queue, "tbuffer_held", None)
    if held is not None:
        import pyopencl as cl
        queue.tbuffer_held = None
        held.set_status(cl.command_execution_status.COMPLETE)


def wait_idle(queue) -> None:
    """Waits until everything enqueued on `queue` has run: clFinish, which PoCL 3.1 (pthread
    device) waits in on a condition variable, without spinning (the host thread's CPU time
    inside it is a few us). A sleep-poll (100 us between looks at a marker) woke the host
    ~13 times a 4 ms frame, each wake-up taking a core from PoCL's workers on a machine with
    as many cores as workers: frames took 1.09-1.11x as long at the teapot and the 1.31M
    triangle dense case (interleaved frame by frame in one process, tests in
    docs/limits.md), and noticed the end up to a poll late. Held commands (hold_queue) are
    released first."""
    release_queue(queue)
    queue.finish()


def kernel_dir() -> Path:
    """Folder of the .cl/.h sources: the repository's cl/ or the installed tbuffer/cl."""
    repo = Path(__file__).resolve().parents[2] / "cl"
    if (repo / "raster.cl").is_file():
        return repo
    return Path(str(resources.files("tbuffer").joinpath("cl")))


@lru_cache(maxsize=None)
def kernel_source(name: str) -> str:
    """Source of cl/<name> with its local #include "..." files inlined (each once).

    #line directives keep every line's origin, so a build error names cl/FILE:LINE."""
    seen: set[str] = set()

    def expand(fname: str) -> str:
        if fname in seen:
            return ""
        seen.add(fname)
        path = kernel_dir() / fname
        if not path.is_file():
            raise DeviceError(f"kernel source {path} is missing from the installation")
        out = [f'#line 1 "cl/{fname}"']
        for number, line in enumerate(path.read_text().splitlines(), 1):
            include = INCLUDE.fullmatch(line)
            inlined = expand(include.group(1)) if include else None
            if inlined:
                out += [inlined, f'#line {number + 1} "cl/{fname}"']
            else:
                out.append("" if include else line)     # a header already inlined
        return "\n".join(out)

    return expand(name) + "\n"


# The signals whose handlers PoCL's LLVM takes over when a process makes its first context:
# one-shot handlers (SA_RESETHAND) that remove LLVM's temporary files and pass the signal
# on, so a second Ctrl-C that comes while the first is being handled kills the process
# (status -2, no message), and Python's own handlers run only after LLVM's.
LLVM_SIGNALS = ("SIGINT", "SIGTERM", "SIGHUP", "SIGUSR2")


@contextmanager
def python_signal_handlers():
    """Puts the Python handlers of LLVM_SIGNALS back as they were on entering. Only in the
    main thread (elsewhere Python cannot set them: a caller there sets its own afterwards,
    as tbuffer view does)."""
    import signal
    import threading
    saved = {}
    if threading.current_thread() is threading.main_thread():
        saved = {s: signal.getsignal(getattr(signal, s)) for s in LLVM_SIGNALS
                 if hasattr(signal, s)}
    try:
        yield
    finally:
        for name, handler in saved.items():
            if handler is not None:              # (None: set outside Python, left alone)
                signal.signal(getattr(signal, name), handler)


# What the T-Buffer's kernels need of a device (devices.py skips one that lacks them).
REQUIRED_EXTENSIONS = {
    "cl_khr_int64_base_atomics": "64-bit atomics (the Time-Buffer's atom_max)",
    "cl_khr_int64_extended_atomics": "64-bit atom_max",
}
# Build options of the per-frame stages (frame_setup); the device probe builds with them too.
BUILD_FLAGS = ("-cl-fp32-correctly-rounded-divide-sqrt",)


def missing_extensions(device) -> list[str]:
    extensions = set(device.extensions.split())
    return [f"{name} ({why})" for name, why in REQUIRED_EXTENSIONS.items()
            if name not in extensions]


def check_device(device) -> str:
    """Raises DeviceError naming what the T-Buffer needs and `device` lacks; returns the
    precision T and Z are recomputed in: "fp64", or "fp32" on devices without doubles."""
    missing = missing_extensions(device)
    if missing:
        raise DeviceError(f"OpenCL device {device.name.strip()!r} lacks " + ", ".join(missing))
    return "fp64" if "cl_khr_fp64" in device.extensions.split() else "fp32"


PORTABLE_ENV = "TBUFFER_PORTABLE_KERNELS"    # "1": no device-specific paths (the tests)


class ProgramCache:
    """Programs of one context, built once per (file, options); kernels kept, not re-fetched,
    as launcher.Launcher (arguments set only where they changed since the last launch).
    With TBUFFER_PORTABLE_KERNELS=1 in the environment when it is made, every build gets
    -DTB_PORTABLE=1: the kernels leave out their device-specific paths (the AVX-512 gathers
    of cl/tb_lanes.h) and run the portable code that other devices run."""

    def __init__(self, context):
        self.context = context
        self.build_seconds: dict[str, float] = {}
        self._programs = {}
        self._kernels = {}
        self._portable = os.environ.get(PORTABLE_ENV) == "1"

    def kernel(self, file, name: str, flags: tuple = (), **defines):
        """Kernel `name` of cl/<file>, or of several files built as one program (a tuple:
        one build, one PoCL cache load); flags: other build options."""
        if self._portable:
            defines = dict(defines, TB_PORTABLE=1)
        options = tuple(flags) + tuple(f"-D{k}={v}" for k, v in sorted(defines.items()))
        key = (file, name, options)
        if key not in self._kernels:
            self._kernels[key] = Launcher(getattr(self.program(file, options), name))
        return self._kernels[key]

    def program(self, file, options: tuple = ()):
        import pyopencl as cl
        key = (file, options)
        files = (file,) if isinstance(file, str) else tuple(file)
        if key not in self._programs:
            t0 = time.perf_counter()
            try:
                source = "\n".join(kernel_source(f) for f in files)
                with warnings.catch_warnings():  # the compiler's remarks on our own kernels
                    warnings.simplefilter("ignore", cl.CompilerWarning)
                    prg = cl.Program(self.context, source).build(options=list(options))
            except cl.RuntimeError as e:
                raise DeviceError(f"building {' + '.join('cl/' + f for f in files)} with options "
                                  f"{' '.join(options) or '(none)'} failed:\n{e}") from None
            self.build_seconds["+".join(files) + (" " + " ".join(options) if options else "")] = \
                time.perf_counter() - t0
            self._programs[key] = prg
        return self._programs[key]
