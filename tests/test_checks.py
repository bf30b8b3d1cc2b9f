"""Bad input caught before rendering (tbuffer.checks): a camera inside any closed object at
any imaging time of the exposure is a SceneError (exit 2 in the CLI); an empty scene warns
and still renders."""
from __future__ import annotations

import math

import numpy as np
import pytest

import tbuffer
from tbuffer.checks import EmptySceneWarning, check_renderable, points_inside_closed
from tbuffer.geometry import build_geometry
from tbuffer.scene import load_scene
from tbuffer.shapes import box, build_mesh, cylinder, sphere
from tbuffer.tools.cli import main


def _scene(text: str, tmp_path, name="s.toml"):
    p = tmp_path / name
    p.write_text(text)
    return load_scene(p)


def _check(scene):
    check_renderable(scene, build_geometry(scene))


CAMERA = "[camera]\nwidth = 16\nheight = 16\n"


def test_point_in_closed_mesh_matches_closed_forms():
    pts = np.random.default_rng(1).uniform(-1.6, 1.6, (3000, 3))
    b = box((0.1, 0, 0), (1, 2, 3)).vertices[box((0.1, 0, 0), (1, 2, 3)).faces]
    inside = points_inside_closed(pts, b[:, 0], b[:, 1], b[:, 2])
    np.testing.assert_array_equal(inside, np.all(np.abs(pts - [0.1, 0, 0]) < [0.5, 1, 1.5], 1))
    s = sphere((0, 0, 0), 1.0, 4)
    t = s.vertices[s.faces]
    r = np.linalg.norm(pts, axis=1)
    sure = (r < 0.99) | (r > 1.0)              # the icosphere lies between r 0.99 and 1
    np.testing.assert_array_equal(points_inside_closed(pts, t[:, 0], t[:, 1], t[:, 2])[sure],
                                  r[sure] < 1)
    c = cylinder((0, 0, 0), 0.5, 2.0, (0, 1, 0), 64)
    t = c.vertices[c.faces]
    rho = np.hypot(pts[:, 0], pts[:, 2])
    sure = np.abs(rho - 0.5) > 0.01
    np.testing.assert_array_equal(points_inside_closed(pts, t[:, 0], t[:, 1], t[:, 2])[sure],
                                  ((rho < 0.5) & (np.abs(pts[:, 1]) < 1))[sure])


def test_overlapping_closed_parts_count_as_inside():
    # lattice nodes and rods overlap: a point in both is inside (winding, not parity)
    m = build_mesh("lattice", {"count": 2, "spacing": 1.0, "node_radius": 0.2,
                                "rod_radius": 0.1})
    t = m.vertices[m.faces]
    assert m.closed
    assert points_inside_closed(np.array([[0.5, 0.5, 0.42], [0.5, 0.5, 0.0], [0, 0, 0]]),
                                t[:, 0], t[:, 1], t[:, 2]).tolist() == [True, True, False]


def test_camera_inside_a_cylinder(tmp_path):
    scene = _scene(CAMERA + '[[objects]]\nshape = "cylinder"\ncenter = [0.2, 0.0, 0.0]\n'
                   'radius = 1.0\nheight = 3.0\n', tmp_path)
    with pytest.raises(tbuffer.SceneError, match=r"inside object 0 \(cylinder0, a closed cylinder\)"):
        _check(scene)
    outside = _scene(CAMERA + '[[objects]]\nshape = "cylinder"\ncenter = [0.0, 0.0, -3.0]\n',
                     tmp_path, "o.toml")
    _check(outside)


def test_camera_inside_a_closed_mesh_file_not_an_open_one(tmp_path):
    import trimesh
    trimesh.creation.icosphere(subdivisions=2, radius=2.0).export(tmp_path / "ball.stl")
    ball = trimesh.creation.icosphere(subdivisions=2, radius=2.0)
    keep = ball.triangles_center[:, 1] < 0.3                 # the lower part: an open bowl
    trimesh.Trimesh(ball.vertices, ball.faces[keep]).export(tmp_path / "bowl.stl")
    assert build_mesh("mesh", {"path": tmp_path / "ball.stl"}).closed
    assert not build_mesh("mesh", {"path": tmp_path / "bowl.stl"}).closed
    scene = _scene(CAMERA + '[[objects]]\nshape = "mesh"\npath = "ball.stl"\n'
                   'transform = { translate = [0.0, 0.5, 0.0] }\n', tmp_path)
    with pytest.raises(tbuffer.SceneError, match="a closed mesh"):
        _check(scene)
    # an open surface is never "inside": no false alarm
    _check(_scene(CAMERA + '[[objects]]\nshape = "mesh"\npath = "bowl.stl"\n', tmp_path, "b.toml"))


def _flyby(shutter: float, time: float = 10.0) -> str:
    # A unit sphere at 0.5c along x whose centre passes the camera (at the origin) at t = 5.
    g = 1 / math.sqrt(1 - 0.25)
    return (f"[camera]\nwidth = 16\nheight = 16\ntime = {time}\nshutter = {shutter}\n"
            "samples = 4\n[[frames]]\nname = \"ship\"\nbeta = [0.5, 0.0, 0.0]\n"
            f"[[objects]]\nshape = \"sphere\"\nframe = \"ship\"\ncenter = [{-2.5 * g}, 0.0, 0.0]\n")


def test_camera_inside_only_during_the_shutter(tmp_path):
    _check(_scene(_flyby(0.0), tmp_path))                  # at t = 10 the sphere is at x = 2.5
    with pytest.raises(tbuffer.SceneError, match=r"imaging time [\d.]+ of the shutter \[4, 10\]"):
        _check(_scene(_flyby(6.0), tmp_path, "b.toml"))
    with pytest.raises(tbuffer.SceneError, match="at the imaging time 5"):
        _check(_scene(_flyby(0.0, time=5.0), tmp_path, "c.toml"))


def test_camera_inside_is_exit_2_in_the_cli(tmp_path, capsys):
    _scene(_flyby(6.0), tmp_path)
    with pytest.raises(SystemExit) as e:
        main(["render", str(tmp_path / "s.toml"), "-o", str(tmp_path / "x.exr")])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "inside object 0" in err and "Traceback" not in err
    assert not (tmp_path / "x.exr").exists()


def test_empty_scene_warns_and_still_renders(renderer, tmp_path):
    scene = _scene(CAMERA + "[render]\nbackground = [0.1, 0.2, 0.3]\n", tmp_path)
    with pytest.warns(EmptySceneWarning, match="no \\[\\[objects\\]\\]"):
        img = renderer.render(scene)
    assert not img.covered.any()
    np.testing.assert_allclose(img.rgb[0, 0], [0.1, 0.2, 0.3], rtol=1e-6)
    import os
    import subprocess
    import sys
    from pathlib import Path
    env = dict(os.environ, PYTHONPATH=str(Path(tbuffer.__file__).parents[1]))
    res = subprocess.run([sys.executable, "-m", "tbuffer.tools.cli", "render",
                          str(tmp_path / "s.toml"), "-o", str(tmp_path / "e.png")],
                         capture_output=True, text=True, env=env, timeout=120)
    assert res.returncode == 0, res.stderr
    err = res.stderr
    lines = [ln for ln in err.splitlines() if "objects" in ln]
    assert lines == [f"warning: {tmp_path / 's.toml'}: the scene has no [[objects]]: the "
                     "image is the background alone"], err
    assert "Traceback" not in err and (tmp_path / "e.png").is_file()


def test_box_without_trimesh_equals_trimesh_box():
    import trimesh
    for size in ([1.0, 2.0, 3.0], [0.3, 3.0, 0.3]):
        m = trimesh.creation.box(extents=size)
        b = box((1.0, -2.0, 0.5), size)
        np.testing.assert_array_equal(b.vertices, np.asarray(m.vertices) + [1.0, -2.0, 0.5])
        np.testing.assert_array_equal(b.faces, m.faces)


def test_paper_explicit_flags_win_over_quick(tmp_path, monkeypatch):
    from click.testing import CliRunner
    from tbuffer.tools import paper
    seen = {}
    monkeypatch.setattr(paper, "run_paper", lambda out, **kw: seen.update(kw) or
                        {"figures": [], "wall_seconds": 0.0, "meta": {"device": "stand-in"}})
    for args, want in ((["--quick"], (96, 48, "tiny")),
                       (["--quick", "--tables", "quick"], (96, 48, "quick")),
                       (["--quick", "--size", "64", "--rt-size", "40"], (64, 40, "tiny")),
                       ([], (512, 512, "quick"))):
        res = CliRunner().invoke(paper.command, ["--out", str(tmp_path / "p")] + args)
        assert res.exit_code == 0, res.output
        assert (seen["size"], seen["rt_size"], seen["tables"]) == want, args


def test_scenes_list_is_aligned(capsys):
    main(["scenes"])
    lines = capsys.readouterr().out.splitlines()
    starts = {len(ln) - len(ln.split(None, 1)[1]) for ln in lines}
    assert len(lines) >= 10 and len(starts) == 1


def test_sphere_without_trimesh_equals_trimesh_icosphere():
    import trimesh
    for n in range(0, 6):
        for r in (1.0, 0.12, 2.5):
            m = trimesh.creation.icosphere(subdivisions=n, radius=r)
            s = sphere((0.5, -1.0, 2.0), r, n)
            assert len(s.vertices) == len(m.vertices) and s.closed
            np.testing.assert_array_equal(s.vertices[s.faces],
                                          np.asarray(m.vertices)[m.faces] + [0.5, -1.0, 2.0])


def test_cylinder_without_trimesh_equals_trimesh_cylinder():
    """shapes._trimesh_cylinder gives trimesh.creation.cylinder's vertices and faces bit for
    bit (the lattice's rods and the cylinder shape: their triangle order is the images'
    IDs), along the axes and off them, at rest at the origin and far from it."""
    import trimesh
    from tbuffer.shapes import _trimesh_cylinder
    rng = np.random.default_rng(5)
    axes = [(1.0, 0, 0), (0, 1.0, 0), (0, 0, 1.0), (0, 0, -1.0), (-1.0, 0, 0), (0.3, -0.2, 0.9)]
    for k in range(60):
        axis = np.array(axes[k % len(axes)] if k % 4 else rng.normal(size=3))
        center = np.zeros(3) if k % 5 == 0 else rng.uniform(-50.0, 50.0, 3)
        radius, height = [(0.04, 11.0), (0.5, 1.0), (2.5, 0.3), (1e-3, 40.0)][k % 4]
        sides = int([8, 16, 3, 64, rng.integers(3, 100)][k % 5])
        half = axis / np.linalg.norm(axis) * height / 2
        segment = [center - half, center + half]
        m = trimesh.creation.cylinder(radius=radius, sections=sides, segment=segment)
        v, f = _trimesh_cylinder(radius, sides, segment)
        np.testing.assert_array_equal(f, np.asarray(m.faces, np.int64))
        assert v.tobytes() == np.asarray(m.vertices, np.float64).tobytes(), (axis, center, sides)


def test_render_of_the_built_in_shapes_does_not_import_trimesh():
    import subprocess
    import sys
    from pathlib import Path
    code = ("import sys, tbuffer\n"
            "from tbuffer.geometry import build_geometry\n"
            "from tbuffer.shapes import build_mesh\n"
            "for s in ('teapot', 'bars', 'spheres'):\n"
            "    build_geometry(tbuffer.load_scene(s))\n"
            "build_mesh('lattice', {'count': 2})\n"
            "build_mesh('cylinder', {'axis': [0.3, 0.2, 1.0]})\n"
            "import tbuffer.pipeline.renderer, tbuffer.tools.cli\n"
            "print(sorted(m for m in ('trimesh', 'matplotlib', 'dask', 'colour', 'scipy') "
            "if m in sys.modules))\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       cwd=Path(tbuffer.__file__).parents[1], timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]"


def test_an_image_larger_than_free_host_memory_is_a_device_error(tmp_path, monkeypatch):
    """A big image asks the OS for free memory and fails in one line when it cannot fit;
    a small one does not ask at all (the check runs every frame)."""
    from tbuffer import checks
    from tbuffer.errors import DeviceError
    monkeypatch.setattr(checks, "_available_memory", lambda: 100 << 20)      # 100 MiB free
    big = _scene("[camera]\nwidth = 2048\nheight = 2048\n", tmp_path, "big.toml")
    with pytest.raises(DeviceError, match=r"2048x2048 image needs about 0\.2 GiB of host memory"):
        _check(big)

    def asked():
        raise AssertionError("a small image asked for free memory")
    monkeypatch.setattr(checks, "_available_memory", asked)
    with pytest.warns(EmptySceneWarning):
        _check(_scene(CAMERA, tmp_path))
