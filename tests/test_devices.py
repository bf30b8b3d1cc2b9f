"""Device choice (tbuffer/pipeline/devices.py): the order of preference, the probe and its
cache, explicit picks, the messages. The logic runs on stand-in devices everywhere; the
probe itself runs for real on this machine's OpenCL devices."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import warnings

import pytest

from tbuffer.cache import CACHE_ENV
from tbuffer.errors import DeviceError
from tbuffer.pipeline import devices

ATOMICS = "cl_khr_int64_base_atomics cl_khr_int64_extended_atomics cl_khr_fp64"


class FakeDevice:
    def __init__(self, extensions=ATOMICS):
        self.extensions = extensions
        self.version = "OpenCL 3.0"


def fake(index, platform, name, driver="1.0", gpu=False, cpu=True, version=None,
         extensions=ATOMICS):
    return devices.Candidate(index, FakeDevice(extensions), platform,
                             version or f"OpenCL 3.0 {platform}", name, driver, gpu, cpu)


INTEL = fake("0:0", "Intel(R) OpenCL", "AMD EPYC", "2026.22")
SYSTEM_POCL = fake("1:0", "Portable Computing Language", "pthread-haswell-AMD EPYC", "3.1",
                   version="OpenCL 3.0 PoCL 3.1+debian  Linux, LLVM 15.0.6, SLEEF")
WHEEL_POCL = fake("2:0", "Portable Computing Language", "pthread-AMD EPYC", "3.0-rc2",
                  version="OpenCL 3.0 PoCL 3.0-rc2  Linux, Release, LLVM 14.0.6, SLEEF")
GPU = fake("3:0", "NVIDIA CUDA", "NVIDIA H100", "580.1", gpu=True, cpu=False)
ACCELERATOR = fake("4:0", "Some FPGA", "emulator", cpu=False)
MACHINE = [INTEL, SYSTEM_POCL, WHEEL_POCL, GPU, ACCELERATOR]

ZEN5_LOG = ("clBuildProgram failed: BUILD_PROGRAM_FAILURE - clBuildProgram failed: "
            "BUILD_PROGRAM_FAILURE\n\nBuild on <pyopencl.Device 'pthread-AMD EPYC' on 'Portable "
            "Computing Language' at 0x1>:\n\nerror: unknown target CPU 'generic'\nnote: valid "
            "target CPU values are: nocona, core2, znver1, znver2, znver3\n\n(options: -I x)")


@pytest.fixture
def machine(monkeypatch, tmp_path):
    """Stand-in devices, a fresh probe cache, and probes that answer from `verdicts`
    (index -> reason, "" for builds), counting each run."""
    monkeypatch.setenv(CACHE_ENV, str(tmp_path / "cache"))
    state = {"list": list(MACHINE), "verdicts": {}, "runs": [], "loaded_fallback": []}

    def candidates(fallback=True):
        state["loaded_fallback"].append(fallback)
        return state["list"]
    monkeypatch.setattr(devices, "candidates", candidates)
    monkeypatch.setattr(devices, "machine_hint_key", lambda: "machine:test")

    def run_probe(c):
        state["runs"].append(c.index)
        reason = state["verdicts"].get(c.index, "")
        if reason == "hang":
            return devices.ProbeResult(False, "the probe did not finish in 120 s"), False
        return devices.ProbeResult(not reason, reason), True
    monkeypatch.setattr(devices, "run_probe", run_probe)
    return state


def test_order_of_preference_gpu_then_pocl_then_other_cpus():
    ordered, single = devices.select(None, MACHINE)
    assert [c.index for c in ordered] == ["3:0", "1:0", "2:0", "0:0", "4:0"]
    assert not single
    assert [c.index for c in devices.select("cpu", MACHINE)[0]] == ["1:0", "2:0", "0:0"]
    assert [c.index for c in devices.select("gpu", MACHINE)[0]] == ["3:0"]


def test_the_fallback_is_loaded_only_where_the_last_choice_needed_it(machine):
    machine["list"] = [INTEL, WHEEL_POCL]
    devices.choose()                              # no hint yet: every runtime
    devices.choose()                              # the PoCL built: leave Intel's unloaded
    devices.choose("cpu")                         # a named device: every runtime again
    assert machine["loaded_fallback"] == [True, False, True]
    machine["verdicts"] = {"2:0": "its LLVM 14.0.6 does not know this CPU"}
    devices.ProbeCache().path.unlink()
    with pytest.warns(UserWarning):
        assert devices.choose()[0] is INTEL
    devices.choose()
    assert machine["loaded_fallback"][-2:] == [True, True]
    # a wrong hint (the PoCL fails now, the fallback was left out) is dropped for next time
    machine["verdicts"] = {}
    devices.ProbeCache().path.unlink()
    devices.choose()
    machine["list"] = [WHEEL_POCL]
    machine["verdicts"] = {"2:0": "broken since"}
    devices.ProbeCache().path.unlink()
    devices.ProbeCache().put("machine:test", {"fallback": False})
    with pytest.raises(DeviceError):
        devices.choose()
    assert devices.ProbeCache().get("machine:test")["fallback"] is True


def test_specs_by_index_name_and_label():
    assert devices.select("2:0", MACHINE) == ([WHEEL_POCL], True)
    assert devices.select("2", MACHINE) == ([WHEEL_POCL], True)
    assert devices.select("PoCL 3.0", MACHINE) == ([WHEEL_POCL], True)
    assert devices.select("intel(r) opencl", MACHINE) == ([INTEL], True)
    both, single = devices.select("portable", MACHINE)
    assert [c.index for c in both] == ["1:0", "2:0"] and not single
    assert devices.select("9:9", MACHINE) == ([], True)


def test_labels_name_the_runtime():
    assert WHEEL_POCL.label == "pthread-AMD EPYC (PoCL 3.0-rc2, LLVM 14.0.6)"
    assert INTEL.label == "AMD EPYC (Intel(R) OpenCL, driver 2026.22)"


def test_a_failing_device_is_skipped_with_its_reason(machine):
    machine["list"] = [INTEL, WHEEL_POCL]
    machine["verdicts"] = {"2:0": "its LLVM 14.0.6 does not know this CPU (AMD EPYC, family 26)"}
    with pytest.warns(UserWarning, match="does not know this CPU"):
        chosen, tried = devices.choose()
    assert chosen is INTEL
    assert [(c.index, r.reason) for c, r in tried] == [("2:0", machine["verdicts"]["2:0"])]
    # the second start reads the cache: no probe, no warning
    machine["runs"].clear()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        chosen, tried = devices.choose()
    assert chosen is INTEL and machine["runs"] == [] and tried[0][1].cached


def test_pocl_that_builds_is_never_shadowed_by_the_fallback(machine):
    chosen, tried = devices.choose("cpu")
    assert chosen is SYSTEM_POCL and tried == []
    assert machine["runs"] == ["1:0"]            # the first that builds ends the search


def test_an_explicit_pick_that_cannot_build_is_an_error(machine):
    machine["verdicts"] = {"2:0": "its compiler fails on the probe kernel: boom"}
    for spec in ("2:0", "PoCL 3.0", "pthread-AMD EPYC"):
        with pytest.raises(DeviceError) as e:
            devices.choose(spec)
        text = str(e.value)
        assert "pthread-AMD EPYC (PoCL 3.0-rc2" in text and "boom" in text
        assert "\n" not in text and "Intel" in text    # the remedies, on one line
    with pytest.raises(DeviceError, match="no OpenCL device matches '7:0'"):
        devices.choose("7:0")


def test_a_device_without_64_bit_atomics_fails_before_any_probe(machine):
    weak = fake("5:0", "Portable Computing Language", "pthread-tiny", extensions="cl_khr_fp64")
    machine["list"] = [weak, INTEL]
    with pytest.warns(UserWarning):
        chosen, tried = devices.choose()
    assert chosen is INTEL and "cl_khr_int64_extended_atomics" in tried[0][1].reason
    assert machine["runs"] == [INTEL.index]


def test_nothing_builds_one_paragraph_with_the_remedies_in_order(machine):
    machine["list"] = [WHEEL_POCL]
    machine["verdicts"] = {"2:0": devices.build_failure_reason(ZEN5_LOG, WHEEL_POCL)}
    with pytest.raises(DeviceError) as e:
        devices.choose()
    text = str(e.value)
    assert "\n" not in text
    assert "[2:0] pthread-AMD EPYC (PoCL 3.0-rc2, LLVM 14.0.6): its LLVM 14.0.6 does not " \
           "know this CPU" in text
    order = [text.index(s) for s in ("pocl-opencl-icd", "tbuffer[intel-cpu]", "--device")]
    assert order == sorted(order)


def test_the_cache_is_keyed_on_driver_and_cpu(machine, monkeypatch):
    machine["list"] = [WHEEL_POCL]
    devices.choose()
    devices.choose()
    assert machine["runs"] == ["2:0"]
    upgraded = fake("2:0", WHEEL_POCL.platform_name, WHEEL_POCL.name, "3.1",
                    version=WHEEL_POCL.platform_version)
    machine["list"] = [upgraded]
    devices.choose()
    assert machine["runs"] == ["2:0", "2:0"]     # a new driver probes again
    monkeypatch.setattr(devices, "cpu_identity", lambda: "AuthenticAMD family 26 model 2")
    devices.choose()
    assert machine["runs"] == ["2:0", "2:0", "2:0"]   # ... and so does another CPU


def test_a_hang_is_not_cached_and_a_broken_cache_is_ignored(machine):
    machine["list"] = [WHEEL_POCL, INTEL]
    machine["verdicts"] = {"2:0": "hang"}
    with pytest.warns(UserWarning, match="did not finish"):
        devices.choose()
    with pytest.warns(UserWarning, match="did not finish"):
        devices.choose()
    assert machine["runs"] == ["2:0", "0:0", "2:0"]
    cache = devices.ProbeCache().path
    cache.write_text("{not json")
    machine["verdicts"] = {}
    assert devices.choose()[0] is WHEEL_POCL
    assert json.loads(cache.read_text())              # rewritten whole


def test_build_failure_reasons_in_a_phrase():
    assert devices.build_failure_reason(ZEN5_LOG, WHEEL_POCL).startswith(
        "its LLVM 14.0.6 does not know this CPU (")
    log = ("clBuildProgram failed: BUILD_PROGRAM_FAILURE\n\nBuild on <pyopencl.Device 'x'>:\n\n"
           "<built-in>:1:10: fatal error: '/usr/share/pocl/include/pocl_types.h' file not found\n"
           "1 error generated.\n\n(options: -I /x)")
    assert devices.build_failure_reason(log, WHEEL_POCL) == \
        "its compiler fails on the probe kernel: 'pocl_types.h' file not found"
    log = "clBuildProgram failed: INVALID_BUILD_OPTIONS\n\nBuild on <d>:\n\nInvalid build option: -x\n"
    assert devices.build_failure_reason(log, WHEEL_POCL) == \
        "its compiler fails on the probe kernel: Invalid build option: -x"


# ----------------------------------------------------------------------------- real devices

def real_candidates():
    try:
        return devices.candidates()
    except DeviceError:
        return []


@pytest.fixture(scope="module")
def real_probe_cache(tmp_path_factory):
    """One probe cache for the real-device tests below, empty at the first: a real probe is
    a child process (~1.3 CPU-seconds), and the second test needs no probe the first ran."""
    return tmp_path_factory.mktemp("probe_cache")


def test_the_real_probe_passes_on_the_chosen_device(real_probe_cache, monkeypatch):
    """The real probe's child process, as choose() runs it (the cache is empty): it passes
    on the device chosen, and its verdict is cached under that device's label."""
    monkeypatch.setenv(CACHE_ENV, str(real_probe_cache))
    assert not (real_probe_cache / "devices.json").exists()
    runs = {}
    real_run_probe = devices.run_probe

    def recording(c):
        runs[c.index] = real_run_probe(c)
        return runs[c.index]
    monkeypatch.setattr(devices, "run_probe", recording)
    chosen, _ = devices.choose()
    result, verdict = runs[chosen.index]
    assert result.ok and verdict, result.reason
    assert any(chosen.label in str(v) for v in json.loads(
        (real_probe_cache / "devices.json").read_text()).values())


def test_pocl_is_chosen_wherever_one_builds(real_probe_cache, monkeypatch):
    """Probed up to the first PoCL that builds (any(): the one the test above chose, whose
    verdict is cached; a second PoCL's probe is a child process, ~1.5 s, that the claim
    does not need)."""
    monkeypatch.setenv(CACHE_ENV, str(real_probe_cache))
    found = real_candidates()
    if any(c.is_gpu for c in found):
        pytest.skip("a GPU is preferred on this machine")
    if not any(c.is_pocl and c.is_cpu and devices.probe(c).ok for c in found):
        pytest.skip("no PoCL builds on this machine")
    assert devices.choose()[0].is_pocl


@pytest.mark.slow
def test_a_real_pocl_build_failure_is_skipped(tmp_path, monkeypatch):
    """PoCL refuses unknown build options (POCL_EXTRA_BUILD_FLAGS): a real failed build of the
    real runtime. Every PoCL then fails; the choice skips each with its reason and falls back
    to a non-PoCL device where one builds, else gives the one-paragraph error. (The choice
    runs in this process: each probe is a child process, which reads the flags.)"""
    monkeypatch.setenv("POCL_EXTRA_BUILD_FLAGS", "-target-cpu generic")
    monkeypatch.setenv(CACHE_ENV, str(tmp_path))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            c, tried = devices.choose()
            line = f"CHOSE {c.is_pocl} {[r.reason for _, r in tried]}"
        except DeviceError as e:
            line = f"ERROR {e}"
    poclish = [c for c in real_candidates() if c.is_pocl]
    if not poclish:
        pytest.skip("no PoCL on this machine")
    assert "Invalid build option: -target-cpu" in line
    if line.startswith("CHOSE"):
        assert line.startswith("CHOSE False")
    else:
        assert "what to try" in line.lower()


@pytest.mark.slow
def test_info_lists_every_device_with_its_probe(tmp_path):
    env = dict(os.environ, **{CACHE_ENV: str(tmp_path)})
    out = subprocess.run([sys.executable, "-m", "tbuffer.tools.cli", "info"],
                         capture_output=True, text=True, env=env, timeout=600)
    assert out.returncode == 0, out.stderr
    rows = [line for line in out.stdout.splitlines() if line[2:3] == "["]
    assert len(rows) >= len(real_candidates())   # (this process may not load every runtime)
    assert sum(line.startswith("*") for line in rows) == 1
    assert all(line.endswith("builds") or "| fails: " in line for line in rows)
    assert "using: [" in out.stdout


@pytest.mark.slow
def test_render_on_an_explicit_device_that_cannot_build_is_one_line_and_no_file(tmp_path):
    pocl = [c for c in real_candidates() if c.is_pocl]
    if not pocl:
        pytest.skip("no PoCL on this machine")
    env = dict(os.environ, POCL_EXTRA_BUILD_FLAGS="-target-cpu generic",
               **{CACHE_ENV: str(tmp_path / "cache")})
    out_file = tmp_path / "x.exr"
    out = subprocess.run([sys.executable, "-m", "tbuffer.tools.cli", "render", "teapot",
                          "-o", str(out_file), "--device", pocl[0].label],
                         capture_output=True, text=True, env=env, timeout=300)
    assert out.returncode == 2
    lines = [line for line in out.stderr.splitlines() if line.startswith("error:")]
    assert len(lines) == 1 and "Traceback" not in out.stderr
    assert f"the OpenCL device '{pocl[0].label}' cannot run the T-Buffer's kernels" in lines[0]
    assert "Invalid build option" in lines[0] and not out_file.exists()
