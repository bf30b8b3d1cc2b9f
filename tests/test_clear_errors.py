"""Clear errors (issue 29, item 5): mesh and glTF errors name the scene file and the object,
CLI flags name the flag, a scene or resolution too large for the device is refused before
anything is allocated, naming the size and the limit. Each: one line, exit 2, no file."""
from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

import tbuffer
from conftest import run_main
from tbuffer.errors import DeviceError, SceneError

REPO = Path(__file__).resolve().parents[1]


def cli_inprocess(args, capsys) -> tuple[int, str]:
    """tbuffer ARGS in this process: (exit code, stderr)."""
    return run_main(*args), capsys.readouterr().err


def one_clear_line(code, err, *needles):
    assert code == 2, err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    for n in needles:
        assert n in err, err


def mesh_scene(folder: Path, mesh_name: str) -> Path:
    scene = folder / "meshes.toml"
    scene.write_text(textwrap.dedent(f"""\
        [camera]
        position = [0.0, 0.0, 5.0]
        width = 8
        height = 8
        [[objects]]
        shape = "sphere"
        [[objects]]
        shape = "mesh"
        name = "ship"
        path = "{mesh_name}"
        """))
    return scene


@pytest.mark.parametrize("name, content, reason", [
    ("missing.obj", None, "mesh file not found"),
    ("bad.ply", b"ply garbage\n", "not a valid PLY file"),
    ("bad.obj", b"v 1 2\nf 1 2 3\n", "not a valid OBJ file"),
    ("bad.gltf", b'{"asset":', "not a valid glTF file"),
    ("bad.stl", b"solid x\nfacet\n", "contains no triangles"),
    ("model.foo", b"1 2 3\n", "unknown mesh format"),
    ("points.xyz", b"1 2 3\n", "contains no triangles"),
])
def test_mesh_errors_name_the_scene_file_and_the_object(renderer, tmp_path, name, content,
                                                        reason):
    if content is not None:
        (tmp_path / name).write_bytes(content)
    scene = tbuffer.load_scene(mesh_scene(tmp_path, name))
    with pytest.raises(SceneError) as e:
        renderer.render(scene)
    msg = str(e.value)
    assert msg.startswith(f"{scene.source}: object 1 (ship): "), msg
    assert reason in msg and name in msg and "\n" not in msg, msg


def test_mesh_errors_name_the_object_in_where(tmp_path):
    from tbuffer.apparent import where
    scene = tbuffer.load_scene(mesh_scene(tmp_path, "missing.ply"))
    with pytest.raises(SceneError, match=r"meshes\.toml: object 1 \(ship\): mesh file not found"):
        where(scene)


@pytest.mark.parametrize("args, flag", [
    (["render", "teapot", "-o", "OUT", "--width", "-5"], "--width must be from 1 to 32768, got -5"),
    (["render", "teapot", "-o", "OUT", "--height", "40000"], "--height must be"),
    (["raytrace", "teapot", "-o", "OUT", "--width", "0"], "--width must be"),
    (["raytrace", "teapot", "-o", "OUT", "--threads", "0"], "--threads must be at least 1"),
    (["render", "teapot", "-o", "OUT", "--time", "1e999"], "--time must be a finite number"),
    (["render", "teapot", "-o", "OUT", "--time", "1e31"], "--time must lie within +-1e+30"),
    (["render", "teapot", "-o", "OUT.mp4", "--frames", "2", "--time", "0:-1e300"],
     "--time A:B (end) must lie within"),
    (["render", "teapot", "-o", "OUT", "--beta", "2,0,0"], "--beta"),
    (["render", "teapot", "-o", "OUT.mp4", "--frames", "2", "--time", "0:1", "--width", "-1"],
     "--width must be"),
    (["view", "teapot", "--no-browser", "--width", "0"], "--width must be"),
    (["view", "teapot", "--no-browser", "--threads", "-2"], "--threads must be"),
    (["where", "teapot", "--time", "nan"], "--time must be a finite number"),
    (["where", "teapot", "--height", "0"], "--height must be"),
    (["batch", "JOB", "--fps", "nan"], "--fps must be a positive number"),
    (["batch", "JOB", "--connect-timeout", "inf"], "--connect-timeout must be"),
])
def test_flag_errors_name_the_flag_not_the_scene(tmp_path, capsys, args, flag):
    job = tmp_path / "job.toml"
    job.write_text('scene = "spheres"\noutput = "f/{index}.exr"\n[sweep]\ntime = [0.0]\n')
    args = [str(tmp_path / a.replace("OUT", "out.exr" if a == "OUT" else "out.mp4"))
            if a.startswith("OUT") else str(job) if a == "JOB" else a for a in args]
    code, err = cli_inprocess(args, capsys)
    one_clear_line(code, err, flag)
    assert "built-in scene" not in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["job.toml"]


# ----------------------------------------------------------------------------- device memory

def test_device_memory_check_names_the_size_and_the_limit():
    from tbuffer.pipeline.device_buffers import check_device_memory
    scene = tbuffer.load_scene("spheres", width=8, height=8)
    mib = 2**20
    need = {"5000000 triangles": (1100 * mib, 400 * mib), "a 512x512 image": (10 * mib, 8 * mib)}
    with pytest.raises(DeviceError, match=r"5000000 triangles: 400 MiB in one device buffer, "
                                          r"more than the 256 MiB one allocation may take on dev"):
        check_device_memory(scene, need, 1024 * mib, 256 * mib, "dev")
    with pytest.raises(DeviceError, match=r"5000000 triangles and a 512x512 image: about 1110 "
                                          r"MiB of device memory, more than the 1024 MiB of dev"):
        check_device_memory(scene, need, 1024 * mib, 512 * mib, "dev")
    check_device_memory(scene, need, 2048 * mib, 512 * mib, "dev")       # fits: no error


def test_device_memory_estimate_covers_what_a_frame_allocates():
    """The estimate the check uses against what a render really allocates: the triangle
    rows within 10 %, so a scene is refused neither far too early nor too late."""
    r = tbuffer.Renderer()            # its own buffers: the shared renderer's hold others'
    scene = tbuffer.load_scene("teapot", width=32, height=32)
    img = r.render(scene)
    need = r.device_memory_need(scene, r._geometry)
    estimated = need[f"{img.info['triangles']} triangles"][0]
    allocated = r.buffers.total_bytes
    assert 0.9 * allocated <= estimated <= 1.1 * allocated, (estimated, allocated)


def _render_limited(tmp_path, *args) -> subprocess.CompletedProcess:
    # A 1 GiB device whose one allocation may take 256 MiB, on either CPU runtime: PoCL
    # reads its limit (GiB, a quarter of it per allocation), Intel's runtime its two.
    env = dict(os.environ, POCL_MEMORY_LIMIT="1", CL_CONFIG_CPU_FORCE_GLOBAL_MEM_SIZE="1GB",
               CL_CONFIG_CPU_FORCE_MAX_MEM_ALLOC_SIZE="256MB")
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(REPO), env.get("PYTHONPATH")) if p)
    return subprocess.run([sys.executable, "-m", "tbuffer.tools.cli", "render", *args,
                           "-o", str(tmp_path / "out.exr")], env=env, capture_output=True,
                          text=True, timeout=300)


@pytest.mark.slow
def test_resolution_too_large_for_the_device_is_refused(tmp_path):
    r = _render_limited(tmp_path, "spheres", "--width", "8192", "--height", "8192")
    one_clear_line(r.returncode, r.stderr, "a 8192x8192 image: 2240 MiB in one device buffer",
                   "more than the 256 MiB one allocation may take")
    assert not list(tmp_path.iterdir())


BIG_PLANE = ('[camera]\nposition = [0.0, 5.0, 10.0]\nlook_at = [0.0, 0.0, 0.0]\n'
             'width = 64\nheight = 64\n[[objects]]\nshape = "plane"\ndivisions = 1350\n')


@pytest.mark.slow
def test_scene_too_large_for_the_device_is_refused(tmp_path):
    """3.65M triangles under a 1 GiB device (the runtime's memory limit): their records just
    past the quarter of it that one allocation may take (refused from the plane's
    parameters, before it is built: the test below)."""
    scene = tmp_path / "big.toml"
    scene.write_text(BIG_PLANE)
    r = _render_limited(tmp_path, scene)
    one_clear_line(r.returncode, r.stderr, "big.toml: 3645000 triangles: 278 MiB in one "
                   "device buffer, more than the 256 MiB")
    assert [p.name for p in tmp_path.iterdir()] == ["big.toml"]


def test_too_many_triangles_are_refused_before_any_is_built(renderer, tmp_path, monkeypatch):
    """The shapes' triangle count, from their parameters (shapes.built_triangles), meets the
    device's limits before any mesh is built: the 1 GiB device's refusal (above) without
    seconds of building 3.65M triangles. (A stand-in device: PoCL reads its limit once.)"""
    from types import SimpleNamespace
    from tbuffer import shapes
    scene = tmp_path / "big.toml"
    scene.write_text(BIG_PLANE)
    scene = tbuffer.load_scene(scene)

    def no_build(*args):
        raise AssertionError("a mesh was built")
    monkeypatch.setattr(shapes, "build_mesh", no_build)
    monkeypatch.setattr(renderer, "device", SimpleNamespace(
        global_mem_size=2**30, max_mem_alloc_size=2**28, name="a 1 GiB device "))
    with pytest.raises(DeviceError, match=r"big.toml: 3645000 triangles: 278 MiB in one device "
                                          r"buffer, more than the 256 MiB one allocation may "
                                          r"take on a 1 GiB device: reduce"):
        renderer.render(scene)


@pytest.mark.parametrize("shape, params", [
    ("sphere", {}), ("sphere", {"subdivisions": 0}), ("box", {}), ("cylinder", {}),
    ("cylinder", {"sides": 5}), ("plane", {}), ("plane", {"divisions": 3}),
    ("teapot", {"tessellation": 3}), ("bars", {"rows": 2, "columns": 3, "base": False}),
    ("bars", {}), ("lattice", {"count": 1}), ("lattice", {"count": 3})])
def test_the_triangle_count_from_the_parameters_is_what_the_builder_makes(shape, params):
    from tbuffer.shapes import build_mesh, built_triangles
    assert built_triangles(shape, params) == len(build_mesh(shape, params).faces)


@pytest.mark.parametrize("c", [1e300, 1e-300, 0.0, -1.0])
def test_speed_of_light_out_of_the_float32_range_is_refused(tmp_path, c):
    """Found by the long fuzz run: c = 1e300 overflowed the float32 View row."""
    path = tmp_path / "s.toml"
    path.write_text(f"c = {c!r}\n[camera]\n")
    with pytest.raises(SceneError, match=r"'c' = .* is out of range"):
        tbuffer.load_scene(str(path))


@pytest.mark.parametrize("params", [{"radius": 1e30}, {"radius": 1.0, "height": 1e12},
                                    {"radius": 1.0, "center": [1e12, 0.0, 0.0]}])
def test_a_cylinder_too_large_to_build_is_a_scene_error(params):
    """Found by the long fuzz run: trimesh's cylinder overflowed (numpy warnings) past ~1e10."""
    from tbuffer.shapes import cylinder
    with pytest.raises(SceneError, match="too large to build"):
        cylinder(**params)


def test_a_mesh_file_past_the_merge_limit_loads_as_open(tmp_path):
    """Found by the long fuzz run: a corrupt STL with vertices near 1e38 overflowed trimesh's
    vertex merge (a numpy warning); such a mesh now loads, counted as not closed."""
    import warnings
    import trimesh
    from tbuffer.shapes import MERGE_LIMIT, load_mesh_file
    box = trimesh.creation.box(extents=[1.0, 1.0, 1.0])
    box.apply_scale(MERGE_LIMIT * 10)
    path = tmp_path / "huge.stl"
    box.export(path)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        mesh = load_mesh_file(path)
    assert not mesh.closed and len(mesh.faces) == 12


def test_sizes_below_the_size_limit_are_refused(tmp_path):
    """Found by the fuzz run in the full suite: a sphere of radius 2e-63 gave 0/0 in its
    vertex normalisation (a numpy warning)."""
    path = tmp_path / "s.toml"
    path.write_text('[[objects]]\nshape = "sphere"\nradius = 2.0e-63\n')
    with pytest.raises(SceneError, match=r"radius' = .* is out of range \(must be >= 1e-12"):
        tbuffer.load_scene(str(path))
