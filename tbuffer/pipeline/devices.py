"""Which OpenCL device the T-Buffer runs on.

Every device is tried with a probe (cl/probe.cl: 64-bit atom_max, float16 lanes, the build
options of our kernels, then the renderer's own programs), built and run in a child process
so that a driver that crashes or hangs costs only its own device. Devices are tried in order of preference, GPUs first, then
PoCL on the CPU, then other CPU runtimes (Intel's, the pip fallback), and the first whose
probe builds and gives the right answer is used. Each result is cached under the device's
identity (platform, device and driver versions, and the CPU), so a later start probes nothing
and a new driver or CPU probes again.

Intel's OpenCL CPU runtime from PyPI (the `intel-cpu` extra) ships an .icd that names a path
that does not exist; register_fallback() hands its library to the ICD loader instead
(OCL_ICD_FILENAMES, which adds to /etc/OpenCL/vendors and pyopencl's own PoCL).
"""
from __future__ import annotations

import ctypes
import hashlib
import json
import os
import re
import subprocess
import sys
import time
import warnings
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

from ..cache import JsonStore
from ..errors import DeviceError
from .opencl import BUILD_FLAGS, PORTABLE_ENV, kernel_dir, missing_extensions, python_signal_handlers

PROBE_ITEMS = 64
PROBE_TIMEOUT_S = 120.0          # a first build on a loaded machine; a hang costs this once
FALLBACK_ENV = "TBUFFER_OPENCL_FALLBACK"   # "0": do not register Intel's pip runtime
FALLBACK_EXTRA = "pip install 'tbuffer[intel-cpu]'"
# Intel's runtime needs these beside it; its RUNPATH ($ORIGIN) finds them when pip put them in
# the same lib/ folder, and otherwise they are preloaded (RTLD_GLOBAL) before the loader runs.
FALLBACK_LIBRARIES = (("intel-cmplr-lib-rt", ("libimf.so", "libsvml.so", "libirng.so", "libintlc.so.5")),
                      ("tbb", ("libtbb.so.12",)))


# ----------------------------------------------------------------------------- the fallback

_fallback_state: str | None = None   # register_fallback's one line, once decided
_fallback_registered = False     # this process handed Intel's pip runtime to the loader
_loader_started = False          # this process has listed the platforms (the loader is fixed)


def _distribution_file(distribution: str, name: str) -> Path | None:
    """Installed file `name` (a basename) of a pip distribution, or None."""
    from importlib import metadata
    try:
        files = metadata.distribution(distribution).files or ()
    except metadata.PackageNotFoundError:
        return None
    for f in files:
        if f.name == name:
            path = Path(f.locate()).resolve()
            if path.is_file():
                return path
    return None


def _vendor_icds() -> list[Path]:
    folder = Path(os.environ.get("OCL_ICD_VENDORS") or "/etc/OpenCL/vendors")
    try:
        return sorted(folder.glob("*.icd")) if folder.is_dir() else []
    except OSError:
        return []


def register_fallback() -> str:
    """Hands Intel's pip-installed CPU runtime to the ICD loader, once per process and before
    its first OpenCL call. Returns one line saying what happened (for tbuffer info)."""
    global _fallback_state, _fallback_registered
    if _fallback_state is not None:
        return _fallback_state
    if _loader_started:
        return "Intel CPU runtime (pip): not loaded (this process listed its devices without it)"
    if os.environ.get(FALLBACK_ENV) == "0":
        _fallback_state = f"Intel CPU runtime (pip): not registered ({FALLBACK_ENV}=0)"
    elif (library := _distribution_file("intel-opencl-rt", "libintelocl.so")) is None:
        _fallback_state = f"Intel CPU runtime (pip): not installed ({FALLBACK_EXTRA} adds it)"
    elif any("libintelocl" in _read(icd) for icd in _vendor_icds()):
        _fallback_state = "Intel CPU runtime: registered by the system (/etc/OpenCL/vendors)"
    else:
        for distribution, names in FALLBACK_LIBRARIES:
            for name in names:
                path = _distribution_file(distribution, name)
                if path is not None and path.parent != library.parent:
                    ctypes.CDLL(str(path), mode=ctypes.RTLD_GLOBAL)
        listed = [p for p in os.environ.get("OCL_ICD_FILENAMES", "").split(":") if p]
        if str(library) not in listed:
            os.environ["OCL_ICD_FILENAMES"] = ":".join(listed + [str(library)])
        _fallback_state = f"Intel CPU runtime (pip): registered ({library})"
        _fallback_registered = True
    return _fallback_state


def _read(path: Path) -> str:
    try:
        return path.read_text(errors="replace")
    except OSError:
        return ""


# ----------------------------------------------------------------------------- candidates

@dataclass
class Candidate:
    """One OpenCL device as `tbuffer info` lists it."""
    index: str                   # "platform:device", as --device and PYOPENCL_CTX take it
    device: object               # pyopencl.Device
    platform_name: str
    platform_version: str
    name: str
    driver: str
    is_gpu: bool
    is_cpu: bool

    @property
    def is_pocl(self) -> bool:
        return is_pocl_platform(self.platform_name)

    @property
    def is_fallback(self) -> bool:
        """Intel's CPU runtime (the pip fallback, or a system install of it)."""
        return self.is_cpu and self.platform_name == "Intel(R) OpenCL"

    @property
    def label(self) -> str:
        return describe(self.platform_name, self.platform_version, self.name, self.driver)

    def preference(self) -> tuple:
        """Sort key: GPUs, then PoCL on the CPU, then other CPU runtimes, then the rest; the
        ICD loader's order within each."""
        rank = 0 if self.is_gpu else 1 if (self.is_cpu and self.is_pocl) else 2 if self.is_cpu else 3
        p, d = (int(x) for x in self.index.split(":"))
        return rank, p, d

    def identity(self) -> str:
        """What the probe's result depends on: the device, its driver and the CPU."""
        return "|".join([self.platform_name, self.platform_version, self.name, self.driver,
                         str(self.device.version).strip(), cpu_identity(), probe_source_hash()])


def is_pocl_platform(platform_name: str) -> bool:
    return "portable computing language" in platform_name.lower()


def describe(platform_name: str, platform_version: str, name: str, driver: str) -> str:
    """'pthread-AMD EPYC (PoCL 3.0-rc2, LLVM 14.0.6)': a device and its runtime, for messages,
    tbuffer info and the benchmarks."""
    if is_pocl_platform(platform_name):
        pocl = re.search(r"PoCL (\S+)", platform_version)
        llvm = re.search(r"LLVM (\S+)", platform_version)
        runtime = ", ".join(x for x in (pocl and f"PoCL {pocl.group(1)}",
                                        llvm and f"LLVM {llvm.group(1).rstrip(',')}") if x)
    else:
        runtime = f"{platform_name}, driver {driver}"
    return f"{name} ({runtime or platform_name})"


def device_label(device) -> str:
    """describe() of a pyopencl.Device."""
    return describe(device.platform.name.strip(), device.platform.version.strip(),
                    device.name.strip(), device.driver_version.strip())


def candidates(fallback: bool = True) -> list[Candidate]:
    """Every OpenCL device of every platform, in the loader's order (with fallback False,
    and the loader not yet started, without Intel's pip runtime)."""
    global _loader_started
    if fallback:
        register_fallback()
    import pyopencl as cl
    try:
        platforms = cl.get_platforms()
    except cl.Error as e:
        raise DeviceError(f"no OpenCL platform found ({e}); {REMEDIES}") from None
    _loader_started = True
    out = []
    for pi, p in enumerate(platforms):
        try:
            devices = p.get_devices()
        except cl.Error:                  # a platform with no devices
            continue
        for di, d in enumerate(devices):
            out.append(Candidate(f"{pi}:{di}", d, p.name.strip(), p.version.strip(),
                                 d.name.strip(), d.driver_version.strip(),
                                 bool(d.type & cl.device_type.GPU),
                                 bool(d.type & cl.device_type.CPU)))
    return out


@lru_cache(maxsize=None)         # (read once a process: every identity and the hint use it)
def cpu_identity() -> str:
    """The host CPU as a compiler sees it: vendor, family, model, name and feature flags."""
    try:
        text = Path("/proc/cpuinfo").read_text().split("\n\n")[0]
    except OSError:
        import platform
        return platform.processor() or platform.machine()
    fields = dict(line.split(":", 1) for line in text.splitlines() if ":" in line)
    fields = {k.strip(): v.strip() for k, v in fields.items()}
    flags = hashlib.sha256(fields.get("flags", "").encode()).hexdigest()[:12]
    return (f"{fields.get('vendor_id', '?')} family {fields.get('cpu family', '?')} model "
            f"{fields.get('model', '?')} {fields.get('model name', '?')} flags {flags}")


def cpu_description() -> str:
    """'AMD EPYC, family 26' for messages."""
    m = re.match(r"(\S+) family (\S+) model \S+ (.*) flags", cpu_identity())
    return f"{m.group(3)}, family {m.group(2)}" if m else cpu_identity()


def probe_source_hash() -> str:
    """Of every kernel source (the probe builds the renderer's programs too) and the build
    options' switches: an edited kernel is probed again."""
    return _sources_hash(" ".join(BUILD_FLAGS) + os.environ.get(PORTABLE_ENV, ""))


@lru_cache(maxsize=None)         # (the sources are read once a process, not per candidate)
def _sources_hash(options: str) -> str:
    digest = hashlib.sha256(options.encode())
    for path in sorted(kernel_dir().glob("*.[ch]*")):
        digest.update(path.name.encode() + path.read_bytes())
    return digest.hexdigest()[:12]


# ----------------------------------------------------------------------------- the probe

@dataclass
class ProbeResult:
    ok: bool
    reason: str = ""             # why not, in a phrase ("" when it builds)
    seconds: float = 0.0
    cached: bool = False


def probe(candidate: Candidate, use_cache: bool = True) -> ProbeResult:
    """Whether the T-Buffer's kernels can run on `candidate`: the cached answer for its
    identity, else a probe build and run in a child process (its answer then cached)."""
    missing = missing_extensions(candidate.device)
    if missing:
        return ProbeResult(False, "lacks " + ", ".join(missing))
    key = hashlib.sha256(candidate.identity().encode()).hexdigest()[:24]
    cache = ProbeCache()
    if use_cache:
        hit = cache.get(key)
        if hit is not None and isinstance(hit.get("ok"), bool):
            return ProbeResult(hit["ok"], str(hit.get("reason", "")), 0.0, cached=True)
    result, verdict = run_probe(candidate)
    if verdict:                  # not a hang (maybe load) nor a child that could not start
        cache.put(key, {"ok": result.ok, "reason": result.reason, "device": candidate.label})
    return result


def run_probe(candidate: Candidate) -> tuple[ProbeResult, bool]:
    """The probe in a child process: its result, and whether that is the device's verdict
    (a JSON answer or a crash) rather than a time-out or a child that could not run."""
    t0 = time.perf_counter()
    package_root = str(Path(__file__).resolve().parents[2])    # the child imports this tbuffer
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        p for p in (package_root, os.environ.get("PYTHONPATH")) if p))
    if not _fallback_registered:
        env[FALLBACK_ENV] = "0"          # the child lists the devices this process lists
    cmd = [sys.executable, "-m", "tbuffer.pipeline.probe", candidate.index, candidate.identity()]
    try:
        out = subprocess.run(cmd, capture_output=True, text=True, timeout=PROBE_TIMEOUT_S,
                             stdin=subprocess.DEVNULL, env=env)
    except subprocess.TimeoutExpired:
        return ProbeResult(False, f"the probe did not finish in {PROBE_TIMEOUT_S:.0f} s",
                           time.perf_counter() - t0), False
    seconds = time.perf_counter() - t0
    lines = out.stdout.strip().splitlines()
    try:
        answer = json.loads(lines[-1])
    except (IndexError, ValueError):
        if out.returncode < 0:
            return ProbeResult(False, f"the probe crashed (signal {-out.returncode})", seconds), True
        tail = (out.stderr.strip().splitlines() or ["no output"])[-1]
        return ProbeResult(False, f"the probe failed: {tail[:160]}", seconds), False
    return ProbeResult(answer["ok"], answer.get("reason", ""), seconds), answer.get("verdict", True)


def build_failure_reason(log: str, candidate: Candidate, what: str = "the probe kernel") -> str:
    """The build log of `what` in a phrase, for the messages and tbuffer info."""
    if "unknown target CPU" in log:
        llvm = re.search(r"LLVM (\S+)", candidate.platform_version)
        version = f" {llvm.group(1).rstrip(',')}" if llvm else ""
        return f"its LLVM{version} does not know this CPU ({cpu_description()})"
    # pyopencl's message: "clBuildProgram failed: ...", "Build on <device>:", the build log,
    # "(options: ...)"; the log's last error line says it best, else its first line
    body = log.split(">:", 1)[-1].split("(options:", 1)[0]
    lines = [line.strip() for line in body.splitlines() if line.strip()] or [log.strip()]
    errors = ([line for line in lines if "error:" in line.lower()]
              or [line for line in lines if "error" in line.lower()])
    detail = errors[-1] if errors else lines[0]
    detail = re.sub(r"^.*?error:\s*(<built-in>:\d+:\d+:\s*)?", "", detail)
    detail = re.sub(r"'(/[^']*/)([^'/]+)'", r"'\2'", detail)      # a path: its file name
    return f"its compiler fails on {what}: {detail[:160]}"


class ProbeCache(JsonStore):
    """devices.json in the cache folder (tbuffer/cache.py): {identity hash: {ok, reason,
    device}}."""

    def __init__(self):
        super().__init__("devices")

    def get(self, key: str) -> dict | None:
        hit = super().get(key)
        return hit if isinstance(hit, dict) else None


# ----------------------------------------------------------------------------- the choice

REMEDY_LIST = ("(1) your distribution's PoCL, which the loader finds by itself (Debian and "
               "Ubuntu: `apt-get install pocl-opencl-icd`; Fedora: `dnf install pocl`); (2) "
               "Intel's OpenCL CPU runtime, which also runs on AMD CPUs: "
               f"`{FALLBACK_EXTRA}` (Intel's EULA); (3) a GPU's own OpenCL driver, or another "
               "device with --device or PYOPENCL_CTX ('tbuffer info' lists them and why each "
               "fails)")
REMEDIES = "what to try, in this order: " + REMEDY_LIST


def select(spec: str | None, all_candidates: list[Candidate]) -> tuple[list[Candidate], bool]:
    """The devices `spec` allows, in order of preference, and whether it named exactly one.
    spec: None (any), "cpu" or "gpu", "P:D" indices, or a substring of a device's name, its
    platform's name or its label ("PoCL 3.0", "Intel(R) OpenCL")."""
    ordered = sorted(all_candidates, key=Candidate.preference)
    if spec is None:
        return ordered, False
    text = spec.strip().lower()
    if text in ("cpu", "gpu"):
        return [c for c in ordered if (c.is_gpu if text == "gpu" else c.is_cpu)], False
    if re.fullmatch(r"\d+(:\d+)?", text):
        pi, _, di = text.partition(":")
        index = f"{int(pi)}:{int(di or 0)}"
        return [c for c in ordered if c.index == index], True
    matches = [c for c in ordered if any(text in x.lower() for x in (c.name, c.platform_name, c.label))]
    return matches, len(matches) == 1


def choose(spec: str | None = None) -> tuple[Candidate, list[tuple[Candidate, ProbeResult]]]:
    """The device to render on: the most preferred one `spec` allows whose probe passes.
    Returns it and the devices tried before it, with why each failed. Raises DeviceError
    with every device tried and the remedies when none passes."""
    # Loading Intel's runtime costs a start ~0.1 s: skipped where this machine's last
    # automatic choice did not need it (the hint's key changes with the CPU and the drivers)
    cache, hint = ProbeCache(), machine_hint_key()
    lean = spec is None and (cache.get(hint) or {}).get("fallback") is False
    found = candidates(fallback=not lean)
    if not found:
        raise DeviceError(f"no OpenCL device found; {REMEDIES}")
    pool, single = select(spec, found)
    if not pool:
        raise DeviceError(f"no OpenCL device matches {spec!r}; 'tbuffer info' lists them")
    tried = []
    for candidate in pool:
        result = probe(candidate)
        if result.ok:
            fresh = [f"{c.label}: {r.reason}" for c, r in tried if not r.cached]
            if fresh:            # said once: later starts read the cache ('tbuffer info')
                warnings.warn(f"using {candidate.label}, since " + "; ".join(fresh), stacklevel=2)
            if spec is None:
                cache.put(hint, {"fallback": candidate.is_fallback, "device": candidate.label})
            return candidate, tried
        tried.append((candidate, result))
    if lean:                     # the hint was wrong: the next start loads the fallback too
        cache.put(hint, {"fallback": True, "device": None})
    raise DeviceError(no_device_message(tried, spec, single))


def machine_hint_key() -> str:
    """What the automatic choice depends on besides the devices: the CPU, the system's .icd
    files, the loader's variables and the pyopencl wheel's own PoCL."""
    import pyopencl
    parts = [cpu_identity(), probe_source_hash(), getattr(pyopencl, "VERSION_TEXT", "")]
    parts += [f"{icd}={_read(icd)}" for icd in _vendor_icds()]
    icd_files = [p for p in os.environ.get("OCL_ICD_FILENAMES", "").split(":")
                 if "libintelocl" not in p]          # (not what register_fallback adds)
    parts += [f"{k}={os.environ.get(k, '')}" for k in
              ("OCL_ICD_VENDORS", "OPENCL_VENDOR_PATH", "POCL_DEVICES", FALLBACK_ENV)]
    parts.append(":".join(icd_files))
    return "machine:" + hashlib.sha256("|".join(parts).encode()).hexdigest()[:24]


def no_device_message(tried: list[tuple[Candidate, ProbeResult]], spec: str | None,
                      single: bool) -> str:
    """One paragraph: what was tried, why each failed, and the remedies."""
    reasons = "; ".join(f"[{c.index}] {c.label}: {r.reason}" for c, r in tried)
    if single:
        return (f"the OpenCL device {spec!r} cannot run the T-Buffer's kernels ({reasons}); "
                f"leave out --device and PYOPENCL_CTX to use the first device that can, or "
                + REMEDY_LIST)
    which = "no OpenCL device" if spec is None else f"no OpenCL device matching {spec!r}"
    return (f"{which} on this machine can run the T-Buffer's kernels. Tried: {reasons}. "
            f"What to try, in this order: {REMEDY_LIST}.")


def create_context(device: str | None = None):
    """Context on `device` (see devices.select: "P:D" indices, "cpu", "gpu" or a name
    substring; default PYOPENCL_CTX if set), else on the most preferred device whose probe
    passes (devices.choose). Returns (context, the devices tried and skipped before it)."""
    import pyopencl as cl
    spec = device if device is not None else os.environ.get("PYOPENCL_CTX") or None
    chosen, skipped = choose(spec)
    try:
        with python_signal_handlers():
            return cl.Context([chosen.device]), skipped
    except cl.Error as e:
        raise DeviceError(f"cannot open OpenCL device {chosen.label}: {e}") from None
