"""The machine a bench runs on: peak memory of this process, CPU, versions, git commit."""
from __future__ import annotations

import os
import platform
import subprocess
import sys
from pathlib import Path




# ----------------------------------------------------------------------------- memory

_CLEAR_REFS = Path("/proc/self/clear_refs")
_STATUS = Path("/proc/self/status")


def reset_peak_rss() -> bool:
    """Reset the kernel's peak-RSS counter of this process (Linux); False where impossible."""
    try:
        _CLEAR_REFS.write_text("5")
        return True
    except OSError:
        return False


def peak_rss_bytes() -> int:
    """Peak resident set of this process since the last reset (or since start)."""
    try:
        for line in _STATUS.read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) * 1024
    except OSError:
        pass
    import resource
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return int(peak if sys.platform == "darwin" else peak * 1024)


# ----------------------------------------------------------------------------- machine

def _git_commit() -> str:
    """The commit this tbuffer was installed from (tbuffer/_commit.txt, written by setup.py
    at build time); in a source checkout (tests, PYTHONPATH) the checkout's HEAD; else
    "unknown". Never the HEAD of some other repository the install happens to sit in."""
    from importlib import resources
    try:
        stamp = resources.files("tbuffer").joinpath("_commit.txt").read_text().strip()
        if stamp:
            return stamp
    except (OSError, FileNotFoundError):
        pass
    root = Path(__file__).resolve().parents[2]
    if not ((root / "pyproject.toml").is_file() and (root / ".git").exists()):
        return "unknown"
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root,
                             capture_output=True, text=True, timeout=5)
        return out.stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _version(dist: str) -> str | None:
    from importlib import metadata
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return None


def machine_info(renderer=None) -> dict:
    """The machine the numbers come from (recorded in every result file)."""
    import psutil
    info = {
        "cpu": _cpu_model(),
        "logical_cores": os.cpu_count(),
        "physical_cores": psutil.cpu_count(logical=False),
        "memory_bytes": psutil.virtual_memory().total,
        "os": platform.platform(),
        "python": platform.python_version(),
        "numpy": _version("numpy"), "pyopencl": _version("pyopencl"),
        "embreex": _version("embreex"), "tbuffer": _version("tbuffer"),
        "git_commit": _git_commit(),
        "load_average_start": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
    }
    if renderer is not None:
        d = renderer.device
        info.update(device=renderer.device_name, opencl_platform_version=d.platform.version.strip(),
                    device_compute_units=d.max_compute_units,
                    device_memory_bytes=d.global_mem_size)
    return info
