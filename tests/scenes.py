"""A shared builder for test scenes: a scene from a few keyword arguments instead of a TOML
string repeated across test files. Tests of the parser itself keep their TOML on purpose.

    scene = build_scene(tmp_path, camera=camera(fov=80.0, width=200, height=200, time=4.0),
                        frames=[ship(0.6)], objects=[sphere(frame="ship", center=[0, 0, -6])])

Only what is passed is written: the scene file's own defaults (docs/scene-format.md) stay
the parser's, so a test says every value it depends on.
"""
from __future__ import annotations

from pathlib import Path


def toml_value(v) -> str:
    """One TOML value: numbers, strings, booleans, lists and inline tables."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(float(v)) if isinstance(v, float) else str(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {toml_value(x)}" for k, x in v.items()) + "}"
    if hasattr(v, "tolist"):                       # numpy arrays and scalars
        return toml_value(v.tolist())
    return "[" + ", ".join(toml_value(x) for x in v) + "]"


def scene_toml(camera=None, render=None, frames=(), objects=(), lights=(), **top) -> str:
    """The TOML text of a scene: top-level keys, [camera], [render] and the arrays of
    tables [[frames]], [[objects]] and [[lights]], each table a dict."""
    out = [f"{k} = {toml_value(v)}" for k, v in top.items()]
    for name, table in (("camera", camera), ("render", render)):
        if table:
            out.append(f"[{name}]")
            out += [f"{k} = {toml_value(v)}" for k, v in table.items()]
    for name, tables in (("frames", frames), ("objects", objects), ("lights", lights)):
        for table in tables:
            out.append(f"[[{name}]]")
            out += [f"{k} = {toml_value(v)}" for k, v in table.items()]
    return "\n".join(out) + "\n"


def build_scene(tmp_path: Path, name: str = "scene.toml", **parts):
    """tbuffer.load_scene of scene_toml(**parts), written to tmp_path/name."""
    import tbuffer
    path = Path(tmp_path) / name
    path.write_text(scene_toml(**parts))
    return tbuffer.load_scene(path)


def camera(position=(0.0, 0.0, 0.0), look_at=(0.0, 0.0, -1.0), **kw) -> dict:
    """A [camera] table: at the origin looking down -z unless told otherwise."""
    return {"position": list(position), "look_at": list(look_at), **kw}


def ship(beta, name: str = "ship") -> dict:
    """A [[frames]] table: frame `name` moving at velocity beta (a 3-vector, units of c)."""
    return {"name": name, "beta": list(beta)}


def sphere(center, radius: float = 1.0, subdivisions: int = 6, **kw) -> dict:
    return {"shape": "sphere", **kw, "center": list(center), "radius": radius,
            "subdivisions": subdivisions}


def plane(center, size, **kw) -> dict:
    return {"shape": "plane", **kw, "center": list(center), "size": list(size)}
