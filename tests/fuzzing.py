"""Property-based fuzzing of tbuffer's input surfaces (issue 29, item 1), shared by
tests/test_fuzz.py (seeded quick and slow runs) and bench/fuzz.py (N cases, a report).

A case is a folder of input files (a scene TOML, perhaps a mesh or a texture it names, or
a batch job file) and what to do with it: load the scene and render a tiny image with
either renderer in process, or load and expand the job. The property (`check_case`):
either an image or one TBufferError of one line, never another exception, never a warning
(numpy's included: warnings are errors while a case runs), never NaN or inf in RGB (T may
be -inf and Z +inf where nothing is visible: docs/conventions.md), never a stray file in
the case's folder.

Scenes are built from the keys docs/scenes.md documents plus junk keys, values of every
TOML type, unicode, huge arrays and extreme finite numbers; mesh (OBJ, PLY, STL, glTF/GLB)
and texture (PNG, EXR) files are valid small ones truncated, with bytes flipped or
inserted, or random bytes. Counts that multiply the work (subdivisions, lattice nodes,
imaging-time samples, ...) are drawn small when in range, so a case stays a few ms.
"""
from __future__ import annotations

import io
import json
import math
import os
import tempfile
import warnings
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from unittest import mock

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

# ----------------------------------------------------------------------------- TOML text

def toml_value(v) -> str:
    """v as a TOML inline value (tomllib reads it back as v; junk strings may not be
    valid TOML, which is a case like any other)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)              # JSON's escapes are TOML's (lone surrogates aside)
    if isinstance(v, (list, tuple)):
        for huge, text_ in _HUGE_TEXT:      # written once: a thousand items or more each
            if v is huge:
                return text_
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(str(k))} = {toml_value(x)}"
                               for k, x in v.items()) + "}"
    raise TypeError(type(v))


def toml_document(doc: dict) -> str:
    """A scene or job dict as TOML: tables of scalars as [sections], the rest inline."""
    top, tables = [], []
    for k, v in doc.items():
        key = json.dumps(str(k))
        if isinstance(v, dict):
            tables.append(f"[{key}]\n" + "".join(f"{json.dumps(str(a))} = {toml_value(b)}\n"
                                                 for a, b in v.items()))
        else:
            top.append(f"{key} = {toml_value(v)}\n")
    return "".join(top) + "\n".join(tables)


# ----------------------------------------------------------------------------- values

def pick(*options):
    """One of `options`, each equally likely (a repeated option weighs more): one choice and
    the option's own draws. Cheaper than st.one_of, which builds a filtered sampled_from at
    every draw and merges repeated options into one (an option given 4 times would weigh
    as 1)."""
    return st.sampled_from(options).flatmap(_itself)


def _itself(x):
    return x


def triple(element):
    """3 drawn from element, as a tuple (TOML writes it as an array): a tuple draws no
    length, cheaper than st.lists."""
    return st.tuples(element, element, element)


EXTREME = [0.0, -0.0, 1e-308, 5e-324, 1e-30, 1e30, 1e300, -1e300, 1.7976931348623157e308,
           -1.7976931348623157e308, 3.4e38, 1e7, -1e7, 0.5, 1.0, 0.999999999, 1 - 1e-16]
floats = pick(st.floats(-10, 10), st.floats(-10, 10), st.floats(-10, 10),
              st.sampled_from(EXTREME), st.floats(-1e30, 1e30))
sizes = pick(st.floats(0.05, 3), st.floats(0.05, 3), floats)     # radii, lengths
ints = pick(st.integers(-3, 20), st.sampled_from([2**31, 2**63 - 1, -2**63, 10**30]))
text = pick(st.sampled_from(["", "camera", "ship", "sphere", "lambert", "flat", "smooth",
                             "ü∂ß", "\u202e", "a\nb", "🚀", "..", "/"]),
            st.text(max_size=8))
scalars = pick(floats, ints, st.booleans(), text,
               st.sampled_from([math.nan, math.inf, -math.inf]))
# Scalars, and arrays and tables of them nested two deep (a fixed depth: st.recursive's
# draws cost several times these)
_junk1 = pick(scalars, st.lists(scalars, max_size=4),
              st.dictionaries(text, scalars, max_size=3))
junk = pick(scalars, scalars, st.lists(_junk1, max_size=4),
            st.dictionaries(text, _junk1, max_size=3))
# Huge for a scene: far past what any key takes and what a message may quote (80
# characters); not larger, since parsing the TOML was a third of the fuzz's time at 10x.
HUGE_ARRAYS = ([0.0] * 2000, [[1.0, 2.0, 3.0]] * 500, list(range(1000)))
huge_array = st.sampled_from(HUGE_ARRAYS)
_HUGE_TEXT: list = []
_HUGE_TEXT.extend((a, toml_value(a)) for a in HUGE_ARRAYS)
vec3 = triple(floats)
unit3 = triple(st.floats(0, 1))
# (a third each: the mix the tests have run, st.one_of having merged a repeated option)
beta3 = pick(triple(st.floats(-0.6, 0.6)), st.just([0.9999999, 0.0, 0.0]),
             st.just([1.0, 0.0, 0.0]))

_MAYBE: dict = {}


def maybe(good, p_junk=True):
    """Mostly `good`; about one in 20 junk of any type, one in 100 a huge array. Made once
    per strategy (see section)."""
    if not p_junk:
        return good
    if id(good) not in _MAYBE:
        _MAYBE[id(good)] = (pick(*[good] * 95, *[junk] * 4, huge_array), good)  # good: id lives
    return _MAYBE[id(good)][0]


# (a section's values: section() makes some of them junk)
CAMERA = {"position": vec3, "look_at": vec3, "up": vec3, "fov": st.floats(0.0, 200.0),
          "width": st.integers(-1, 12), "height": st.integers(-1, 12), "time": floats,
          "shutter": st.floats(0, 3), "samples": st.integers(0, 3),
          "seed": st.integers(-1, 100)}
RENDER = {"shading": st.sampled_from(["lambert", "flat", "phong"]),
          "ambient": st.floats(0, 2), "doppler": st.booleans(), "searchlight": st.booleans(),
          "shadows": st.booleans(), "background": unit3, "max_depth": st.integers(-1, 3),
          "spp": st.integers(0, 3), "fragments": st.integers(0, 4)}
SHAPE_PARAMS = {
    "sphere": {"center": vec3, "radius": sizes, "subdivisions": st.integers(-1, 2)},
    "box": {"center": vec3, "size": pick(sizes, vec3)},
    "plane": {"center": vec3, "normal": vec3, "size": pick(sizes, vec3),
              "divisions": st.integers(0, 4)},
    "cylinder": {"center": vec3, "radius": sizes, "height": sizes, "axis": vec3,
                 "sides": st.integers(2, 12)},
    "teapot": {"center": vec3, "scale": sizes, "tessellation": st.integers(0, 3)},
    "bars": {"center": vec3, "rows": st.integers(0, 3), "columns": st.integers(0, 3),
             "spacing": sizes, "bar_size": pick(sizes, vec3), "base": st.booleans()},
    "lattice": {"center": vec3, "count": st.integers(0, 3), "spacing": sizes,
                "node_radius": sizes, "rod_radius": sizes},
    "mesh": {"path": st.sampled_from(["mesh.obj", "missing.ply", "", "."])},
}
MATERIAL = {"color": unit3, "reflectivity": st.floats(0, 1.2), "transmission": st.floats(0, 1),
            "ior": st.floats(0.5, 11), "opacity": st.floats(0, 1),
            "normals": st.sampled_from(["flat", "smooth", "x"]),
            "texture": st.sampled_from(["tex.png", "missing.png"]),
            "transform": pick(
                st.fixed_dictionaries({}, optional={"translate": vec3, "rotate": vec3,
                                                    "scale": pick(floats, vec3)}),
                st.tuples(*[st.tuples(*[floats] * 4)] * 4))}


_SECTIONS: dict = {}
# which present key of a section (if any) is junk: one in 12 of them; a fifth of those a
# huge array (one integer per section, not one per key: the draws are the fuzz's cost)
JUNK_SLOT = st.integers(0, 11)
JUNK_OR_HUGE = pick(junk, junk, junk, junk, huge_array)


def section(spec: dict, extra_junk=True):
    """A table with some of spec's keys, each there or not (one drawn bit mask), their
    values drawn, perhaps one of them junk, and perhaps a junk key. Made once per spec (its
    values are module-level strategies): a strategy made afresh at every draw is validated
    afresh, which cost more than drawing from it."""
    key = (tuple(spec), tuple(id(v) for v in spec.values()), extra_junk)
    if key not in _SECTIONS:
        names = list(spec) + (["junk_ünknown"] if extra_junk else [])
        values = list(spec.values()) + ([junk] if extra_junk else [])
        mask = st.integers(0, 2 ** len(names) - 1)

        @st.composite
        def table(draw, keys=tuple(names)):   # (keys: a label of its own, for hypothesis's
            bits = draw(mask)                  # mutator, which swaps spans of one label)
            present = [i for i in range(len(names)) if bits >> i & 1]
            slot = draw(JUNK_SLOT) if present else None
            return {names[i]: draw(JUNK_OR_HUGE if j == slot else values[i])
                    for j, i in enumerate(present)}
        _SECTIONS[key] = (table(), spec)   # spec: its ids live
    return _SECTIONS[key][0]


@lru_cache(maxsize=None)
def _scene_doc_parts(shapes: tuple) -> dict:
    """scene_docs' strategies, made once (see section)."""
    return {
        "top": st.fixed_dictionaries({}, optional={
            "c": maybe(pick(st.floats(0.01, 10), st.sampled_from(EXTREME))),
            "name": maybe(text), "description": maybe(text)}),
        "frames": st.lists(st.fixed_dictionaries(
            {"name": maybe(st.sampled_from(["ship", "camera", "probe"])), "beta": maybe(beta3)},
            optional={"origin": maybe(vec3), "origin_time": maybe(floats)}), max_size=2),
        "count": st.integers(0, 3),
        "shape": maybe(st.sampled_from(shapes)),
        "frame": maybe(st.sampled_from(["camera", "ship", "nowhere"])),
        "lights": st.lists(st.fixed_dictionaries(
            {"position": maybe(vec3)},
            optional={"intensity": maybe(pick(floats, vec3)),
                      "blackbody": maybe(st.floats(0, 2e6)),
                      "frame": st.sampled_from(["camera", "ship"])}), max_size=2)}


@st.composite
def scene_docs(draw, shapes=tuple(SHAPE_PARAMS)) -> dict:
    parts = _scene_doc_parts(shapes)
    doc = draw(parts["top"])
    doc["camera"] = draw(section(CAMERA))
    if draw(st.booleans()):
        doc["render"] = draw(section(RENDER))
    frames = draw(parts["frames"])
    objects = []
    for _ in range(draw(parts["count"])):
        shape = draw(parts["shape"])
        params = SHAPE_PARAMS.get(shape, {}) if isinstance(shape, str) else {}
        obj = {"shape": shape}
        obj.update(draw(section({**params, **MATERIAL})))
        if draw(st.booleans()):
            obj["frame"] = draw(parts["frame"])
        objects.append(obj)
    lights = draw(parts["lights"])
    for key, rows in (("frames", frames), ("objects", objects), ("lights", lights)):
        if rows or draw(st.booleans()):
            doc[key] = rows
    return doc


# ----------------------------------------------------------------------------- files

def _box_mesh_files() -> dict[str, bytes]:
    """A small textured box in every mesh format (made once; trimesh writes them)."""
    import trimesh
    from PIL import Image as PILImage
    box = trimesh.creation.box()
    uv = np.random.default_rng(0).random((len(box.vertices), 2))
    box.visual = trimesh.visual.TextureVisuals(
        uv=uv, image=PILImage.new("RGB", (2, 2), (200, 100, 50)))
    out = {}
    for ext in ("obj", "ply", "stl", "glb"):
        data = box.export(file_type=ext)
        out[f"mesh.{ext}"] = data.encode() if isinstance(data, str) else bytes(data)
    out["mesh.stl_ascii.stl"] = trimesh.exchange.stl.export_stl_ascii(box).encode()
    out["mesh.ply_ascii.ply"] = trimesh.exchange.ply.export_ply(box, encoding="ascii")
    gltf = box.export(file_type="gltf", embed_buffers=True)
    out["mesh.gltf"] = gltf["model.gltf"]
    return out


def _texture_files() -> dict[str, bytes]:
    from PIL import Image as PILImage
    out = {}
    rng = np.random.default_rng(1)
    rgb = (rng.random((3, 4, 3)) * 255).astype(np.uint8)
    for name, im in (("rgb.png", PILImage.fromarray(rgb)),
                     ("rgba.png", PILImage.fromarray(rgb).convert("RGBA")),
                     ("grey16.png", PILImage.fromarray((rgb[..., 0].astype(np.uint16) * 257))),
                     ("palette.png", PILImage.fromarray(rgb).convert("P"))):
        b = io.BytesIO()
        im.save(b, format="PNG")
        out[name] = b.getvalue()
    from tbuffer.image import Image
    img = Image(rgb=rng.random((3, 4, 3)).astype(np.float32),
                t=np.zeros((3, 4), np.float32), z=np.zeros((3, 4), np.float32),
                prim_id=np.zeros((3, 4), np.uint32), obj_id=np.zeros((3, 4), np.uint32))
    with tempfile.TemporaryDirectory() as d:
        img.save(Path(d) / "t.exr")
        out["tex.exr"] = (Path(d) / "t.exr").read_bytes()
    return out


_SEEDS: dict[str, dict[str, bytes]] = {}


def seed_files(kind: str) -> dict[str, bytes]:
    if kind not in _SEEDS:
        _SEEDS[kind] = _box_mesh_files() if kind == "mesh" else _texture_files()
    return _SEEDS[kind]


@st.composite
def mutated(draw, seeds: dict[str, bytes]) -> tuple[str, bytes]:
    """(file name, bytes): a seed file as it is, truncated, with bytes flipped or inserted,
    or random bytes under its name."""
    name = draw(st.sampled_from(sorted(seeds)))
    data = bytearray(seeds[name])
    how = draw(st.sampled_from(["as is", "truncate", "flip", "insert", "random", "empty"]))
    if how == "truncate":
        data = data[:draw(st.integers(0, max(len(data) - 1, 0)))]
    elif how == "flip":
        for _ in range(draw(st.integers(1, 8))):
            i = draw(st.integers(0, len(data) - 1))
            data[i] = draw(st.integers(0, 255))
    elif how == "insert":
        i = draw(st.integers(0, len(data)))
        data[i:i] = draw(st.binary(min_size=1, max_size=64))
    elif how == "random":
        data = bytearray(draw(st.binary(max_size=256)))
    elif how == "empty":
        data = bytearray()
    suffix = name.rsplit(".", 1)[1]
    return f"input.{suffix}", bytes(data)


# ----------------------------------------------------------------------------- cases

@dataclass
class Case:
    """Files to write into a fresh folder, and what to run on them."""
    kind: str                       # "scene", "mesh", "texture", "toml_text", "job"
    files: dict[str, bytes]
    renderer: str = "tbuffer"       # or "raytrace"
    save: bool = False              # also write out.exr (the atomic rename)
    notes: dict = field(default_factory=dict)

    def describe(self) -> str:
        main = next(iter(self.files))
        lines = self.files[main].decode("utf-8", "replace").splitlines()
        head = "\n".join(line if len(line) < 160 else line[:150] + f" ... ({len(line)} chars)"
                         for line in lines[:40])
        others = ", ".join(f"{k} ({len(v)} bytes)" for k, v in list(self.files.items())[1:])
        return f"{self.kind} case ({self.renderer}), {main}:\n{head}\nwith: {others or '-'}"


SIMPLE_CAMERA = {"position": [0.0, 0.0, 4.0], "width": 12, "height": 10}


@st.composite
def scene_cases(draw) -> Case:
    doc = draw(scene_docs())
    files = {"scene.toml": toml_document(doc).encode("utf-8", "surrogatepass")}
    if any(isinstance(o, dict) and o.get("shape") == "mesh" for o in doc.get("objects", [])):
        files["mesh.obj"] = seed_files("mesh")["mesh.obj"]
    if any(isinstance(o, dict) and "texture" in o for o in doc.get("objects", [])):
        files["tex.png"] = seed_files("texture")["rgb.png"]
    return Case("scene", files, draw(st.sampled_from(["tbuffer", "tbuffer", "raytrace"])),
                draw(st.booleans()))


MULTIPLYING = ("count", "tessellation")          # lattice, teapot


@lru_cache(maxsize=None)
def _clean_parts() -> dict:
    """clean_scene_cases' strategies, made once (see section)."""
    near3 = pick(triple(st.floats(-10, 10)), vec3)     # (half each: as beta3)
    shapes = [k for k in SHAPE_PARAMS if k != "mesh"]
    return {
        "small": st.floats(-3, 3), "near3": near3,
        "position": pick(st.just([0.0, 0.0, 6.0]), near3), "size": st.integers(1, 12),
        "camera": st.fixed_dictionaries({}, optional={
            "time": floats, "shutter": st.floats(0, 2), "samples": st.integers(1, 3),
            "fov": st.floats(1, 179), "up": near3, "look_at": near3}),
        "render": st.fixed_dictionaries({}, optional={
            k: v for k, v in {"shading": st.sampled_from(["lambert", "flat"]),
                              "ambient": st.floats(0, 1), "doppler": st.booleans(),
                              "shadows": st.booleans(), "spp": st.integers(1, 2),
                              "fragments": st.integers(1, 3)}.items()}),
        "frame": st.fixed_dictionaries({}, optional={"origin": near3, "origin_time": floats}),
        "count": st.integers(1, 3), "shape": st.sampled_from(shapes),
        "frame_name": st.sampled_from(["camera", "ship"]), "z": st.floats(-8, -2),
        # the counts that multiply a shape's triangles always drawn (small): the defaults
        # are scenes' sizes (a lattice's 12^3 nodes: 152,064 triangles, ~0.6 s a case)
        "object": {shape: st.fixed_dictionaries(
            {k: v for k, v in SHAPE_PARAMS[shape].items() if k in MULTIPLYING},
            optional={k: v for k, v in {**SHAPE_PARAMS[shape], **MATERIAL}.items()
                      if k not in ("center", "texture", *MULTIPLYING)}) for shape in shapes},
        "kelvin": st.floats(1000, 20000),
        "renderer": st.sampled_from(["tbuffer", "tbuffer", "raytrace"])}


@st.composite
def clean_scene_cases(draw) -> Case:
    """Scenes whose keys and types are right (values still extreme at times): most render,
    so the renderers, not the parser, meet the numbers."""
    s = _clean_parts()
    small, near3 = s["small"], s["near3"]
    cam = {"position": draw(s["position"]),
           "width": draw(s["size"]), "height": draw(s["size"]),
           **draw(s["camera"])}
    doc = {"camera": cam, "render": draw(s["render"]),
           "frames": [{"name": "ship", "beta": draw(beta3), **draw(s["frame"])}]}
    objects = []
    for _ in range(draw(s["count"])):
        shape = draw(s["shape"])
        obj = {"shape": shape, "frame": draw(s["frame_name"]),
               "center": [draw(small), draw(small), draw(s["z"])]}
        obj.update(draw(s["object"][shape]))
        objects.append(obj)
    doc["objects"] = objects
    doc["lights"] = [{"position": draw(near3), "frame": draw(s["frame_name"])}]
    if doc["render"].get("doppler") and draw(st.booleans()):
        doc["lights"][0].update(intensity=1.0, blackbody=draw(s["kelvin"]))
    return Case("clean", {"scene.toml": toml_document(doc).encode()},
                draw(s["renderer"]), draw(st.booleans()))


@st.composite
def toml_text_cases(draw) -> Case:
    """Valid scene text cut short or with characters replaced: TOML syntax errors."""
    text_ = toml_document(draw(scene_docs(shapes=("sphere", "box"))))
    cut = draw(st.integers(0, len(text_)))
    junk_ = draw(st.text(max_size=5))
    return Case("toml_text", {"scene.toml": (text_[:cut] + junk_ + text_[cut + len(junk_):])
                              .encode("utf-8", "surrogatepass")})


@st.composite
def mesh_cases(draw) -> Case:
    name, data = draw(mutated(seed_files("mesh")))
    obj = {"shape": "mesh", "path": name, "center": None}
    obj.pop("center")
    obj.update(draw(st.fixed_dictionaries({}, optional={
        "normals": st.sampled_from(["flat", "smooth"]), "texture": st.just("tex.png"),
        "transform": st.just({"translate": [0.0, 0.0, -3.0]})})))
    doc = {"camera": dict(SIMPLE_CAMERA), "objects": [obj],
           "lights": [{"position": [0.0, 5.0, 5.0]}]}
    files = {"scene.toml": toml_document(doc).encode(), name: data}
    if "texture" in obj:
        files["tex.png"] = seed_files("texture")["rgb.png"]
    return Case("mesh", files, draw(st.sampled_from(["tbuffer", "raytrace"])))


@st.composite
def texture_cases(draw) -> Case:
    name, data = draw(mutated(seed_files("texture")))
    doc = {"camera": dict(SIMPLE_CAMERA),
           # Doppler palettes of a texture cost ~0.5 s: one case in four
           "render": {"doppler": draw(st.integers(0, 3)) == 0, "shading": "flat"},
           "frames": [{"name": "ship", "beta": [0.3, 0.0, 0.0]}],
           "objects": [{"shape": draw(st.sampled_from(["sphere", "box", "plane"])),
                        "frame": "ship", "texture": name, "center": [0.0, 0.0, -2.0]}]}
    if doc["objects"][0]["shape"] == "plane":
        doc["objects"][0]["normal"] = [0.0, 0.0, 1.0]
    return Case("texture", {"scene.toml": toml_document(doc).encode(), name: data},
                draw(st.sampled_from(["tbuffer", "raytrace"])))


SWEEP = {"mode": st.sampled_from(["zip", "product", "spiral"]),
         "time": pick(st.lists(floats, max_size=3),
                      st.fixed_dictionaries({"start": floats, "stop": floats,
                                             "count": pick(st.integers(-1, 3),
                                                           st.just(10**12))})),
         "beta": pick(st.lists(pick(beta3, st.floats(-1.1, 1.1)), max_size=3),
                      st.fixed_dictionaries({"start": beta3, "stop": beta3,
                                             "count": st.integers(0, 3)})),
         "beta.ship": st.lists(beta3, max_size=2),
         "position": st.lists(vec3, max_size=2), "look_at": st.lists(vec3, max_size=2)}


@lru_cache(maxsize=None)
def _job_doc() -> st.SearchStrategy:
    """job_cases' strategy, made once (see section)."""
    return st.fixed_dictionaries(
        {"scene": maybe(st.sampled_from(["spheres", "bars", "scene.toml", "nope", ""]))},
        optional={"renderer": maybe(st.sampled_from(["tbuffer", "raytrace", "opengl"])),
                  "output": maybe(st.sampled_from(
                      ["f/{index}.exr", "f/{index:04d}.png", "f/x.exr", "{bad}.exr",
                       "f/{time}.exr", "f/{index}.jpg", "{index!r}.exr", "{index:q}.exr",
                       "../{index}.exr", "/{index}.exr"])),
                  "width": maybe(st.integers(-1, 8)), "height": maybe(st.integers(-1, 8)),
                  "exposure": maybe(pick(floats, st.just("auto"))),
                  "tonemap": maybe(st.sampled_from(["clip", "reinhard", "x"])),
                  "render": section(RENDER), "sweep": section(SWEEP), "junk": junk})


JOB_SCENE = toml_document({"camera": dict(SIMPLE_CAMERA),
                           "frames": [{"name": "ship", "beta": [0.5, 0.0, 0.0]}],
                           "objects": [{"shape": "sphere", "frame": "ship",
                                        "center": [0.0, 0.0, -3.0]}]}).encode()


@st.composite
def job_cases(draw) -> Case:
    doc = draw(_job_doc())
    return Case("job", {"job.toml": toml_document(doc).encode("utf-8", "surrogatepass"),
                        "scene.toml": JOB_SCENE})


# The kinds of case and their shares of a run (fuzz): fixed counts in proportion, about
# those that one run of all kinds mixed gave on 2500 cases (scene 619, clean 939, toml_text
# 331, mesh 196, texture 204, job 211), where hypothesis's engine drew a kind's count
# anywhere from half to twice its share from one seed to the next.
KINDS = ((scene_cases(), 3), (clean_scene_cases(), 5), (toml_text_cases(), 2),
         (mesh_cases(), 1), (texture_cases(), 1), (job_cases(), 1))
any_case = pick(*[kind for kind, share in KINDS for _ in range(share)])   # one of any kind


def kind_counts(n: int) -> list[int]:
    """n cases shared out over KINDS in proportion (the remainder to the first kinds)."""
    total = sum(share for _, share in KINDS)
    counts = [n * share // total for _, share in KINDS]
    for i in range(n - sum(counts)):
        counts[i] += 1
    return counts


# ----------------------------------------------------------------------------- the property

class FuzzFailure(AssertionError):
    """A case broke the property: what it did and the case."""


_RENDERERS: dict = {}


def renderer(kind: str):
    if kind not in _RENDERERS:
        if kind == "tbuffer":
            import tbuffer
            _RENDERERS[kind] = tbuffer.Renderer()
        else:
            from raytrace_ref import RayTracer
            _RENDERERS[kind] = RayTracer(threads=2)
    return _RENDERERS[kind]


MAX_PIXELS = 16 * 16


def run_case(case: Case, folder: Path) -> str:
    """Run the case in `folder` (its files written there). Returns 'image', 'frames' or
    'error: ...'; raises FuzzFailure when the property fails."""
    from tbuffer.checks import EmptySceneWarning
    from tbuffer.errors import TBufferError
    for name, data in case.files.items():
        (folder / name).write_bytes(data)
    inputs = sorted(case.files)
    outcome = None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            # the project's own one-line warnings, meant for the user (checks.py, shadows.py)
            warnings.filterwarnings("ignore", category=EmptySceneWarning)
            warnings.filterwarnings("ignore", message="exact shadows: ", category=RuntimeWarning)
            try:
                if case.kind == "job":
                    outcome = _run_job(folder / "job.toml")
                else:
                    outcome = _run_scene(case, folder / "scene.toml", folder)
            except TBufferError as e:
                msg = str(e)
                if not msg or "\n" in msg.strip():
                    raise FuzzFailure(f"an error of {len(msg.splitlines())} lines: {msg!r}")
                outcome = f"error: {msg}"
    except FuzzFailure:
        raise
    except Exception as e:
        import traceback
        frames = traceback.extract_tb(e.__traceback__)
        at = next((f"{Path(f.filename).name}:{f.lineno} ({f.name})" for f in reversed(frames)
                   if "tbuffer" in f.filename or "raytrace_ref" in f.filename), "?")
        raise FuzzFailure(f"{type(e).__name__}: {e} [at {at}]") from e
    left = sorted(p.name for p in folder.iterdir())
    expected = inputs + (["out.exr"] if case.save and outcome == "image" else [])
    if left != sorted(expected):
        raise FuzzFailure(f"files left in the folder: {left}, expected {sorted(expected)}")
    return outcome


def _run_scene(case: Case, path: Path, folder: Path) -> str:
    import tbuffer
    scene = tbuffer.load_scene(path)
    cam = scene.camera
    if cam.width * cam.height > MAX_PIXELS:        # tiny images: the inputs are the point
        scene = scene.with_overrides(width=min(cam.width, 16), height=min(cam.height, 16))
    img = renderer(case.renderer).render(scene)
    check_image(img, scene)
    if case.save:
        img.save(folder / "out.exr")
    return "image"


def check_image(img, scene) -> None:
    h, w = scene.camera.height, scene.camera.width
    if img.rgb.shape != (h, w, 3):
        raise FuzzFailure(f"rgb shape {img.rgb.shape}, expected {(h, w, 3)}")
    if not np.all(np.isfinite(img.rgb)):
        raise FuzzFailure(f"{int((~np.isfinite(img.rgb)).sum())} NaN or inf values in RGB")
    covered = np.asarray(img.obj_id) != 0xFFFFFFFF
    t, z = np.asarray(img.t), np.asarray(img.z)
    if np.isnan(t).any() or np.isnan(z).any():
        raise FuzzFailure("NaN in T or Z")
    if not (np.all(np.isfinite(t[covered])) and np.all(np.isfinite(z[covered]))):
        raise FuzzFailure("inf in T or Z of a covered pixel")
    if np.any(t[~covered] != -np.inf) or np.any(z[~covered] != np.inf):
        raise FuzzFailure("background T is not -inf or Z not +inf")


def _run_job(path: Path) -> str:
    from tbuffer.tools.batch_job import expand_job, load_job
    frames = expand_job(load_job(path))
    return f"frames: {len(frames)}"


def _case_folders() -> str | None:
    """Where the case folders go: a RAM file system where there is one (Linux's /dev/shm).
    Creating and deleting a folder of files on the VM's ext4 /tmp took ~3 ms of waiting a
    case (0.5 ms of CPU), a tenth of a case's time; the folder's contents are the same."""
    shm = Path("/dev/shm")
    return str(shm) if shm.is_dir() and os.access(shm, os.W_OK | os.X_OK) else None


CASE_FOLDERS = _case_folders()


def check_case(case: Case) -> str:
    with tempfile.TemporaryDirectory(prefix="tbuffer-fuzz-", dir=CASE_FOLDERS) as d:
        try:
            return run_case(case, Path(d))
        except FuzzFailure as e:
            raise FuzzFailure(f"{e}\n{case.describe()}") from e.__cause__


def fuzz_settings(n: int, seed_derandomize: bool = True):
    """Seeded (derandomize: the same cases every run, in CI too), no example database, no
    deadline (the first case builds the kernels)."""
    return settings(max_examples=n, derandomize=seed_derandomize, database=None,
                    deadline=None, print_blob=False, report_multiple_bugs=True,
                    suppress_health_check=list(HealthCheck))


def import_local_modules() -> None:
    """Import every module of tbuffer and raytrace_ref. Hypothesis also draws constants
    found in the source of the local modules loaded at the time (providers.py,
    _get_local_constants), so without this a seeded run's cases would depend on which
    tests ran before it in the process (under pytest-xdist: on the scheduling)."""
    import importlib
    import pkgutil

    import raytrace_ref
    import tbuffer
    for package in (tbuffer, raytrace_ref):
        for module in pkgutil.walk_packages(package.__path__, package.__name__ + "."):
            try:
                importlib.import_module(module.name)
            except ImportError:             # an optional part's library is missing
                pass


def _fuzz_doppler_tables(scene, extra_colors=None):
    """spectral.cached_doppler_tables for the fuzz: built, never kept on disk (thousands of
    fuzzed sets would crowd the tables of real scenes out of the cache, spectral.py). In
    memory, the renderers' SceneCache keeps the recent sets already (prepared.py), so a
    palette that recurs is not built again."""
    from tbuffer import spectral
    return spectral.build_doppler_tables(scene, extra_colors=extra_colors)


def fuzz(n: int, strategy=None, on_case=None, seed: int | None = None,
         renderers: dict | None = None):
    """Run n seeded cases of `strategy` (default: every kind of KINDS, kind_counts(n) of
    each, one hypothesis run a kind); on_case(case, outcome) after each passing one.
    seed: None derandomizes (the same cases every run); an int picks another fixed set of
    cases (the slow tier runs its share in several seeded parts, which pytest-xdist can
    spread over the cores). renderers: {"tbuffer": ..., "raytrace": ...} to render with
    (the tests' shared ones); by default this module makes its own. Raises (hypothesis's
    shrunk failure, or an ExceptionGroup of them) if any fails."""
    from hypothesis import seed as with_seed
    from tbuffer import spectral
    import_local_modules()
    runs = ([(strategy, n)] if strategy is not None else
            [(kind, count) for (kind, _), count in zip(KINDS, kind_counts(n))])
    with mock.patch.object(spectral, "cached_doppler_tables", _fuzz_doppler_tables), \
            mock.patch.dict(_RENDERERS, renderers or {}):
        for cases, count in runs:
            if not count:
                continue

            @fuzz_settings(count)
            @given(cases)
            def prop(case):
                outcome = check_case(case)
                if on_case is not None:
                    on_case(case, outcome)
            (prop if seed is None else with_seed(seed)(prop))()
