"""Scene model and TOML scene files (every key: docs/scenes.md).

A scene is plain data: a camera in S, render options, inertial frames (each a velocity
relative to S), objects at rest in their frames, and point lights at rest in any frame.
Every key is checked; a bad file raises SceneError naming the file and the key.
"""
from __future__ import annotations

import copy
import math
import numbers
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from .camera import CameraBasis, camera_basis
from .errors import SceneError
from .relativity import check_beta

CAMERA_FRAME = "camera"
SHAPES = ("sphere", "box", "plane", "teapot", "bars", "lattice", "mesh", "cylinder")
SHADINGS = ("lambert", "flat")
NORMALS = ("flat", "smooth")


@dataclass
class Camera:
    position: np.ndarray = field(default_factory=lambda: np.zeros(3))
    look_at: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, -1.0]))
    up: np.ndarray = field(default_factory=lambda: np.array([0.0, 1.0, 0.0]))
    fov: float = 60.0
    width: int = 512
    height: int = 512
    time: float = 0.0
    shutter: float = 0.0
    samples: int = 1
    seed: int = 0

    def basis(self) -> CameraBasis:
        """The pinhole basis of this camera at its own resolution (tbuffer.camera.camera_basis)."""
        return camera_basis(self.position, self.look_at, self.up, self.fov, self.width, self.height)


@dataclass
class RenderSettings:
    shading: str = "lambert"
    ambient: float = 0.0
    doppler: bool = False
    searchlight: bool = False
    shadows: bool = False
    background: np.ndarray = field(default_factory=lambda: np.zeros(3))
    max_depth: int = 4          # ray tracer: reflection/refraction recursion limit
    spp: int = 1                # ray tracer: jittered samples per pixel
    fragments: int = 8          # T-Buffer A-Buffer: translucent layers kept per pixel


@dataclass
class Frame:
    """An inertial frame moving with velocity beta (units of c) relative to S; its rest origin
    is at S position `origin` at S time `origin_time` (docs/scenes.md)."""
    name: str
    beta: np.ndarray
    origin: np.ndarray = field(default_factory=lambda: np.zeros(3))
    origin_time: float = 0.0

    @property
    def has_origin(self) -> bool:
        return bool(np.any(self.origin != 0.0) or self.origin_time != 0.0)


@dataclass
class Material:
    color: np.ndarray = field(default_factory=lambda: np.full(3, 0.8))
    reflectivity: float = 0.0
    transmission: float = 0.0
    ior: float = 1.5
    opacity: float = 1.0


@dataclass
class SceneObject:
    shape: str
    frame: str
    params: dict[str, Any]
    material: Material
    name: str = ""
    normals: str = "flat"       # "smooth": interpolated vertex normals (docs/scenes.md)
    texture: Path | None = None  # colour texture file (tbuffer/textures.py), multiplies color


@dataclass
class Light:
    frame: str
    position: np.ndarray
    intensity: np.ndarray        # (3,) linear RGB, or (1,) scalar with a blackbody
    blackbody: float | None = None


@dataclass
class Scene:
    camera: Camera
    render: RenderSettings
    frames: list[Frame]          # frames[0] is the camera frame S (beta = 0)
    objects: list[SceneObject]
    lights: list[Light]
    c: float = 1.0
    name: str = "scene"
    source: str = "<memory>"     # file the scene came from, for messages
    base_dir: Path = field(default_factory=Path.cwd)

    def frame_index(self, name: str) -> int:
        for i, f in enumerate(self.frames):
            if f.name == name:
                return i
        raise SceneError(f"{self.source}: unknown frame {name!r}")

    def copy(self) -> "Scene":
        return copy.deepcopy(self)

    def set_frame_beta(self, name: str, beta, what: str) -> None:
        """Set the velocity of the moving frame `name`: the one check behind the CLI's
        `--beta NAME=`, batch jobs' `sweep.beta.NAME` and the viewer's `beta.NAME`.
        `what` names the setting in the messages (an unknown frame, |beta| >= 1)."""
        moving = [f.name for f in self.frames[1:]]
        if name not in moving:
            have = f"its frames: {', '.join(moving)}" if moving else "it declares no [[frames]]"
            raise SceneError(f"{what}: scene {self.name!r} has no moving frame {name!r} ({have})")
        self.frames[self.frame_index(name)].beta = check_beta(beta, what)

    def with_overrides(self, width=None, height=None, beta=None, time=None,
                       frame_beta=None) -> "Scene":
        """A copy with the CLI overrides applied; beta goes to every moving (declared) frame,
        then frame_beta ({name: beta}) to the frames it names (set_frame_beta)."""
        scene = self.copy()
        if width is not None:
            scene.camera.width = check_size(width, "width", self.source)
        if height is not None:
            scene.camera.height = check_size(height, "height", self.source)
        if time is not None:
            scene.camera.time = check_time(time, "camera.time", self.source)
        if beta is not None:
            b = check_beta(beta, "beta override")
            if len(scene.frames) == 1:
                raise SceneError(f"{self.source}: --beta given, but the scene declares no "
                                 "[[frames]] to move (everything is at rest in the camera frame)")
            for f in scene.frames[1:]:
                f.beta = b.copy()
        for name, b in (frame_beta or {}).items():
            scene.set_frame_beta(name, b, f"beta.{name}")
        return scene


# ----------------------------------------------------------------------------- parsing

def _number(v, key, src, lo=-math.inf, hi=math.inf, lo_open=False, integer=False):
    if isinstance(v, bool) or not isinstance(v, numbers.Real):    # numpy scalars welcome
        raise SceneError(f"{src}: '{key}' must be a number, got {_short(v)}")
    if integer and not (isinstance(v, numbers.Integral) or float(v).is_integer()):
        raise SceneError(f"{src}: '{key}' must be an integer, got {_short(v)}")
    try:
        finite = math.isfinite(v)
    except OverflowError:                   # a TOML integer beyond any float
        raise SceneError(f"{src}: '{key}' = {v!r} is out of range") from None
    if not finite:
        raise SceneError(f"{src}: '{key}' must be finite, got {_short(v)}")
    if v < lo or v > hi or (lo_open and v == lo):
        bound = f"> {lo}" if lo_open else f">= {lo}"
        rng = f"{bound}" + (f" and <= {hi}" if hi != math.inf else "")
        raise SceneError(f"{src}: '{key}' = {v!r} is out of range (must be {rng})")
    return int(v) if integer else float(v)


# Vector components (positions, directions, colours, ...) beyond this are refused: the
# renderers' float32 range (vertices beyond it are refused too: geometry.py), and the host's
# float64 norms and cross products of such vectors stay finite (1e300 overflowed them).
VECTOR_LIMIT = 1e30
SIZE_LIMIT = 1e-12   # the smallest radius, height, scale or size (a sphere of 1e-20 gave 0/0)


def _vec(v, key, src, n=3):
    if not isinstance(v, (list, tuple)) or len(v) != n:
        raise SceneError(f"{src}: '{key}' must be a list of {n} numbers, got {_short(v)}")
    out = np.array([_number(x, f"{key}[{i}]", src) for i, x in enumerate(v)])
    if np.abs(out).max() > VECTOR_LIMIT:
        raise SceneError(f"{src}: '{key}' = {_short(v)} has a component beyond "
                         f"{VECTOR_LIMIT:g}, out of the renderers' float32 range")
    return out


def check_time(v, key, src) -> float:
    """A time within +-VECTOR_LIMIT (1e308 overflowed the float32 View row: frame_setup.py)."""
    return _number(v, key, src, lo=-VECTOR_LIMIT, hi=VECTOR_LIMIT)


def _short(v) -> str:
    """repr(v), cut to a line (a fuzzed 100000-element array is no message)."""
    r = repr(v)
    return r if len(r) <= 80 else r[:60] + f"... ({len(r)} characters)"


def _bool(v, key, src):
    if not isinstance(v, bool):
        raise SceneError(f"{src}: '{key}' must be true or false, got {_short(v)}")
    return v


def _str(v, key, src, choices=None):
    if not isinstance(v, str):
        raise SceneError(f"{src}: '{key}' must be a string, got {_short(v)}")
    if choices is not None and v not in choices:
        raise SceneError(f"{src}: '{key}' = {v!r} is not one of {', '.join(choices)}")
    return v


MAX_IMAGE_SIZE = 32768         # pixels along either side (docs/scenes.md)


def check_size(v, key, src):
    return _number(v, key, src, lo=1, hi=MAX_IMAGE_SIZE, integer=True)


def _table(v, key, src):
    if not isinstance(v, dict):
        raise SceneError(f"{src}: '{key}' must be a table, got {_short(v)}")
    return v


def _reject_unknown(table, allowed, where, src):
    unknown = sorted(set(table) - set(allowed))
    if unknown:
        raise SceneError(f"{src}: unknown key {where}{unknown[0]!r}"
                         f" (allowed: {', '.join(sorted(allowed))})")


_CAMERA_KEYS = {
    "position": lambda v, k, s: _vec(v, k, s),
    "look_at": lambda v, k, s: _vec(v, k, s),
    "up": lambda v, k, s: _vec(v, k, s),
    "fov": lambda v, k, s: _number(v, k, s, lo=0.0, hi=179.0, lo_open=True),
    "width": check_size,
    "height": check_size,
    "time": lambda v, k, s: check_time(v, k, s),
    "shutter": lambda v, k, s: _number(v, k, s, lo=0.0, hi=VECTOR_LIMIT),
    "samples": lambda v, k, s: _number(v, k, s, lo=1, hi=4096, integer=True),
    "seed": lambda v, k, s: _number(v, k, s, lo=0, integer=True),
}
RENDER_KEYS = {
    "shading": lambda v, k, s: _str(v, k, s, SHADINGS),
    "ambient": lambda v, k, s: _number(v, k, s, lo=0.0),
    "doppler": _bool,
    "searchlight": _bool,
    "shadows": _bool,
    "background": lambda v, k, s: _vec(v, k, s),
    "max_depth": lambda v, k, s: _number(v, k, s, lo=0, hi=64, integer=True),
    "spp": lambda v, k, s: _number(v, k, s, lo=1, hi=1024, integer=True),
    "fragments": lambda v, k, s: _number(v, k, s, lo=1, hi=64, integer=True),
}
_MATERIAL_KEYS = {
    "color": lambda v, k, s: _unit_rgb(v, k, s),
    "reflectivity": lambda v, k, s: _number(v, k, s, lo=0.0, hi=1.0),
    "transmission": lambda v, k, s: _number(v, k, s, lo=0.0, hi=1.0),
    "ior": lambda v, k, s: _number(v, k, s, lo=1.0, hi=10.0),
    "opacity": lambda v, k, s: _number(v, k, s, lo=0.0, hi=1.0, lo_open=True),
}
# Shape parameters: key -> parser. Defaults live in shapes.py.
_SHAPE_KEYS = {
    "sphere": {"center", "radius", "subdivisions"},
    "box": {"center", "size"},
    "plane": {"center", "normal", "size", "divisions"},
    "cylinder": {"center", "radius", "height", "axis", "sides"},
    "teapot": {"center", "scale", "tessellation"},
    "bars": {"center", "rows", "columns", "spacing", "bar_size", "base"},
    "lattice": {"center", "count", "spacing", "node_radius", "rod_radius"},
    "mesh": {"path"},
}
_COMMON_OBJECT_KEYS = ({"shape", "frame", "name", "transform", "normals", "texture"}
                       | set(_MATERIAL_KEYS))
_SHAPE_PARAM_PARSERS = {
    "center": lambda v, k, s: _vec(v, k, s),
    "normal": lambda v, k, s: _vec(v, k, s),
    "axis": lambda v, k, s: _vec(v, k, s),
    "radius": lambda v, k, s: _number(v, k, s, lo=SIZE_LIMIT, hi=VECTOR_LIMIT),
    "height": lambda v, k, s: _number(v, k, s, lo=SIZE_LIMIT, hi=VECTOR_LIMIT),
    "scale": lambda v, k, s: _number(v, k, s, lo=SIZE_LIMIT, hi=VECTOR_LIMIT),
    "spacing": lambda v, k, s: _number(v, k, s, lo=SIZE_LIMIT, hi=VECTOR_LIMIT),
    "node_radius": lambda v, k, s: _number(v, k, s, lo=SIZE_LIMIT, hi=VECTOR_LIMIT),
    "rod_radius": lambda v, k, s: _number(v, k, s, lo=SIZE_LIMIT, hi=VECTOR_LIMIT),
    "subdivisions": lambda v, k, s: _number(v, k, s, lo=0, hi=8, integer=True),
    "tessellation": lambda v, k, s: _number(v, k, s, lo=1, hi=256, integer=True),
    "divisions": lambda v, k, s: _number(v, k, s, lo=1, hi=4096, integer=True),
    "sides": lambda v, k, s: _number(v, k, s, lo=3, hi=1024, integer=True),
    "rows": lambda v, k, s: _number(v, k, s, lo=1, hi=4096, integer=True),
    "columns": lambda v, k, s: _number(v, k, s, lo=1, hi=4096, integer=True),
    "count": lambda v, k, s: _number(v, k, s, lo=1, hi=256, integer=True),
    "base": _bool,
    "path": lambda v, k, s: _str(v, k, s),
    "size": lambda v, k, s: _size(v, k, s, (3,)),           # a plane's takes 2: see below
    "bar_size": lambda v, k, s: _size(v, k, s, (3,)),
}


def _unit_rgb(v, key, src):
    rgb = _vec(v, key, src)
    if np.any(rgb < 0) or np.any(rgb > 1):
        raise SceneError(f"{src}: '{key}' = {v!r}: reflectance components must lie in [0, 1]")
    return rgb


def _size(v, key, src, lengths=(2, 3)):
    if isinstance(v, numbers.Real) and not isinstance(v, bool):
        v = [v] * max(lengths)
    if not isinstance(v, (list, tuple)) or len(v) not in lengths:
        counts = " or ".join(str(n) for n in lengths)
        raise SceneError(f"{src}: '{key}' must be a number or a list of {counts} numbers, got {_short(v)}")
    out = np.array([_number(x, f"{key}[{i}]", src, lo=SIZE_LIMIT, hi=VECTOR_LIMIT)
                    for i, x in enumerate(v)])
    return out


def _transform(v, key, src) -> np.ndarray:
    """A 4x4 matrix (nested lists) or a table {translate, rotate (degrees XYZ), scale}."""
    if isinstance(v, list):
        if len(v) != 4 or any(not isinstance(r, list) or len(r) != 4 for r in v):
            raise SceneError(f"{src}: '{key}' must be a 4x4 matrix or a table")
        m = np.array([[_number(x, f"{key}[{i}][{j}]", src, lo=-VECTOR_LIMIT, hi=VECTOR_LIMIT)
                       for j, x in enumerate(r)] for i, r in enumerate(v)])
    else:
        t = _table(v, key, src)
        _reject_unknown(t, {"translate", "rotate", "scale"}, f"{key}.", src)
        m = np.eye(4)
        if "scale" in t:
            s = _size(t["scale"], f"{key}.scale", src)
            m[:3, :3] = np.diag(s if len(s) == 3 else np.append(s, 1.0))
        if "rotate" in t:
            ax, ay, az = np.radians(_vec(t["rotate"], f"{key}.rotate", src))
            rx = np.array([[1, 0, 0], [0, np.cos(ax), -np.sin(ax)], [0, np.sin(ax), np.cos(ax)]])
            ry = np.array([[np.cos(ay), 0, np.sin(ay)], [0, 1, 0], [-np.sin(ay), 0, np.cos(ay)]])
            rz = np.array([[np.cos(az), -np.sin(az), 0], [np.sin(az), np.cos(az), 0], [0, 0, 1]])
            m[:3, :3] = rz @ ry @ rx @ m[:3, :3]
        if "translate" in t:
            m[:3, 3] = _vec(t["translate"], f"{key}.translate", src)
    if abs(np.linalg.det(m[:3, :3])) < 1e-12:
        raise SceneError(f"{src}: '{key}' is singular (it flattens the object)")
    return m


def parse_section(table, parsers, where, src, target):
    _reject_unknown(table, parsers, where, src)
    for k, v in table.items():
        setattr(target, k, parsers[k](v, f"{where}{k}", src))


def parse_scene(data: dict, source: str = "<memory>", base_dir: Path | None = None,
                name: str | None = None) -> Scene:
    """Build a Scene from the dict of a TOML file, validating every key."""
    src = source
    _reject_unknown(data, {"c", "name", "description", "camera", "render", "frames",
                           "objects", "lights"}, "", src)
    # (1e300 overflowed the float32 View row, as times did: a float32 range both ways)
    c = _number(data.get("c", 1.0), "c", src, lo=1.0 / VECTOR_LIMIT, hi=VECTOR_LIMIT)
    camera = Camera()
    parse_section(_table(data.get("camera", {}), "camera", src), _CAMERA_KEYS, "camera.",
                   src, camera)
    if np.linalg.norm(camera.look_at - camera.position) == 0:
        raise SceneError(f"{src}: camera.look_at equals camera.position")
    fwd = camera.look_at - camera.position
    if np.linalg.norm(np.cross(fwd, camera.up)) <= 1e-9 * np.linalg.norm(fwd) * np.linalg.norm(camera.up):
        raise SceneError(f"{src}: camera.up is parallel to the viewing direction")
    render = RenderSettings()
    parse_section(_table(data.get("render", {}), "render", src), RENDER_KEYS, "render.",
                   src, render)
    if render.searchlight and not render.doppler:
        raise SceneError(f"{src}: render.searchlight = true needs render.doppler = true "
                         "(the D^5 radiance law acts on the Doppler-shifted spectrum)")

    frames = [Frame(CAMERA_FRAME, np.zeros(3))]
    raw_frames = data.get("frames", [])
    if not isinstance(raw_frames, list):
        raise SceneError(f"{src}: 'frames' must be an array of tables ([[frames]])")
    for i, f in enumerate(raw_frames):
        where = f"frames[{i}]."
        f = _table(f, f"frames[{i}]", src)
        _reject_unknown(f, {"name", "beta", "origin", "origin_time"}, where, src)
        if "name" not in f or "beta" not in f:
            raise SceneError(f"{src}: frames[{i}] needs 'name' and 'beta'")
        fname = _str(f["name"], where + "name", src)
        if any(fr.name == fname for fr in frames):
            raise SceneError(f"{src}: frames[{i}].name {fname!r} is used twice"
                             + (" ('camera' is the camera frame S)" if fname == CAMERA_FRAME else ""))
        origin = _vec(f.get("origin", [0.0, 0.0, 0.0]), where + "origin", src)
        origin_time = check_time(f.get("origin_time", 0.0), where + "origin_time", src)
        frames.append(Frame(fname, check_beta(_vec(f["beta"], where + "beta", src),
                                              f"{src}: {where}beta"),
                            origin, float(origin_time)))
    frame_names = {f.name for f in frames}

    objects = []
    raw_objects = data.get("objects", [])
    if not isinstance(raw_objects, list):
        raise SceneError(f"{src}: 'objects' must be an array of tables ([[objects]])")
    for i, o in enumerate(raw_objects):
        where = f"objects[{i}]."
        o = _table(o, f"objects[{i}]", src)
        if "shape" not in o:
            raise SceneError(f"{src}: objects[{i}] needs a 'shape' ({', '.join(SHAPES)})")
        shape = _str(o["shape"], where + "shape", src, SHAPES)
        _reject_unknown(o, _COMMON_OBJECT_KEYS | _SHAPE_KEYS[shape], where, src)
        frame = _str(o.get("frame", CAMERA_FRAME), where + "frame", src)
        if frame not in frame_names:
            raise SceneError(f"{src}: {where}frame {frame!r} is not a declared frame "
                             f"(declared: {', '.join(sorted(frame_names))})")
        material = Material()
        for k in _MATERIAL_KEYS:
            if k in o:
                setattr(material, k, _MATERIAL_KEYS[k](o[k], where + k, src))
        params = {k: (_size(o[k], where + k, src) if (shape, k) == ("plane", "size") else
                      _SHAPE_PARAM_PARSERS[k](o[k], where + k, src))
                  for k in _SHAPE_KEYS[shape] if k in o}
        if "transform" in o:
            params["transform"] = _transform(o["transform"], where + "transform", src)
        if shape == "mesh":
            if "path" not in o:
                raise SceneError(f"{src}: {where}path is required for a mesh")
            p = Path(params["path"])
            params["path"] = p if p.is_absolute() else (base_dir or Path.cwd()) / p
        name_o = _str(o.get("name", f"{shape}{i}"), where + "name", src)
        normals = _str(o.get("normals", "flat"), where + "normals", src, NORMALS)
        texture = None
        if "texture" in o:
            texture = Path(_str(o["texture"], where + "texture", src))
            if not texture.is_absolute():
                texture = (base_dir or Path.cwd()) / texture
        objects.append(SceneObject(shape, frame, params, material, name_o, normals, texture))

    lights = []
    raw_lights = data.get("lights", [])
    if not isinstance(raw_lights, list):
        raise SceneError(f"{src}: 'lights' must be an array of tables ([[lights]])")
    for i, li in enumerate(raw_lights):
        where = f"lights[{i}]."
        li = _table(li, f"lights[{i}]", src)
        _reject_unknown(li, {"frame", "position", "intensity", "blackbody"}, where, src)
        frame = _str(li.get("frame", CAMERA_FRAME), where + "frame", src)
        if frame not in frame_names:
            raise SceneError(f"{src}: {where}frame {frame!r} is not a declared frame")
        if "position" not in li:
            raise SceneError(f"{src}: {where}position is required")
        position = _vec(li["position"], where + "position", src)
        blackbody = None
        if "blackbody" in li:
            blackbody = _number(li["blackbody"], where + "blackbody", src, lo=1.0, hi=1e6)
        raw_i = li.get("intensity", 1.0 if blackbody else [1.0, 1.0, 1.0])
        if isinstance(raw_i, list):
            if blackbody is not None:
                raise SceneError(f"{src}: {where}intensity must be a scalar when blackbody is given")
            intensity = _vec(raw_i, where + "intensity", src)
            if np.any(intensity < 0):
                raise SceneError(f"{src}: {where}intensity must not be negative")
        else:
            s = _number(raw_i, where + "intensity", src, lo=0.0)
            intensity = np.array([s]) if blackbody is not None else np.full(3, s)
        lights.append(Light(frame, position, intensity, blackbody))

    return Scene(camera, render, frames, objects, lights, c,
                 name=name or _str(data.get("name", Path(source).stem), "name", src),
                 source=src, base_dir=base_dir or Path.cwd())


def builtin_names() -> list[str]:
    """Names of the built-in scenes (the .toml files shipped in tbuffer/scenes)."""
    return sorted(p.name[:-5] for p in resources.files("tbuffer.scenes").iterdir()
                  if p.name.endswith(".toml"))


def builtin_description(name: str) -> str:
    text = resources.files("tbuffer.scenes").joinpath(f"{name}.toml").read_text()
    return tomllib.loads(text).get("description", "")


def load_scene(name_or_path, width=None, height=None, beta=None, time=None) -> Scene:
    """Load a built-in scene by name or a TOML scene file by path, then apply overrides.

    beta (3,) replaces the velocity of every declared (moving) frame.
    """
    key = str(name_or_path)
    if key in builtin_names():
        text = resources.files("tbuffer.scenes").joinpath(f"{key}.toml").read_text()
        # files a built-in scene names (textures) ship beside it
        source, base_dir = f"built-in scene {key!r}", Path(str(resources.files("tbuffer.scenes")))
    else:
        path = Path(key)
        if not path.exists():
            raise SceneError(f"no scene {key!r}: not a file, and not a built-in "
                             f"({', '.join(builtin_names())})")
        if path.is_dir():
            raise SceneError(f"{key}: is a directory, not a scene file")
        try:
            text = path.read_text()
        except (OSError, UnicodeDecodeError) as e:
            raise SceneError(f"{key}: cannot read scene file ({e})") from None
        source, base_dir = str(path), path.resolve().parent
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise SceneError(f"{source}: not valid TOML ({e})") from None
    scene = parse_scene(data, source, base_dir, name=key if "built-in" in source else None)
    return scene.with_overrides(width=width, height=height, beta=beta, time=time)
