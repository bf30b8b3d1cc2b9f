"""Kernel sources: assembled with #line directives, so a build error names cl/FILE:LINE."""
from __future__ import annotations

import shutil

import pytest

from tbuffer.errors import DeviceError
from tbuffer.pipeline import opencl


@pytest.fixture
def planted_kernels(tmp_path, monkeypatch):
    """A copy of cl/ with a syntax error planted on line 57 of tb_spectral.h."""
    shutil.copytree(opencl.kernel_dir(), tmp_path / "cl")
    header = tmp_path / "cl" / "tb_spectral.h"
    lines = header.read_text().splitlines()
    lines[56] = "this is not OpenCL;"
    header.write_text("\n".join(lines) + "\n")
    monkeypatch.setattr(opencl, "kernel_dir", lambda: tmp_path / "cl")
    opencl.kernel_source.cache_clear()
    yield
    opencl.kernel_source.cache_clear()


def test_build_error_names_the_header_and_line(renderer, planted_kernels):
    programs = opencl.ProgramCache(renderer.context)
    with pytest.raises(DeviceError) as err:
        programs.program("resolve.cl", ("-DTB_DOPPLER=1",))
    assert "cl/tb_spectral.h:57" in str(err.value)


def test_line_directives_map_every_line_back():
    """Each line of the assembled source is the line its #line directive points to."""
    source = opencl.kernel_source("resolve.cl").splitlines()
    file, number, checked = None, 0, 0
    for line in source:
        if line.startswith("#line "):
            _, n, name = line.split(maxsplit=2)
            file, number = name.strip('"').removeprefix("cl/"), int(n)
            continue
        original = (opencl.kernel_dir() / file).read_text().splitlines()
        expected = original[number - 1]
        assert line == ("" if opencl.INCLUDE.fullmatch(expected) else expected), (file, number)
        number += 1
        checked += 1
    assert checked > 300


class _Device:
    name = "Toy GPU "

    def __init__(self, extensions):
        self.extensions = " ".join(extensions)


def test_device_without_64_bit_atomics_is_named_in_one_line():
    with pytest.raises(DeviceError) as err:
        opencl.check_device(_Device(["cl_khr_fp64", "cl_khr_int64_base_atomics"]))
    message = str(err.value)
    assert "Toy GPU" in message and "cl_khr_int64_extended_atomics" in message
    assert "\n" not in message


def test_precision_is_recorded(renderer):
    atomics = ["cl_khr_int64_base_atomics", "cl_khr_int64_extended_atomics"]
    assert opencl.check_device(_Device(atomics)) == "fp32"
    assert opencl.check_device(_Device(atomics + ["cl_khr_fp64"])) == "fp64"
    import tbuffer
    img = renderer.render(tbuffer.load_scene("teapot", width=32, height=32))
    assert img.info["precision"] == renderer.precision in ("fp64", "fp32")
