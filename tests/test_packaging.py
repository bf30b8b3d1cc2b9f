"""`pip install .` (not only editable) ships the kernels from cl/ and finds them at run time,
and the viewer's page."""
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow   # builds and installs a wheel in subprocesses

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def wheel(tmp_path_factory):
    out = tmp_path_factory.mktemp("wheel")
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
                        "-q", "-w", str(out), str(ROOT)], capture_output=True, text=True)
    if r.returncode != 0:
        pytest.fail(f"building the wheel failed:\n{r.stderr}")
    return next(out.glob("tbuffer-*.whl"))


def test_wheel_contains_kernels_scenes_and_data(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    for k in ("clusters.cl", "triangles.cl", "binning.cl", "raster.cl", "resolve.cl",
              "tb_preview.h", "shadow_window.cl", "shadow_bin.cl", "layout_check.cl", "tb_types.h",
              "tb_relativity.h", "tb_shadow.h", "tb_fast.h", "tb_precise.h", "tb_spectral.h",
              "tb_lanes.h", "tb_scalar.h"):
        assert f"tbuffer/cl/{k}" in names
    assert "tbuffer/scenes/teapot.toml" in names
    assert "tbuffer/data/newell_teapot.json" in names
    assert "tbuffer/view_page/index.html" in names and "tbuffer/tools/view.py" in names
    assert "raytrace_ref/__init__.py" in names


@pytest.fixture(scope="module")
def site(wheel, tmp_path_factory) -> Path:
    """The wheel installed alone (no dependencies) into a folder of its own, once for this
    file's tests (each `pip install` is a pip process: ~2 CPU-seconds)."""
    target = tmp_path_factory.mktemp("installed") / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target",
                    str(target), str(wheel)], check=True, capture_output=True)
    return target


def run_installed(site: Path, tmp_path, code: str) -> str:
    """Run `code` with only the installed wheel (`site`) on PYTHONPATH, outside the
    checkout (in tmp_path): its stdout."""
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       env=dict(os.environ, PYTHONPATH=str(site)), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    return r.stdout


def test_installed_wheel_renders_from_its_own_kernels(site, tmp_path):
    out = run_installed(site, tmp_path, (
        "import tbuffer, tbuffer.pipeline.opencl as o; print(o.kernel_dir()); "
        "img = tbuffer.Renderer().render(tbuffer.load_scene('bars', width=32, height=32)); "
        "print(int(img.covered.sum()))"))
    kernel_dir, covered = out.split()
    assert kernel_dir.startswith(str(site)) and int(covered) > 0


def test_wheel_names_the_commit_it_was_built_from(wheel, site, tmp_path):
    # the paper's report page and bench results read it; outside a checkout: "unknown"
    z = zipfile.ZipFile(wheel)
    stamp = z.read("tbuffer/_commit.txt").decode().strip()
    head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True,
                          text=True).stdout.strip()
    assert stamp == (head or "unknown")
    out = run_installed(site, tmp_path,
                           "from tbuffer.tools.bench import _git_commit; print(_git_commit())")
    assert out.strip() == stamp


def test_wheel_ships_the_opengl_shaders_and_renders_from_them(wheel, site, tmp_path, gl):
    names = set(zipfile.ZipFile(wheel).namelist())
    for f in (ROOT / "tbuffer" / "opengl" / "glsl").iterdir():
        assert f"tbuffer/opengl/glsl/{f.name}" in names
    assert "tbuffer/opengl/tbuffer_webgl.js" in names          # the page's engine
    out = run_installed(site, tmp_path, (
        "import tbuffer, tbuffer.opengl.shaders as s; print(s.glsl_dir()); "
        "img = tbuffer.GLRenderer().render(tbuffer.load_scene('bars', width=32, height=32)); "
        "print(int(img.covered.sum()))"))
    glsl_dir, covered = out.split()
    assert glsl_dir.startswith(str(site)) and int(covered) > 0
