"""The documentation stays true: docs/scenes.md names every key the parser accepts and its
examples parse; the worked example of docs/conventions.md renders to its numbers."""
from __future__ import annotations

import re
import tomllib
from pathlib import Path

import numpy as np

import tbuffer
from tbuffer import scene as scene_mod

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
