"""Property-based fuzzing of every input surface (issue 29, item 1; tests/fuzzing.py):
each case gives an image or one clear TBufferError, never another exception, a warning,
NaN or inf in RGB, or a stray file. Seeded (derandomized): the same cases every run."""
from __future__ import annotations

import os
import subprocess
import sys
import warnings
from pathlib import Path

import pytest

import fuzzing
from conftest import run_main

REPO = Path(__file__).resolve().parents[1]


def test_fuzz_quick_seeded_run(renderer, tracer):
    """150 cases of every kind (~10 s): the quick tier's share."""
    seen = []
    fuzzing.fuzz(150, on_case=lambda case, outcome: seen.append((case.kind, outcome)),
                 renderers={"tbuffer": renderer, "raytrace": tracer})
    kinds = {k for k, _ in seen}
    assert kinds >= {"scene", "clean", "toml_text", "mesh", "texture", "job"}, kinds
    assert any(o == "image" for _, o in seen) and any(o.startswith("error") for _, o in seen)


@pytest.mark.slow
@pytest.mark.parametrize("part", [pytest.param(k, marks=pytest.mark.xdist_group(f"fuzz-{k}"))
                                  for k in range(4)])
def test_fuzz_long_seeded_run(part, renderer, tracer):
    """2500 cases in four seeded parts of 625 (15-50 CPU-seconds each: a part with Doppler
    textures fits many palettes; under pytest-xdist the parts run on both cores): other
    cases than the quick run's."""
    seen = []
    fuzzing.fuzz(625, on_case=lambda case, outcome: seen.append(outcome), seed=part,
                 renderers={"tbuffer": renderer, "raytrace": tracer})
    assert len(seen) == 625 and sum(o == "image" for o in seen) > 25


def test_the_property_catches_what_it_should(tmp_path):
    """The checker fails a case on a numpy warning, NaN in RGB, and a stray file."""
    import numpy as np
    import tbuffer
    scene = tbuffer.load_scene("spheres", width=4, height=4)
    rgb = np.zeros((4, 4, 3), np.float32)
    rgb[0, 0, 0] = np.nan
    bad = tbuffer.Image(rgb=rgb, t=np.full((4, 4), -np.inf, np.float32),
                        z=np.full((4, 4), np.inf, np.float32),
                        prim_id=np.full((4, 4), 0xFFFFFFFF, np.uint32),
                        obj_id=np.full((4, 4), 0xFFFFFFFF, np.uint32))
    with pytest.raises(fuzzing.FuzzFailure, match="NaN or inf values in RGB"):
        fuzzing.check_image(bad, scene)
    with pytest.raises(fuzzing.FuzzFailure, match="RuntimeWarning"):
        case = fuzzing.Case("scene", {"scene.toml": b"x = 1\n"})
        orig = fuzzing._run_scene
        try:
            fuzzing._run_scene = lambda *a: str(np.float32(1e38) * np.float32(10))
            fuzzing.check_case(case)
        finally:
            fuzzing._run_scene = orig
    case = fuzzing.Case("scene", {"scene.toml": b""})
    orig = fuzzing._run_scene
    try:
        fuzzing._run_scene = lambda c, p, folder: (folder / "stray.tmp").write_text("") and "image"
        with pytest.raises(fuzzing.FuzzFailure, match="files left in the folder"):
            fuzzing.check_case(case)
    finally:
        fuzzing._run_scene = orig


# (command, the file's bytes, file name, in a real subprocess); the bytes are a seed file
# cut short, taken when the test runs (the seed files cost seconds to make: not at collection)
CLI_CASES = [
    ("render", lambda: fuzzing.seed_files("mesh")["mesh.obj"][:200], "input.obj", True),
    ("raytrace", lambda: b"\x89PNG\r\n\x1a\n" + bytes(40), "input.png", False),
    ("render", lambda: fuzzing.seed_files("texture")["tex.exr"][:300], "input.exr", False),
    ("raytrace", lambda: fuzzing.seed_files("mesh")["mesh.glb"][:900], "input.glb", False),
]


@pytest.mark.slow
@pytest.mark.parametrize("command, data, name, subprocess_", CLI_CASES,
                         ids=[f"{c[0]}-{c[2]}" for c in CLI_CASES])
def test_fuzzed_files_through_the_cli(tmp_path, monkeypatch, capsys, command, data, name,
                                      subprocess_):
    """Truncated and corrupt files through `tbuffer render|raytrace`: exit 0 with the image,
    or exit 2 with one line; no traceback, no other file. One case runs the real command
    (`python -W error::RuntimeWarning -m tbuffer.tools.cli`); the others call the CLI's
    main in process, RuntimeWarnings as errors (an exception other than the CLI's exit
    fails the test as a traceback would)."""
    (tmp_path / name).write_bytes(data())
    key = "texture" if name.endswith((".png", ".exr")) else "path"
    shape = "sphere" if key == "texture" else "mesh"
    (tmp_path / "s.toml").write_text(
        f'[camera]\nposition = [0.0, 0.0, 5.0]\nwidth = 8\nheight = 8\n'
        f'[[objects]]\nshape = "{shape}"\n{key} = "{name}"\n')
    if subprocess_:
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(
            p for p in (str(REPO), os.environ.get("PYTHONPATH")) if p))
        r = subprocess.run([sys.executable, "-W", "error::RuntimeWarning", "-m",
                            "tbuffer.tools.cli", command, "s.toml", "-o", "out.exr"],
                           cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
        code, stderr = r.returncode, r.stderr
    else:
        monkeypatch.chdir(tmp_path)
        with warnings.catch_warnings():
            warnings.simplefilter("error", RuntimeWarning)
            code = run_main(command, "s.toml", "-o", "out.exr")
        stderr = capsys.readouterr().err
    assert "Traceback" not in stderr, stderr
    files = sorted(p.name for p in tmp_path.iterdir())
    if code == 0:
        assert files == sorted([name, "s.toml", "out.exr"])
    else:
        assert code == 2 and len(stderr.strip().splitlines()) == 1, stderr
        assert "s.toml: object 0 (" in stderr, stderr
        assert files == sorted([name, "s.toml"])
