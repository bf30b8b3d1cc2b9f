"""The documentation stays true: docs/scenes.md names every key the parser accepts and its
examples parse; the worked example of docs/conventions.md renders to its numbers."""
from __future__ import annotations

import re
import tomllib
from pathlib import Path

import numpy as np

import tbuffer
from tbuffer import scene as scene_mod
from conftest import scene_from_toml

DOCS = Path(__file__).resolve().parents[1] / "docs"


def test_scenes_md_documents_every_key_and_its_examples_parse():
    md = (DOCS / "scenes.md").read_text()
    keys = (set(scene_mod._CAMERA_KEYS) | set(scene_mod.RENDER_KEYS)
            | set(scene_mod._MATERIAL_KEYS) | set(scene_mod._COMMON_OBJECT_KEYS)
            | {k for v in scene_mod._SHAPE_KEYS.values() for k in v}
            | {"c", "description", "name", "beta", "position", "intensity", "blackbody"})
    missing = sorted(k for k in keys if f"`{k}`" not in md)
    assert not missing, missing
    for shape in scene_mod.SHAPES:
        assert f"**{shape}**" in md, shape
    blocks = re.findall(r"```toml\n(.*?)```", md, re.S)
    assert len(blocks) >= len(scene_mod.SHAPES) + 1
    full = [b for b in blocks if "[camera]" in b]
    assert full
    for b in full:
        scene_mod.parse_scene(tomllib.loads(b))
    for b in blocks:                              # object snippets parse on their own
        data = tomllib.loads(b)
        if "objects" in data and "camera" not in data and data["objects"][0]["shape"] != "mesh":
            frames = {o.get("frame") for o in data["objects"]} - {None}
            data["frames"] = [{"name": f, "beta": [0.5, 0, 0]} for f in frames]
            data.setdefault("camera", {"position": [0, 50, 50], "look_at": [0, 0, 0]})
            scene_mod.parse_scene(data)


def test_conventions_worked_example(renderer, tmp_path):
    p = tmp_path / "approach.toml"
    p.write_text('[camera]\nwidth = 33\nheight = 33\ntime = 5.0\nfov = 20.0\n'
                 '[[frames]]\nname = "ship"\nbeta = [0.0, 0.0, 0.95]\n'
                 '[[objects]]\nshape = "sphere"\nframe = "ship"\ncenter = [0.0, 0.0, -20.0]\n'
                 'radius = 1.0\nsubdivisions = 5\n')
    img = renderer.render(tbuffer.load_scene(p))
    g = 1 / np.sqrt(1 - 0.95 ** 2)
    assert abs(-20 / g - -6.245) < 1e-3
    t_e = (5 - 19 / g) / 0.05
    np.testing.assert_allclose([img.t[16, 16], img.z[16, 16]], [t_e, 5 - t_e], atol=2e-3)
    np.testing.assert_allclose(t_e, -18.65, atol=0.01)
    assert "-18.65" in (DOCS / "conventions.md").read_text()


def test_plane_size_axes_as_documented(renderer, tmp_path):
    """docs/scenes.md's table of which axis each number of a plane's `size` runs along
    (the geometry for each row, and a render of the `size = [1, 4]` example)."""
    from tbuffer import shapes
    md = (DOCS / "scenes.md").read_text()
    rows = re.findall(r"^\| `\[(\d), (\d), (\d)\]`[^|]*\| (\w) [^|]*\| (\w)\b", md, re.M)
    assert len(rows) == 3, rows
    for *normal, first, second in rows:
        mesh = shapes.plane(normal=[float(x) for x in normal], size=[2.0, 6.0])
        extent = dict(zip("xyz", np.ptp(mesh.vertices, axis=0)))
        assert abs(extent[first] - 2.0) < 1e-9 and abs(extent[second] - 6.0) < 1e-9, normal
    assert "`normal = [0, 0, 1]`,\n`size = [1, 4]`" in md and "4 wide and 1 tall" in md
    img = renderer.render(scene_from_toml(
        '[camera]\nwidth = 128\nheight = 128\nfov = 40.0\n[render]\nshading = "flat"\n'
        '[[objects]]\nshape = "plane"\ncenter = [0.0, 0.0, -10.0]\nnormal = [0.0, 0.0, 1.0]\n'
        'size = [1.0, 4.0]\n', tmp_path))
    rows_hit, cols_hit = np.nonzero(img.covered)
    height, width = np.ptp(rows_hit) + 1, np.ptp(cols_hit) + 1
    assert 3.5 < width / height < 4.5, (width, height)


def test_light_intensity_rule_of_thumb(renderer, tracer, tmp_path):
    """docs/scenes.md: intensity = d^2 brings a surface facing the light at distance d to
    its full colour (both renderers)."""
    assert "`intensity = d^2` makes a surface facing the light at distance d reach its\nfull colour" \
        in (DOCS / "scenes.md").read_text()
    for d in (4.0, 10.0):
        scene = scene_from_toml(
            f'[camera]\nwidth = 33\nheight = 33\n[[objects]]\nshape = "plane"\n'
            f'center = [0.0, 0.0, {-d}]\nnormal = [0.0, 0.0, 1.0]\nsize = 40.0\n'
            f'color = [0.7, 0.5, 0.3]\n[[lights]]\nposition = [0.0, 0.0, 0.0]\n'
            f'intensity = {d * d}\n', tmp_path)
        for r in (renderer, tracer):
            np.testing.assert_allclose(r.render(scene).rgb[16, 16], [0.7, 0.5, 0.3], rtol=1e-4)


def test_readme_points_of_issue_30():
    readme = (DOCS.parent / "README.md").read_text()
    # the ray tracer does smooth normals (tests/test_smooth_normals.py)
    not_modelled = next(line for line in readme.splitlines() if "Not modelled yet" in line)
    assert "smooth" not in not_modelled, not_modelled
    # which tests skip without a browser, and how to get one (the conftest's own advice)
    import inspect
    import conftest
    advice = re.search(r"apt-get install chromium chromium-driver",
                       inspect.getsource(conftest._browser_or_skip)).group(0)
    assert advice in readme and "skip" in readme[readme.index(advice) - 600:readme.index(advice)]
    # timings are ranges, with the machine they were measured on
    tests = readme[readme.index("## Running the tests"):]
    tests = tests[:tests.index("\n## ", 5)]
    assert re.search(r"`tbuffer paper[^`]*` took \d+-\d+ s", tests), tests
    assert re.search(r"quick tier[^.]*\d+-\d+ s", tests) and "AMD EPYC" in tests
    # every CLI command is in docs/conventions.md's table
    conventions = (DOCS / "conventions.md").read_text()
    for cmd in ("tbuffer new FILE.toml", "--frames N --time A:B", "--beta NAME=bx,by,bz"):
        assert cmd in conventions, cmd
