"""The cross-check suite: `tbuffer validate` renders every case with two renderers, diffs them
(`tbuffer.diff.compare`), checks each renderer's emission times against the exact (float64)
planes of the triangles it reports, and for sphere scenes checks both against closed-form
spheres. When A and B disagree, the closed-form checks say which one is off. The closed
forms compute with `tbuffer.tools.reference` (textbook formulas, no tbuffer import), not with
the tbuffer.relativity and tbuffer.camera code the renderer uses.

Cases (`CASES`): the paper's scenes teapot and bars at rest, at 0.9c transverse and at 0.99c
towards the viewer; a single analytic sphere at 0.9c transverse and 0.99c approaching; the
built-in `spheres` (three inertial frames in one scene) at three imaging times.

Thresholds, per case, on the renderer pair (`THRESHOLDS`): primitive agreement >= 99%,
object agreement >= 99.9%, max |dT| <= 1e-3 on agreeing pixels, and both renderers see
something. Against the exact planes (`PLANE_THRESHOLDS`): per covered pixel, the pixel-centre
ray meets the plane of the triangle the renderer names at an S-distance s computed in float64
from the scene's meshes; max |T - (time - s/c)| <= 1e-3 and every ID must be a triangle of
the scene. Against the analytic spheres (`ANALYTIC_THRESHOLDS`), which have no triangles, the
comparison is by object: object agreement >= 99%, and the emission time of at most 0.1% of
the pixels that see the same sphere may fall outside the closed-form bracket
[time - S_FAR/c, T_sphere]: the icosphere lies between the true sphere and its inscribed
sphere, so a correct renderer's hit lies between the two (a plain |dT| bound would not do:
near the silhouette a grazing ray can meet the mesh much later than the sphere, and for an
approaching sphere an object-frame depth error is stretched by 1/Doppler in S). The 0.1%
allows for faces seen edge-on at the silhouette, whose float32 hit distance is ill-conditioned.

Renderers are named `tbuffer` (optionally `tbuffer@DEVICE`, an OpenCL device as for
`--device`) and `raytrace` (the Embree reference `raytrace_ref.RayTracer`, imported when
asked for). `tbuffer,tbuffer` cross-checks two devices, or one device against itself.

    from tbuffer.validate import run_suite
    results = run_suite(out_dir="out/validate", size=128)     # writes report.md / .html
"""
from __future__ import annotations

import fnmatch
import html
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import click
import numpy as np

from . import reference as ref_physics
from .diff import compare, to_json, write_heatmap, write_strip
from ..errors import TBufferError
from ..image import BACKGROUND_ID, Image, atomic_output
from ..scene import Scene, load_scene, parse_scene

DEFAULT_SIZE = 128
DEFAULT_RENDERERS = "tbuffer,raytrace"

# (metric key, comparison, limit): a case passes when every check holds.
THRESHOLDS = [
    ("prim_agreement", ">=", 0.99),
    ("obj_agreement", ">=", 0.999),
    ("t_max_abs", "<=", 1e-3),
    ("covered_a", ">=", 1),
    ("covered_b", ">=", 1),
]
PLANE_THRESHOLDS = [
    ("t_plane_max_abs", "<=", 1e-3),
    ("plane_unknown_ids", "<=", 0),
]
ANALYTIC_THRESHOLDS = [
    ("obj_agreement", ">=", 0.99),
    ("bracket_violation_fraction", "<=", 1e-3),
    ("covered_a", ">=", 1),
    ("covered_b", ">=", 1),
]


# ----------------------------------------------------------------------------- cases

def seen_at_rest_time(scene: Scene, obj_index: int = 0) -> float:
    """Imaging time at which the camera sees the centre of object `obj_index` where its
    rest-frame coordinates put it: the photon left the centre C' (object frame, centre of
    its mesh before any transform) at the S time t_E when the moving centre is at S position
    C'. Along b = beta/|beta| the centre moves as x_par(t) = C'_par/gamma + |beta| c t, so
    t_E = C'_par (1 - 1/gamma) / (|beta| c), and the imaging time is t_E + |C' - P| / c for
    the camera at P. At rest t_E = 0."""
    obj = scene.objects[obj_index]
    center = np.asarray(obj.params.get("center", (0.0, 0.0, 0.0)), np.float64)
    transform = obj.params.get("transform")
    if transform is not None:
        center = transform[:3, :3] @ center + transform[:3, 3]
    beta = scene.frames[scene.frame_index(obj.frame)].beta
    speed = float(np.linalg.norm(beta))
    t_emit = 0.0
    if speed > 0:
        along = float(center @ beta) / speed
        t_emit = along * (1.0 - 1.0 / ref_physics.gamma(beta)) / (speed * scene.c)
    return t_emit + float(np.linalg.norm(center - scene.camera.position)) / scene.c


def sphere_scene(beta, name: str = "sphere", center=(0.0, 0.0, -8.0)) -> Scene:
    """One lit icosphere (level 5, radius 1) at `center` (8 units ahead), moving with `beta`,
    at the imaging time that shows its centre at its rest-frame position, in the middle of
    the view."""
    data = {
        "name": name,
        "camera": {"position": [0.0, 0.0, 0.0], "look_at": list(map(float, center)), "fov": 40.0,
                   "width": 512, "height": 512, "time": 0.0},
        "render": {"shading": "lambert", "ambient": 0.1},
        "frames": [{"name": "ball", "beta": list(map(float, beta))}],
        "objects": [{"shape": "sphere", "frame": "ball", "center": list(map(float, center)),
                     "radius": 1.0, "subdivisions": 5, "color": [0.8, 0.6, 0.3]}],
        "lights": [{"frame": "ball", "position": [3.0, 6.0, -2.0],
                    "intensity": [60.0, 60.0, 60.0]}],
    }
    scene = parse_scene(data, source=f"validate case {name!r}")
    scene.camera.time = seen_at_rest_time(scene)
    return scene


@dataclass(frozen=True)
class Case:
    name: str
    description: str
    build: Callable[[], Scene]          # the scene at its own (full) size
    analytic: bool = False              # every object a sphere: check against closed form

    def scene(self, size: int | None) -> Scene:
        scene = self.build()
        if size is not None:
            scene = scene.with_overrides(width=size, height=size)
        return scene


def _builtin(name, beta=None, approach=False, time=None):
    def build():
        scene = load_scene(name, beta=beta, time=time)
        if approach:
            scene.camera.time = seen_at_rest_time(scene)
        return scene
    return build


CASES: list[Case] = [
    Case("teapot_rest", "teapot at rest (beta 0): the classical image", _builtin("teapot", (0, 0, 0))),
    Case("teapot_0.9c", "teapot passing at 0.9c, transverse (paper Figures 7-8)", _builtin("teapot")),
    Case("teapot_0.99c_approach", "teapot coming at the camera at 0.99c, seen where it rests",
         _builtin("teapot", (0, 0, 0.99), approach=True)),
    Case("bars_rest", "bar array at rest", _builtin("bars", (0, 0, 0))),
    Case("bars_0.9c", "bar array passing at 0.9c (paper Figures 3-4)", _builtin("bars")),
    Case("bars_0.99c_approach", "bar array approaching at 0.99c (paper Figure 6)",
         _builtin("bars_approach")),
    Case("sphere_0.9c", "one sphere at 0.9c transverse",
         lambda: sphere_scene((0.9, 0, 0), "sphere_0.9c"), analytic=True),
    # Seen where it rests, an object approaching at 0.99c is now ~100x closer: off-axis, so
    # that the camera is not inside the sphere at the imaging time.
    Case("sphere_0.99c_approach", "one sphere approaching at 0.99c, passing 1.6 units above "
         "the camera",
         lambda: sphere_scene((0, 0, 0.99), "sphere_0.99c_approach", (0.0, 1.6, -8.0)),
         analytic=True),
    Case("spheres", "three spheres in three frames (rest, 0.5c, -0.9c) in one scene",
         _builtin("spheres"), analytic=True),
    Case("spheres_t8", "the same scene two time units earlier (a frame of an animation)",
         _builtin("spheres", time=8.0), analytic=True),
    Case("spheres_t12", "the same scene two time units later", _builtin("spheres", time=12.0),
         analytic=True),
]


def select_cases(patterns: str | None) -> list[Case]:
    """Cases whose names match any of the comma-separated glob patterns (all when None)."""
    if not patterns:
        return list(CASES)
    pats = [p.strip() for p in patterns.split(",") if p.strip()]
    chosen = [c for c in CASES if any(fnmatch.fnmatchcase(c.name, p) for p in pats)]
    unmatched = [p for p in pats if not any(fnmatch.fnmatchcase(c.name, p) for c in CASES)]
    if unmatched or not chosen:
        raise TBufferError(f"--cases: no case matches {', '.join(unmatched) or patterns!r} "
                           f"(cases: {', '.join(c.name for c in CASES)})")
    return chosen


# ----------------------------------------------------------------------------- analytic spheres

def _ray_sphere(dir_object, m, radius):
    """Entry and exit S-distances (s0 <= s1) of the rays x'(s) = x'_from + s D' through a
    sphere of `radius` (m = x'_from - centre); NaN where a ray misses it."""
    qa = np.einsum("...i,...i", dir_object, dir_object)
    qb = dir_object @ m
    qc = float(m @ m) - radius * radius
    disc = qb * qb - qa * qc
    with np.errstate(invalid="ignore"):
        root = np.where(disc >= 0, np.sqrt(disc), np.nan)
        return (-qb - root) / qa, (-qb + root) / qa


def inscribed_radius(params: dict) -> float:
    """Radius of the largest sphere, about the centre, inside the icosphere mesh: the least
    distance from the centre to the plane of a face. The mesh lies between it and the sphere."""
    from ..shapes import build_mesh
    mesh = build_mesh("sphere", params)
    center = np.asarray(params.get("center", (0.0, 0.0, 0.0)), np.float64)
    tri = mesh.vertices[mesh.faces] - center
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    return float(np.min(np.abs(np.einsum("ij,ij->i", n, tri[:, 0]))))


def analytic_spheres(scene: Scene) -> Image:
    """Closed-form image of a scene made only of spheres (docs/conventions.md, "Physics"): per pixel the
    backward null ray x'(s) = x'_from + s D' in each sphere's rest frame meets the true sphere
    |x' - C'| = R at the smallest s > 0 over all spheres. T = time - s/c, Z = s, OBJ = that
    sphere's index; ID is background (no triangles); RGB is 0. The imaging time is
    camera.time (the suite's scenes have no shutter).

    extra["S_FAR"]: the farthest S-distance at which the renderers' icosphere can be hit
    along the pixel's ray: the entry into the inscribed sphere (`inscribed_radius`) where the
    ray meets it, else the exit from the true sphere. A correct mesh renderer's Z lies in
    [Z, S_FAR] wherever it sees the same sphere."""
    cam = scene.camera
    d = ref_physics.camera_rays(cam)                                # (H, W, 3) unit, float64
    best_s = np.full(d.shape[:2], np.inf)
    far_s = np.full(d.shape[:2], np.inf)
    best_obj = np.full(d.shape[:2], BACKGROUND_ID, np.uint32)
    for oi, obj in enumerate(scene.objects):
        if obj.shape != "sphere" or "transform" in obj.params:
            raise TBufferError(f"{scene.source}: analytic images need plain spheres; "
                               f"object {oi} is a {obj.shape}"
                               + (" with a transform" if obj.shape == "sphere" else ""))
        fr = scene.frames[scene.frame_index(obj.frame)]
        x_from, _, dir_object = ref_physics.backward_ray(cam.position, cam.time, d, fr.beta,
                                                         scene.c, fr.origin,
                                                         fr.origin_time)  # D', not unit
        center = np.asarray(obj.params.get("center", (0.0, 0.0, 0.0)), np.float64)
        radius = float(obj.params.get("radius", 1.0))
        m = x_from - center
        s0, s1 = _ray_sphere(dir_object, m, radius)
        i0, _ = _ray_sphere(dir_object, m, inscribed_radius(obj.params))
        with np.errstate(invalid="ignore"):
            hit = (s0 > 0) & (s0 < best_s)                   # camera outside: s0 > 0 in front
        best_s[hit] = s0[hit]
        far_s[hit] = np.where(np.isnan(i0), s1, i0)[hit]
        best_obj[hit] = oi
    seen = best_obj != BACKGROUND_ID
    t = np.where(seen, cam.time - best_s / scene.c, -np.inf).astype(np.float32)
    z = np.where(seen, best_s, np.inf).astype(np.float32)
    h, w = best_s.shape
    return Image(rgb=np.zeros((h, w, 3), np.float32), t=t, z=z,
                 prim_id=np.full((h, w), BACKGROUND_ID, np.uint32), obj_id=best_obj,
                 info={"renderer": "analytic spheres",
                       "channels": ["R", "G", "B", "T", "Z", "OBJ", "S_FAR"]},
                 extra={"S_FAR": far_s})


def bracket_check(img: Image, ref: Image, scene: Scene) -> dict:
    """On pixels where `img` sees the same sphere as the analytic `ref`: how many have an
    emission time outside [time - S_FAR/c, T_ref] (the icosphere lies between the inscribed
    and the true sphere), with a float32 allowance of 1e-5 (1 + |T|)."""
    same = (img.obj_id == ref.obj_id) & (ref.obj_id != BACKGROUND_ID)
    t = img.t[same].astype(np.float64)
    t_hi = ref.t[same].astype(np.float64)
    t_lo = scene.camera.time - ref.extra["S_FAR"][same] / scene.c
    tol = 1e-5 * (1.0 + np.abs(t_hi))
    bad = ~((t >= t_lo - tol) & (t <= t_hi + tol))
    n = int(same.sum())
    below = np.maximum(t_lo - tol - t, 0.0)
    above = np.maximum(t - t_hi - tol, 0.0)
    return {"bracket_pixels": n, "bracket_violations": int(bad.sum()),
            "bracket_violation_fraction": (int(bad.sum()) / n) if n else 0.0,
            "bracket_excess_max": float(np.max(np.maximum(below, above))) if n else 0.0}


def by_object(img: Image) -> Image:
    """The image with ID replaced by OBJ, so compare() judges objects (for the analytic
    images, which have no triangles)."""
    return Image(rgb=img.rgb, t=img.t, z=img.z, prim_id=img.obj_id, obj_id=img.obj_id,
                 info=img.info)


# ----------------------------------------------------------------------------- exact planes

def plane_distances(scene: Scene, img: Image) -> np.ndarray:
    """(H, W) float64: per covered pixel, the S-distance s at which the pixel-centre ray
    meets the plane of the triangle `img.prim_id` names, in float64 from the scene's meshes
    (docs/conventions.md, "Physics": x'(s) = x'_from + s D' in the triangle's rest frame; the plane of
    triangle (v0, v1, v2) with normal n is met at s = n.(v0 - x'_from) / n.D'). NaN where
    nothing is seen or the ID is not a triangle of the scene."""
    from ..shapes import build_mesh
    tris, frames = [], []
    for obj in scene.objects:
        mesh = build_mesh(obj.shape, obj.params)
        tris.append(np.asarray(mesh.vertices, np.float64)[mesh.faces])
        frames.append(np.full(len(mesh.faces), scene.frame_index(obj.frame)))
    s = np.full(img.t.shape, np.nan)
    if not tris:
        return s
    tris, frames = np.concatenate(tris), np.concatenate(frames)
    cam = scene.camera
    ys, xs = np.nonzero((img.prim_id != BACKGROUND_ID) & (img.prim_id < len(tris)))
    prim = img.prim_id[ys, xs].astype(np.int64)
    d = ref_physics.camera_rays(cam)[ys, xs]
    for f in np.unique(frames[prim]):
        sel = frames[prim] == f
        fr = scene.frames[f]
        x_from, _, dir_object = ref_physics.backward_ray(cam.position, cam.time, d[sel], fr.beta,
                                                         scene.c, fr.origin, fr.origin_time)
        tri = tris[prim[sel]]
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        with np.errstate(divide="ignore", invalid="ignore"):
            s[ys[sel], xs[sel]] = (np.einsum("ij,ij->i", n, tri[:, 0] - x_from)
                                   / np.einsum("ij,ij->i", n, dir_object))
    return s


def plane_check(img: Image, scene: Scene) -> dict:
    """|T - T_exact| on the pixels `img` covers, T_exact = time - s/c from
    plane_distances: how exactly a renderer computes the emission time of the event it
    chose, whatever the other renderer does."""
    s = plane_distances(scene, img)
    ok = np.isfinite(s)
    t_exact = scene.camera.time - s[ok] / scene.c
    from .diff import abs_difference
    d = abs_difference(img.t[ok], t_exact)
    covered = int((img.prim_id != BACKGROUND_ID).sum())
    return {"plane_pixels": int(ok.sum()), "plane_unknown_ids": covered - int(ok.sum()),
            "t_plane_max_abs": float(d.max()) if d.size else None,
            "t_plane_p99_abs": float(np.percentile(d, 99)) if d.size else None,
            "t_plane_mean_abs": float(d.mean()) if d.size else None}


# ----------------------------------------------------------------------------- renderers

@dataclass
class NamedRenderer:
    """A renderer (anything with .render(scene) -> Image) with the name reports show."""
    name: str
    renderer: object

    def render(self, scene: Scene) -> Image:
        return self.renderer.render(scene)


def make_renderer(spec: str) -> NamedRenderer:
    """'tbuffer', 'tbuffer@DEVICE' or 'raytrace' -> NamedRenderer."""
    kind, _, device = spec.strip().partition("@")
    if kind == "tbuffer":
        from ..pipeline.renderer import Renderer
        return NamedRenderer(spec.strip(), Renderer(device=device or None))
    if kind in ("raytrace", "raytrace_ref"):
        if device:
            raise TBufferError(f"renderer {spec!r}: the ray tracer takes no @DEVICE")
        try:
            from raytrace_ref import RayTracer
        except ImportError as e:
            raise TBufferError(f"the reference ray tracer is not available ({e}); "
                               "cross-check T-Buffer against itself with --renderers "
                               "tbuffer,tbuffer") from None
        return NamedRenderer("raytrace", RayTracer())
    raise TBufferError(f"unknown renderer {spec!r} (tbuffer, tbuffer@DEVICE or raytrace)")


def parse_renderers(specs: str) -> list[str]:
    parts = [p.strip() for p in specs.split(",")]
    if len(parts) != 2 or not all(parts):
        raise TBufferError(f"--renderers needs two renderers A,B (e.g. tbuffer,raytrace), "
                           f"got {specs!r}")
    return parts


# ----------------------------------------------------------------------------- running

@dataclass
class Check:
    key: str
    op: str
    limit: float
    value: float | None

    @property
    def ok(self) -> bool:
        if self.value is None or (isinstance(self.value, float) and math.isnan(self.value)):
            return False
        return self.value >= self.limit if self.op == ">=" else self.value <= self.limit

    def __str__(self):
        return f"{self.key} = {_fmt(self.value)} (needs {self.op} {self.limit:g})"


def evaluate(metrics: dict, thresholds=THRESHOLDS) -> list[Check]:
    return [Check(k, op, limit, metrics.get(k)) for k, op, limit in thresholds]


@dataclass
class Reference:
    """One renderer's image checked against a closed form ("exact planes", "closed-form
    spheres")."""
    renderer: str
    against: str
    metrics: dict
    checks: list[Check]

    @property
    def label(self) -> str:
        return f"{self.renderer} vs {self.against}"


@dataclass
class CaseResult:
    case: Case
    names: tuple[str, str]
    images: tuple[Image, Image]
    metrics: dict
    checks: list[Check]
    references: list[Reference] = field(default_factory=list)
    analytic_image: Image | None = None
    seconds: dict = field(default_factory=dict)

    @property
    def failures(self) -> list[str]:
        out = [f"{self.names[0]} vs {self.names[1]}: {c}" for c in self.checks if not c.ok]
        for ref in self.references:
            out += [f"{ref.label}: {c}" for c in ref.checks if not c.ok]
        return out

    @property
    def passed(self) -> bool:
        return not self.failures

    def summary(self) -> dict:
        return {"case": self.case.name, "description": self.case.description,
                "passed": self.passed, "failures": self.failures,
                "renderers": list(self.names), "metrics": self.metrics,
                "references": [{"renderer": r.renderer, "against": r.against,
                                "passed": all(c.ok for c in r.checks), "metrics": r.metrics}
                               for r in self.references],
                "seconds": self.seconds}


def run_case(case: Case, renderers, size: int | None = DEFAULT_SIZE) -> CaseResult:
    """Render `case` with both renderers (NamedRenderer-like) and evaluate every check:
    A against B; each renderer against the exact planes of the triangles it reports; for
    sphere cases each against the closed-form spheres. When A and B have the same name,
    the closed-form checks run for A only."""
    scene = case.scene(size)
    images, seconds = [], {}
    for i, r in enumerate(renderers):
        t0 = time.perf_counter()
        images.append(r.render(scene))
        seconds[f"{'ab'[i]}:{r.name}"] = time.perf_counter() - t0
    metrics = compare(images[0], images[1])
    result = CaseResult(case, (renderers[0].name, renderers[1].name), tuple(images), metrics,
                        evaluate(metrics), seconds=seconds)
    names = [r.name for r in renderers]
    checked = [(names[0], images[0])] + ([(names[1], images[1])] if names[1] != names[0] else [])
    for name, img in checked:
        m = plane_check(img, scene)
        result.references.append(Reference(name, "exact planes", m, evaluate(m, PLANE_THRESHOLDS)))
    if case.analytic:
        ref = analytic_spheres(scene)
        result.analytic_image = ref
        for name, img in checked:
            m = compare(by_object(img), by_object(ref), colour=False)
            m.update(bracket_check(img, ref, scene))
            result.references.append(Reference(name, "closed-form spheres", m,
                                               evaluate(m, ANALYTIC_THRESHOLDS)))
    return result


def save_case(result: CaseResult, folder, exr: bool = True) -> dict:
    """Write a case's previews, heat maps, strip (and EXRs) into `folder`; return the files
    written by role, relative to `folder`."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    a, b = result.images
    na, nb = result.names
    files = {"a": "a.png", "b": "b.png", "strip": "strip.png", "id": "id.png", "dt": "dt.png"}
    a.save(folder / files["a"])
    b.save(folder / files["b"])
    write_strip(folder / files["strip"], a, b, "flip", names=(f"A: {na}", f"B: {nb}"))
    write_heatmap(folder / files["id"], a, b, "id")
    write_heatmap(folder / files["dt"], a, b, "dt")
    if result.analytic_image is not None:
        files["analytic_id"] = "analytic_obj.png"
        write_heatmap(folder / files["analytic_id"], by_object(a),
                      by_object(result.analytic_image), "id",
                      title=f"OBJ, A ({na}) vs closed-form spheres")
    if exr:
        files["a_exr"], files["b_exr"] = "a.exr", "b.exr"
        a.save(folder / "a.exr")
        b.save(folder / "b.exr")
    with atomic_output(folder / "metrics.json") as tmp:
        tmp.write_text(to_json(result.summary()))
    files["metrics"] = "metrics.json"
    return files


def run_suite(out_dir=None, size: int | None = DEFAULT_SIZE, renderers=DEFAULT_RENDERERS,
              cases=None, exr: str = "failed", echo=None) -> list[CaseResult]:
    """Run `cases` (default all) with `renderers` ("A,B" specs or two renderer objects).
    With out_dir: write per-case images and out_dir/report.md, report.html, report.json.
    exr: "always", "failed" (default) or "never": when to save the rendered EXRs."""
    if isinstance(renderers, str):
        renderers = [make_renderer(s) for s in parse_renderers(renderers)]
    cases = list(CASES) if cases is None else list(cases)
    out_dir = Path(out_dir) if out_dir is not None else None
    if out_dir is not None:
        if out_dir.exists() and not out_dir.is_dir():
            raise TBufferError(f"--out {out_dir}: exists and is not a folder")
        out_dir.mkdir(parents=True, exist_ok=True)
    results, files = [], {}
    for case in cases:
        r = run_case(case, renderers, size)
        results.append(r)
        if out_dir is not None:
            keep_exr = exr == "always" or (exr == "failed" and not r.passed)
            files[case.name] = save_case(r, out_dir / case.name, exr=keep_exr)
        if echo:
            echo(f"{'ok  ' if r.passed else 'FAIL'} {case.name:24s} "
                 f"prim {_pct(r.metrics['prim_agreement'])}  obj {_pct(r.metrics['obj_agreement'])}  "
                 f"|dT| max {_fmt(r.metrics['t_max_abs'])}"
                 + "".join(f"\n       {f}" for f in r.failures))
    if out_dir is not None:
        write_report(out_dir, results, files, size)
    return results


# ----------------------------------------------------------------------------- reports

def _fmt(v):
    if v is None:
        return "n/a"
    if isinstance(v, float):
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return f"{v:.4g}"
    return str(v)


def _pct(v):
    if v is None:
        return "n/a"
    return "100%" if v == 1.0 else f"{v * 100:.3f}%"


COLUMNS = [("prim agr.", "prim_agreement", _pct), ("obj agr.", "obj_agreement", _pct),
           ("max abs dT", "t_max_abs", _fmt), ("p99 abs dT", "t_p99_abs", _fmt),
           ("PSNR dB", "psnr", _fmt), ("SSIM", "ssim", _fmt), ("FLIP", "flip_mean", _fmt)]


def _ref_text(ref: Reference) -> str:
    m = ref.metrics
    if ref.against == "exact planes":
        return (f"|T - T_plane| max {_fmt(m['t_plane_max_abs'])}, p99 {_fmt(m['t_plane_p99_abs'])}"
                f" on {m['plane_pixels']} pixels")
    return (f"object agreement {_pct(m['obj_agreement'])}, {m['bracket_violations']} of "
            f"{m['bracket_pixels']} pixels outside the T bracket; |T - T_sphere| p99 "
            f"{_fmt(m['t_p99_abs'])}, max {_fmt(m['t_max_abs'])}")


def _rows(results):
    for r in results:
        yield r, [fn(r.metrics.get(k)) for _, k, fn in COLUMNS]


def write_report(out_dir: Path, results: list[CaseResult], files: dict, size) -> None:
    """out_dir/report.md, report.html and report.json (each written atomically)."""
    names = results[0].names if results else ("A", "B")
    n_fail = sum(not r.passed for r in results)
    verdict = (f"**all {len(results)} cases pass**" if not n_fail
               else f"**{n_fail} of {len(results)} cases FAIL**")
    size_txt = f"{size}x{size}" if size else "full size"
    thresholds = ", ".join(f"{k} {op} {lim:g}" for k, op, lim in THRESHOLDS)
    a_thresholds = ", ".join(f"{k} {op} {lim:g}" for k, op, lim in ANALYTIC_THRESHOLDS)
    p_thresholds = ", ".join(f"{k} {op} {lim:g}" for k, op, lim in PLANE_THRESHOLDS)

    md = [f"# T-Buffer validation: A = {names[0]}, B = {names[1]}", "",
          f"{verdict} ({size_txt}). Thresholds, A vs B: {thresholds}. Each renderer against "
          f"the exact planes of the triangles it reports: {p_thresholds}. Against the "
          f"closed-form spheres (by object): {a_thresholds}. Colour metrics on the sRGB previews "
          "(FLIP: LDR-FLIP, A as reference).", "",
          "| case | result | " + " | ".join(c for c, _, _ in COLUMNS) + " |",
          "|---|---|" + "---|" * len(COLUMNS)]
    for r, cells in _rows(results):
        md.append(f"| [{r.case.name}](#{r.case.name.replace('.', '')}) | "
                  f"{'pass' if r.passed else '**FAIL**'} | " + " | ".join(cells) + " |")
    for r in results:
        f = files.get(r.case.name, {})
        md += ["", f"## {r.case.name}", "", r.case.description + ".", ""]
        md += [f"- FAIL: {x}" for x in r.failures] or ["- all checks pass"]
        md += [f"- {ref.label}: {_ref_text(ref)}" for ref in r.references]
        md.append("- render seconds: " + ", ".join(f"{k} {v:.3f}" for k, v in r.seconds.items()))
        md.append("")
        md.append(f"![A | B | FLIP]({r.case.name}/{f.get('strip', 'strip.png')})")
        md.append(f"![ID agreement]({r.case.name}/{f.get('id', 'id.png')}) "
                  f"![dT]({r.case.name}/{f.get('dt', 'dt.png')})"
                  + (f" ![A vs analytic]({r.case.name}/{f['analytic_id']})" if "analytic_id" in f else ""))
    md_text = "\n".join(md) + "\n"

    esc = html.escape
    h = ["<!doctype html><html><head><meta charset='utf-8'>",
         f"<title>T-Buffer validation: {esc(names[0])} vs {esc(names[1])}</title>",
         "<style>body{font-family:sans-serif;margin:2em}table{border-collapse:collapse}"
         "td,th{border:1px solid #ccc;padding:3px 8px;text-align:right}"
         "td:first-child{text-align:left}.fail{color:#c00;font-weight:bold}"
         "img{max-width:100%;vertical-align:top}</style></head><body>",
         f"<h1>T-Buffer validation: A = {esc(names[0])}, B = {esc(names[1])}</h1>",
         f"<p>{'All' if not n_fail else n_fail} of {len(results)} cases "
         f"{'pass' if not n_fail else 'FAIL'} ({esc(size_txt)}). Thresholds, A vs B: "
         f"{esc(thresholds)}. Against the exact planes: {esc(p_thresholds)}. "
         f"Against the closed-form spheres: {esc(a_thresholds)}.</p>",
         "<table><tr><th>case</th><th>result</th>"
         + "".join(f"<th>{esc(c)}</th>" for c, _, _ in COLUMNS) + "</tr>"]
    for r, cells in _rows(results):
        res = "pass" if r.passed else "<span class='fail'>FAIL</span>"
        h.append(f"<tr><td><a href='#{esc(r.case.name)}'>{esc(r.case.name)}</a></td><td>{res}</td>"
                 + "".join(f"<td>{esc(c)}</td>" for c in cells) + "</tr>")
    h.append("</table>")
    for r in results:
        f = files.get(r.case.name, {})
        h.append(f"<h2 id='{esc(r.case.name)}'>{esc(r.case.name)}</h2><p>{esc(r.case.description)}.</p><ul>")
        h += [f"<li class='fail'>FAIL: {esc(x)}</li>" for x in r.failures] or ["<li>all checks pass</li>"]
        h += [f"<li>{esc(ref.label)}: {esc(_ref_text(ref))}</li>" for ref in r.references]
        h.append("</ul>")
        for role in ("strip", "id", "dt", "analytic_id"):
            if role in f:
                h.append(f"<img src='{esc(r.case.name)}/{esc(f[role])}' alt='{role}'>")
        links = [f"<a href='{esc(r.case.name)}/{esc(f[k])}'>{k}</a>" for k in ("a_exr", "b_exr", "metrics") if k in f]
        if links:
            h.append("<p>" + " · ".join(links) + "</p>")
    h.append("</body></html>")

    report = {"renderers": list(names), "size": size, "passed": not n_fail,
              "thresholds": THRESHOLDS, "plane_thresholds": PLANE_THRESHOLDS,
              "analytic_thresholds": ANALYTIC_THRESHOLDS,
              "cases": [r.summary() for r in results]}
    for name, text in (("report.md", md_text), ("report.html", "\n".join(h) + "\n"),
                       ("report.json", to_json(report))):
        with atomic_output(out_dir / name) as tmp:
            tmp.write_text(text)


# ----------------------------------------------------------------------------- command

@click.command("validate")
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), default=Path("out/validate"),
              show_default=True, help="Folder for report.md, report.html, report.json and images.")
@click.option("--size", type=click.IntRange(8, 8192), default=DEFAULT_SIZE, show_default=True,
              help="Render every case at SIZE x SIZE pixels.")
@click.option("--full", is_flag=True, help="Render at the scenes' own size (512x512) instead.")
@click.option("--renderers", default=DEFAULT_RENDERERS, show_default=True,
              help="Two renderers A,B: tbuffer, tbuffer@DEVICE or raytrace.")
@click.option("--cases", "case_patterns", help="Comma-separated case names or globs (default: all).")
@click.option("--exr", type=click.Choice(["always", "failed", "never"]), default="failed",
              show_default=True, help="When to keep the rendered EXRs next to the report.")
@click.option("--list", "list_only", is_flag=True, help="List the cases and exit.")
def validate_command(out, size, full, renderers, case_patterns, exr, list_only):
    """Render the cross-check suite with two renderers, diff every case, write a report.

    Exit status 0 when every case meets its thresholds, 1 when any fails, 2 for bad input.
    """
    cases = select_cases(case_patterns)
    if list_only:
        for c in cases:
            click.echo(f"{c.name:24s} {c.description}{' [+ closed-form spheres]' if c.analytic else ''}")
        return
    results = run_suite(out, None if full else size, renderers, cases, exr, echo=click.echo)
    n_fail = sum(not r.passed for r in results)
    click.echo(f"{len(results) - n_fail} of {len(results)} cases pass; report: {out / 'report.md'}"
               f" and {out / 'report.html'}")
    if n_fail:
        sys.exit(1)     # cli.main runs click with standalone_mode=False: ctx.exit codes are lost


command = validate_command
