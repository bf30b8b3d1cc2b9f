"""tests/scenes.py writes the TOML it is given: every value type parses back unchanged."""
import tomllib

from scenes import camera, scene_toml, ship, sphere


def test_scene_toml_parses_back_to_its_tables():
    parts = dict(camera=camera(fov=60.0, width=16, height=8, time=2.5),
                 render={"shading": "flat", "shadows": True, "background": [0.0, 0.5, 1.0]},
                 frames=[ship([0.6, 0.0, 0.0])],
                 objects=[sphere([0.0, 0.0, -6.0], frame="ship", name='a "b"'),
                          {"shape": "box", "transform": {"rotate": [0.0, 35.0, 0.0]},
                           "size": [1.0, 2.0, 3.0]}],
                 lights=[{"position": [0.0, 3.0, 0.0], "intensity": 10}], c=1.0)
    parsed = tomllib.loads(scene_toml(**parts))
    assert parsed.pop("c") == 1.0
    assert parsed == {k: v for k, v in parts.items() if k != "c"}
