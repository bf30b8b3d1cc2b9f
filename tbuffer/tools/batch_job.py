"""Batch job files: parsing, sweep expansion, output names, and resume checks.

A job file (TOML) names a scene, a renderer, an output pattern and a sweep:

    scene = "bars"                          # built-in name, or a .toml path relative to this file
    renderer = "tbuffer"                    # or "raytrace", or "opengl" (the T-Buffer on OpenGL)
    output = "frames/frame_{index:04d}.exr" # relative to this file's folder unless absolute
    width = 256                             # optional image size overrides
    height = 256
    exr_compression = "zstd"                # optional: none, rle, zips, zip, piz, zstd
    png_compression = 1                     # optional: zlib level 0-9 of .png outputs
    [render]                                # optional scene render-setting overrides
    ambient = 0.2
    [sweep]
    mode = "zip"                            # or "product"
    beta = { start = [0.0, 0.0, 0.0], stop = [0.99, 0.0, 0.0], count = 12 }

Everything is checked before anything is rendered or written: `expand_job` builds every
frame's complete Scene, so a bad value in frame 317 is reported before frame 0 starts.
"""
from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import os
import string
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import SceneError, TBufferError
from ..image import EXR_COMPRESSIONS, check_png_compression, exr_compression
from ..scene import (RENDER_KEYS, VECTOR_LIMIT, Scene, builtin_names, check_size, load_scene,
                     parse_section)

RENDERERS = ("tbuffer", "raytrace", "opengl")   # opengl: the T-Buffer through OpenGL
JOB_KEYS = ("scene", "renderer", "output", "width", "height", "render", "sweep",
            "exposure", "tonemap", "exr_compression", "png_compression", "name",
            "description")
SWEEP_AXES = ("time", "beta", "position", "look_at")
SWEEP_MODES = ("zip", "product")
RANGE_KEYS = ("start", "stop", "count")
OUTPUT_SUFFIXES = (".exr", ".png")
PLACEHOLDERS = {
    "index": "frame number, 0, 1, 2, ... in sweep order",
    "scene": "the scene's name",
    "time": "the camera's imaging time",
    "speed": "|beta| of the first moving frame (0 when the scene has none)",
}


class JobError(TBufferError):
    """A job file is malformed or asks for something impossible."""


@dataclass
class Job:
    path: Path                 # the job file (resolved)
    scene_ref: str             # as written in the job file
    renderer: str
    output: str                # the pattern, as written
    base_scene: Scene
    render_overrides: dict[str, Any] = field(default_factory=dict)
    width: int | None = None
    height: int | None = None
    sweep_mode: str = "zip"
    axes: list[tuple[str, list]] = field(default_factory=list)   # (axis name, values)
    exposure: float | str = 0.0
    tonemap: str = "clip"
    # the encoders' settings (not in the frame key: they never change a pixel). zstd (at
    # image.EXR_ZSTD_LEVEL): the fastest lossless EXR compression, and the smallest
    # (tbuffer/image.py); zlib level 1: PNG encodes ~2x faster than level 6 for ~30% more
    # bytes
    exr_compression: str = "zstd"
    png_compression: int = 1

    @property
    def folder(self) -> Path:
        return self.path.parent


@dataclass
class FrameSpec:
    index: int
    output: Path
    params: dict[str, Any]     # JSON-able: what this frame sets (for the manifest)
    scene: Scene               # the complete scene of this frame
    key: str                   # fingerprint of everything that determines the output file


# ----------------------------------------------------------------------------- parsing

def _err(src, msg):
    return JobError(f"{src}: {msg}")


def _num(v, what, src):
    # within the scene's VECTOR_LIMIT, as times and coordinates of scene files (abs(): no
    # OverflowError for TOML integers beyond any float; nan fails the comparison)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not abs(v) <= VECTOR_LIMIT:
        raise _err(src, f"{what} must be a finite number within +-{VECTOR_LIMIT:g}, got "
                        f"{v!r}")
    return float(v)


def _vec3(v, what, src):
    if not isinstance(v, list) or len(v) != 3:
        raise _err(src, f"{what} must be a list of 3 numbers [x, y, z], got {v!r}")
    return [_num(x, f"{what}[{i}]", src) for i, x in enumerate(v)]


def _axis_values(name: str, spec, src: str, kind: str) -> list:
    """Values of one sweep axis: a {start, stop, count} range (stop included) or a list.

    kind: "number" (time), "vector" (position, look_at) or "beta" (a vector, or a number
    meaning a speed along the frame's direction of motion in the scene).
    """
    what = f"sweep.{name}"

    def value(v, w):
        if kind == "number":
            return _num(v, w, src)
        if kind == "vector":
            return _vec3(v, w, src)
        if isinstance(v, list):
            return _vec3(v, w, src)
        return _num(v, w, src)

    if isinstance(spec, dict):
        unknown = sorted(set(spec) - set(RANGE_KEYS))
        if unknown:
            raise _err(src, f"{what}: unknown key {unknown[0]!r} in a range "
                            f"(a range is {{ start, stop, count }})")
        missing = [k for k in RANGE_KEYS if k not in spec]
        if missing:
            raise _err(src, f"{what}: a range needs start, stop and count (missing: "
                            f"{', '.join(missing)})")
        count = spec["count"]
        if isinstance(count, bool) or not isinstance(count, int):
            raise _err(src, f"{what}.count must be a positive integer, got {count!r}")
        if count <= 0:
            raise _err(src, f"{what}.count must be a positive integer, got {count}")
        start, stop = value(spec["start"], f"{what}.start"), value(spec["stop"], f"{what}.stop")
        if isinstance(start, list) != isinstance(stop, list):
            raise _err(src, f"{what}: start and stop must both be numbers or both be vectors")
        values = np.linspace(np.asarray(start), np.asarray(stop), count)
        return [v.tolist() if isinstance(start, list) else float(v) for v in values]
    if isinstance(spec, list):
        if not spec:
            raise _err(src, f"{what}: the list of values is empty")
        if kind == "vector" and not isinstance(spec[0], list):
            raise _err(src, f"{what}: explicit values are a list of [x, y, z] vectors, "
                            f"e.g. [[0, 0, 0], [1, 0, 0]]; got {spec!r}")
        return [value(v, f"{what}[{i}]") for i, v in enumerate(spec)]
    raise _err(src, f"{what} must be a {{ start, stop, count }} range or a list of values, "
                    f"got {spec!r}")


def check_exr_compression(name, src: str) -> str:
    """One of EXR_COMPRESSIONS that the installed OpenEXR writes, else JobError."""
    if name not in EXR_COMPRESSIONS:
        raise _err(src, f"exr_compression = {name!r} is not one of {', '.join(EXR_COMPRESSIONS)}")
    try:
        exr_compression(name)
    except TBufferError as e:
        raise _err(src, f"exr_compression: {e}") from None
    return name


def _resolve_scene(ref: str, folder: Path, src: str) -> Scene:
    if not isinstance(ref, str) or not ref:
        raise _err(src, f"'scene' must be a built-in name or a .toml path, got {ref!r}")
    path = Path(ref)
    if not path.is_absolute():
        path = folder / path
    looks_like_path = ref.endswith(".toml") or "/" in ref or "\\" in ref
    if not looks_like_path and ref in builtin_names():
        return load_scene(ref)
    if path.is_file():
        return load_scene(path)
    raise _err(src, f"scene {ref!r} not found: no file {path}, and not a built-in scene "
                    f"({', '.join(builtin_names())})")


def load_job(path) -> Job:
    """Read and check a job file. Raises JobError (or SceneError) naming the problem."""
    path = Path(path)
    src = str(path)
    if not path.is_file():
        raise JobError(f"{src}: no such job file")
    try:
        data = tomllib.loads(path.read_text())
    except (OSError, UnicodeDecodeError) as e:
        raise _err(src, f"cannot read the job file ({e})") from None
    except tomllib.TOMLDecodeError as e:
        raise _err(src, f"not valid TOML ({e})") from None
    path = path.resolve()
    unknown = sorted(set(data) - set(JOB_KEYS))
    if unknown:
        raise _err(src, f"unknown key {unknown[0]!r} (allowed: {', '.join(JOB_KEYS)})")
    for k in ("scene", "output"):
        if k not in data:
            raise _err(src, f"'{k}' is required")
    renderer = data.get("renderer", "tbuffer")
    if renderer not in RENDERERS:
        raise _err(src, f"renderer = {renderer!r} is not one of {', '.join(RENDERERS)}")
    output = data["output"]
    if not isinstance(output, str) or not output.strip():
        raise _err(src, f"'output' must be a file name pattern such as "
                        f"'frames/frame_{{index:04d}}.exr', got {output!r}")
    scene = _resolve_scene(data["scene"], path.parent, src)

    job = Job(path=path, scene_ref=data["scene"], renderer=renderer, output=output,
              base_scene=scene)
    for k in ("width", "height"):
        if k in data:
            try:
                setattr(job, k, check_size(data[k], k, src))
            except SceneError as e:
                raise JobError(str(e)) from None
    if "render" in data:
        if not isinstance(data["render"], dict):
            raise _err(src, "[render] must be a table of scene render settings")
        probe = dataclasses.replace(scene.render)
        try:
            parse_section(data["render"], RENDER_KEYS, "render.", src, probe)
        except SceneError as e:
            raise JobError(str(e)) from None
        job.render_overrides = {k: getattr(probe, k) for k in data["render"]}
    if "exposure" in data:
        e = data["exposure"]
        if e != "auto":
            e = _num(e, "exposure (stops, or \"auto\")", src)
        job.exposure = e
    if "tonemap" in data:
        if data["tonemap"] not in ("clip", "reinhard"):
            raise _err(src, f"tonemap = {data['tonemap']!r} is not one of clip, reinhard")
        job.tonemap = data["tonemap"]
    if "exr_compression" in data:
        job.exr_compression = check_exr_compression(data["exr_compression"], src)
    if "png_compression" in data:
        try:
            job.png_compression = check_png_compression(data["png_compression"],
                                                        f"{src}: png_compression")
        except TBufferError as e:
            raise JobError(str(e)) from None

    sweep = data.get("sweep", {})
    if not isinstance(sweep, dict):
        raise _err(src, "[sweep] must be a table")
    mode = sweep.get("mode", "zip")
    if mode not in SWEEP_MODES:
        raise _err(src, f"sweep.mode = {mode!r} is not one of {', '.join(SWEEP_MODES)}")
    job.sweep_mode = mode
    moving = [f.name for f in scene.frames[1:]]
    for name, spec in sweep.items():
        if name == "mode":
            continue
        if name not in SWEEP_AXES:
            raise _err(src, f"unknown sweep key {name!r} (allowed: mode, "
                            f"{', '.join(SWEEP_AXES)}; beta.FRAME for one frame)")
        if name in ("time",):
            job.axes.append((name, _axis_values(name, spec, src, "number")))
        elif name in ("position", "look_at"):
            job.axes.append((name, _axis_values(name, spec, src, "vector")))
        else:  # beta: a range/list for every moving frame, or a table of frames
            if not moving:
                raise _err(src, f"sweep.beta given, but scene {job.scene_ref!r} declares no "
                                "moving [[frames]]")
            if isinstance(spec, dict) and not (set(spec) & set(RANGE_KEYS)):
                if not spec:
                    raise _err(src, "sweep.beta is an empty table")
                for fname, fspec in spec.items():
                    if fname not in moving:
                        raise _err(src, f"sweep.beta.{fname}: scene {job.scene_ref!r} has no "
                                        f"moving frame {fname!r} (its frames: "
                                        f"{', '.join(moving)})")
                    job.axes.append((f"beta.{fname}",
                                     _axis_values(f"beta.{fname}", fspec, src, "beta")))
            else:
                job.axes.append(("beta", _axis_values("beta", spec, src, "beta")))
    if mode == "zip" and job.axes:
        lengths = {n: len(v) for n, v in job.axes}
        if len(set(lengths.values())) > 1:
            desc = ", ".join(f"{n} has {k}" for n, k in lengths.items())
            raise _err(src, f"sweep mode 'zip' needs equal lengths, but {desc} values "
                            "(use mode = \"product\" for every combination)")
    return job


# ----------------------------------------------------------------------------- expansion

def _combinations(job: Job) -> list[dict[str, Any]]:
    if not job.axes:
        return [{}]
    names = [n for n, _ in job.axes]
    if job.sweep_mode == "zip":
        rows = zip(*(v for _, v in job.axes))
    else:
        rows = itertools.product(*(v for _, v in job.axes))
    return [dict(zip(names, row)) for row in rows]


def _apply_beta(scene: Scene, frame_name: str, value, src: str, where: str):
    fr = scene.frames[scene.frame_index(frame_name)]
    if isinstance(value, list):
        beta = np.array(value, dtype=np.float64)
    else:
        speed = float(np.linalg.norm(fr.beta))
        if speed == 0.0:
            raise _err(src, f"{where}: a speed ({value}) needs a direction, but frame "
                            f"{frame_name!r} is at rest in the scene; give a vector [bx, by, bz]")
        beta = fr.beta / speed * value
    try:
        scene.set_frame_beta(frame_name, beta, f"{where} (frame {frame_name!r})")
    except SceneError as e:
        raise _err(src, str(e)) from None


def _plain(v):
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, Path):
        return str(v)
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in sorted(v.items())}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    return v


def scene_fingerprint(scene: Scene) -> dict:
    """Everything about a scene that determines the rendered image (not where it came from)."""
    return {
        "c": scene.c,
        "camera": _plain(vars(scene.camera)),
        "render": _plain(vars(scene.render)),
        # origin events only when set, so default scenes keep their earlier keys
        "frames": [[f.name, _plain(f.beta)]
                   + ([_plain(f.origin), f.origin_time] if f.has_origin else [])
                   for f in scene.frames],
        "objects": [[o.shape, o.frame, o.name, _plain(o.params), _plain(vars(o.material))]
                    for o in scene.objects],
        "lights": [[li.frame, _plain(li.position), _plain(li.intensity), li.blackbody]
                   for li in scene.lights],
    }


def frame_key(renderer: str, scene: Scene, extra: dict | None = None) -> str:
    blob = json.dumps({"renderer": renderer, "scene": scene_fingerprint(scene),
                       "extra": extra or {}}, sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:20]


def _check_pattern(pattern: str, src: str):
    try:
        fields = list(string.Formatter().parse(pattern))
    except ValueError as e:
        raise _err(src, f"output pattern {pattern!r} is malformed ({e}); write literal braces "
                        "as {{ and }}") from None
    for _, name, _, _ in fields:
        if name is None:
            continue
        if name not in PLACEHOLDERS:
            shown = "{" + name + "}" if name else "{}"
            raise _err(src, f"output pattern {pattern!r}: unknown placeholder {shown} "
                            f"(known: {', '.join('{' + p + '}' for p in PLACEHOLDERS)})")
    suffix = Path(pattern).suffix.lower()
    if suffix not in OUTPUT_SUFFIXES:
        raise _err(src, f"output pattern {pattern!r} must end in .exr (all channels) or .png "
                        f"(preview), not {suffix or 'nothing'!r}")


def expand_job(job: Job) -> list[FrameSpec]:
    """Every frame of the job, with its complete scene and output path. Checks everything:
    bad values, output pattern errors and two frames sharing one file raise JobError."""
    src = str(job.path)
    _check_pattern(job.output, src)
    base = job.base_scene.with_overrides(width=job.width, height=job.height)
    for k, v in job.render_overrides.items():
        setattr(base.render, k, v)
    moving = [f.name for f in base.frames[1:]]
    frames: list[FrameSpec] = []
    seen: dict[Path, int] = {}
    png = Path(job.output).suffix.lower() == ".png"
    extra = {"exposure": job.exposure, "tonemap": job.tonemap} if png else {}
    for index, combo in enumerate(_combinations(job)):
        scene = base.copy()
        cam = scene.camera
        where = f"frame {index}"
        for name, value in combo.items():
            if name == "time":
                cam.time = value
            elif name == "position":
                cam.position = np.array(value)
            elif name == "look_at":
                cam.look_at = np.array(value)
            elif name == "beta":
                for fname in moving:
                    _apply_beta(scene, fname, value, src, f"{where}: sweep.beta")
            else:
                fname = name.split(".", 1)[1]
                _apply_beta(scene, fname, value, src, f"{where}: sweep.{name}")
        fwd = cam.look_at - cam.position
        if np.linalg.norm(fwd) == 0:
            raise _err(src, f"{where}: camera look_at equals position {cam.position.tolist()}")
        if np.linalg.norm(np.cross(fwd, cam.up)) <= 1e-9 * np.linalg.norm(fwd) * np.linalg.norm(cam.up):
            raise _err(src, f"{where}: camera up {cam.up.tolist()} is parallel to the viewing "
                            "direction")
        speed = float(np.linalg.norm(scene.frames[1].beta)) if len(scene.frames) > 1 else 0.0
        try:
            name = job.output.format(index=index, scene=scene.name, time=float(cam.time),
                                     speed=speed)
        except (ValueError, TypeError) as e:
            raise _err(src, f"output pattern {job.output!r}: {e}") from None
        out = Path(name)
        if not out.is_absolute():
            out = job.folder / out
        out = Path(os.path.normpath(out))  # "a//b", "./a", "a/../b": one spelling per file
        if out in seen:
            raise _err(src, f"output pattern {job.output!r} maps frames {seen[out]} and {index} "
                            f"to the same file {out} (add {{index}} to the pattern)")
        seen[out] = index
        params = {"time": float(cam.time),
                  "beta": {f.name: f.beta.tolist() for f in scene.frames[1:]},
                  "position": cam.position.tolist(), "look_at": cam.look_at.tolist(),
                  "width": cam.width, "height": cam.height}
        frames.append(FrameSpec(index, out, params, scene, frame_key(job.renderer, scene, extra)))
    return frames


# ----------------------------------------------------------------------------- resume

def output_state(frame: FrameSpec, recorded_key: str | None = None) -> str:
    """'missing', 'complete' (readable, expected size and channels, same job parameters),
    'stale' (complete, but rendered with other parameters) or 'incomplete'.

    The parameters are compared through the frame key: stored in an EXR's header, and in
    the manifest of the previous run (`recorded_key`) for PNG and EXR alike."""
    path = frame.output
    if recorded_key is not None and recorded_key != frame.key and path.exists():
        return "stale"
    if not path.exists():
        return "missing"
    if not path.is_file():
        raise TBufferError(f"{path}: output exists and is not a file")
    cam = frame.scene.camera
    try:
        if path.suffix.lower() == ".exr":
            from ..image import read_exr
            img = read_exr(path)
            if (img.height, img.width) != (cam.height, cam.width):
                return "incomplete"
            if not {"R", "G", "B", "T", "Z", "ID", "OBJ"} <= set(img.info.get("channels", [])):
                return "incomplete"
            batch = img.info.get("batch")
            key = batch.get("key") if isinstance(batch, dict) else None
            if key is not None and key != frame.key:
                return "stale"
            return "complete"
        from PIL import Image as PILImage
        with PILImage.open(path) as im:
            im.load()
            if im.size != (cam.width, cam.height):
                return "incomplete"
        return "complete"
    except Exception:
        return "incomplete"
