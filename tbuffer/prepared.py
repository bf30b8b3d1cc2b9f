"""The prepared scene: the model's work on a Scene, done once per scene change, before any
stage runs (docs/ARCHITECTURE.md, "Data flow"; DESIGN.md section 6).

    prepared = prepare(scene, cache)              # the model: geometry, materials, textures,
                                                  # lights, Doppler tables, time-free checks
    img = Renderer().render(prepared, t)          # a back end: its stages, top to bottom
    img = RayTracer().render(prepared, t)         # (render_frame(prepared, t): the same)

A back end's frame reads what it needs from the model as fields of the PreparedScene. Per
imaging time it calls back into the model only for what depends on that time: the exposure's
imaging times (camera.exposure_times), the camera-inside check at those times
(checks.check_camera_outside), the imaging event in every frame's coordinates
(relativity.object_from_camera) and, in the tracer's Doppler shading, the spectra integrated
per hit (spectral.doppler_rgb_direct). tests/test_prepared.py pins that list.

SceneCache keeps what is costly between scenes, each part under its own key: the geometry
under geometry_key (the objects and their materials), the Doppler tables under their key
(colours, light spectra, velocity ranges). A frame at a new imaging time prepares nothing;
a change of velocity rebuilds only what depends on it (the Doppler tables when a velocity
range grows; the back ends' frame boosts and shadow worldlines, under their own keys).
"""
from __future__ import annotations

import time as _time
import weakref
from dataclasses import dataclass
from functools import lru_cache
from types import MappingProxyType

import numpy as np

from .camera import CameraBasis, imaging_times, subpixel_offsets
from .checks import check_host_memory, vertex_extents, warn_if_empty
from .geometry import SceneGeometry, build_geometry, geometry_key
from .lights import light_rgb
from .relativity import FrameMotions, event_matrix, event_offset, frame_motions, gamma_of
from .scene import Scene
from .shapes import built_triangles

DOPPLER_TABLE_SETS = 8          # Doppler table sets kept on the host (switching scenes)

# What any SceneCache of the process holds, by key, shared with the others (one scene
# rendered by both renderers, or by the viewer's and a compare's, is built once). Weak
# references: nothing here outlives the caches that keep it.
_LIVE_GEOMETRY: weakref.WeakValueDictionary = weakref.WeakValueDictionary()
_LIVE_TABLES: weakref.WeakValueDictionary = weakref.WeakValueDictionary()


@dataclass(frozen=True)
class PreparedLights:
    """`count` (L) point lights: frame (L,) int64 the index of the frame each is at rest in,
    position (L, 3) float64 in that frame's rest coordinates, rgb (L, 3) float64 radiant
    intensity (lights.light_rgb); spectrum: per light the (shape key, scale) of
    spectral.light_spectrum, with Doppler shading only (else None)."""
    count: int
    frame: np.ndarray
    position: np.ndarray
    rgb: np.ndarray
    spectrum: tuple | None = None


@dataclass(frozen=True)
class PreparedDoppler:
    """The spectral Doppler shading's model data (docs/doppler.md): the tables
    (spectral.DopplerTables), the palettes of textured or base-coloured triangles
    (textures.DopplerPalettes; None when there are none), the XYZ -> linear RGB matrix, the
    tables' light row, and `key`: changes whenever any of them would."""
    tables: object
    palettes: object | None
    xyz_to_rgb: np.ndarray
    light_table_row: int
    key: tuple


@dataclass(frozen=True)
class PreparedScene:
    """Everything the back ends need from the model for one scene, at any imaging time.

    scene: the Scene it came from (it must not change while prepared: prepare again);
    source, name: for messages and Image.info.
    geometry (geometry.SceneGeometry) under geometry_key; triangle_count and
    translucent_count (triangles of objects with opacity < 1) as plain ints.
    Camera: basis (camera.CameraBasis, its pixel grid's vectors as fields), time (the
    imaging time of the scene's camera, a frame's default), shutter, samples, seed (the
    exposure: camera.exposure_times; time_count imaging times a frame), spp and subpixel: per
    imaging-time index the (spp, 2) sub-pixel positions (camera.subpixel_offsets; they do
    not depend on the time).
    Settings: c, ambient, background (3,), lambert (shading = "lambert"), shadows,
    searchlight, fragments (A-Buffer slots), max_depth (the tracer's recursion).
    Frames: frames (the scene's Frame records), frame_beta (F, 3), frame_gamma (F,),
    frame_origins: per frame (origin (3,), origin_time); frame_offset (F, 4) each origin
    event under its frame's linear event matrix (relativity.event_offset), frame_matrices
    (F, 2, 4, 4) the event matrices object_from_camera and camera_from_object
    (relativity.event_matrix of beta and -beta); frame_motions the same velocities and
    origin events stacked for relativity.object_from_camera's row form (every frame's
    imaging event in one call: pipeline/frame_setup.frame_events).
    lights (PreparedLights); doppler (PreparedDoppler) or None without render.doppler
    (its tables None when prepare was asked for none: the tracer integrates spectra itself).
    needs_exact_shadows: some occluder is not at rest with some light, or is translucent
    (a T-Buffer with shadows builds the exact lists every frame).
    vertex_extents (F,): per frame the largest |coordinate| of its vertices
    (checks.vertex_extents, for the per-frame numeric-range check).
    info: the scene's part of every back end's Image.info (read-only: scene, triangles,
    polygons, degenerate_skipped).
    """
    scene: Scene
    source: str
    name: str
    geometry: SceneGeometry
    geometry_key: tuple
    triangle_count: int
    translucent_count: int
    basis: CameraBasis
    width: int
    height: int
    time: float
    shutter: float
    samples: int
    seed: int
    spp: int
    subpixel: tuple
    c: float
    ambient: float
    background: np.ndarray
    lambert: bool
    shadows: bool
    searchlight: bool
    fragments: int
    max_depth: int
    frames: tuple
    frame_beta: np.ndarray
    frame_gamma: np.ndarray
    frame_origins: tuple
    lights: PreparedLights
    doppler: PreparedDoppler | None
    needs_exact_shadows: bool
    time_count: int
    frame_offset: np.ndarray
    frame_matrices: np.ndarray
    frame_motions: FrameMotions
    vertex_extents: np.ndarray
    info: MappingProxyType


class SceneCache:
    """What prepare() keeps between scenes: the last geometry (under geometry_key) and the
    last few Doppler table sets (under spectral.doppler_tables_key). One per renderer, as
    each renderer keeps its own device copies; a part another cache of the process still
    holds under the same key is taken from it, not built again (`builds` counts builds).
    before_build(scene, triangles), a renderer's, is asked before a geometry is built with
    the number of triangles its shapes make (shapes.built_triangles, from their parameters):
    a DeviceError there refuses a scene too large for the device without building it."""

    def __init__(self, before_build=None):
        self.before_build = before_build
        self.geometry_key = None
        self.geometry: SceneGeometry | None = None
        self.extents: tuple | None = None      # (frame count, checks.vertex_extents)
        self.doppler_tables: dict = {}            # tables key -> DopplerTables, newest last
        self.builds = {"geometry": 0, "doppler_tables": 0}

    def prepare(self, scene: Scene, doppler_tables: bool = True) -> "PreparedScene":
        """prepare(scene) with this cache."""
        return prepare(scene, self, doppler_tables)

    def geometry_of(self, scene: Scene) -> tuple[SceneGeometry, tuple]:
        key = geometry_key(scene)
        if key != self.geometry_key or self.geometry is None:
            geometry = _LIVE_GEOMETRY.get(key)
            if geometry is None:
                if self.before_build is not None:
                    self.before_build(scene, sum(built_triangles(o.shape, o.params)
                                                 for o in scene.objects))
                geometry = _LIVE_GEOMETRY[key] = build_geometry(scene)
                self.builds["geometry"] += 1
            self.geometry, self.geometry_key = geometry, key
            self.extents = None
        return self.geometry, key

    def extents_of(self, geometry: SceneGeometry, frames: int) -> np.ndarray:
        if self.extents is None or self.extents[0] != frames:
            self.extents = (frames, vertex_extents(geometry, frames))
        return self.extents[1]

    def tables_of(self, scene: Scene, extra_colors):
        from .spectral import cached_doppler_tables, doppler_tables_key
        key = doppler_tables_key(scene, extra_colors)
        tables = self.doppler_tables.pop(key, None)
        if tables is None:
            tables = _LIVE_TABLES.get(key)
        if tables is None:
            t0 = _time.perf_counter()
            tables = _LIVE_TABLES[key] = cached_doppler_tables(scene, extra_colors)
            tables.info["build_seconds"] = _time.perf_counter() - t0
            self.builds["doppler_tables"] += 1
        self.doppler_tables[key] = tables
        while len(self.doppler_tables) > DOPPLER_TABLE_SETS:
            self.doppler_tables.pop(next(iter(self.doppler_tables)))
        return tables, key


def prepare(scene: Scene, cache: SceneCache | None = None,
            doppler_tables: bool = True) -> PreparedScene:
    """The PreparedScene of `scene`: its geometry (SceneError for a scene that cannot be
    built), lights, Doppler tables and palettes, and the checks that do not depend on the
    imaging time (host memory: DeviceError; no objects: checks.EmptySceneWarning). With a
    cache, the geometry and the Doppler tables come from it while their keys are unchanged.
    doppler_tables False: no tables (the ray tracer integrates the spectra per hit)."""
    cache = SceneCache() if cache is None else cache
    geometry, key = cache.geometry_of(scene)
    check_host_memory(scene)
    warn_if_empty(scene)
    cam, render = scene.camera, scene.render
    n_times = len(imaging_times(cam))
    subpixel = tuple(subpixel_offsets(cam, render.spp, ti) for ti in range(n_times))
    doppler = bool(render.doppler)
    lights = prepare_lights(scene, spectra=doppler)
    frame_of = lights.frame.tolist()
    betas = np.array([f.beta for f in scene.frames], np.float64).reshape(-1, 3)
    # copies of the kept arrays (writable, as the tracer's numba kernels were compiled for)
    gammas, offsets, matrices = (a.copy() for a in _frame_motion(
        tuple((tuple(b.tolist()),
               None if f.origin is None else tuple(np.ravel(f.origin).tolist()),
               float(f.origin_time)) for b, f in zip(betas, scene.frames)), scene.c))
    origins = tuple((f.origin, f.origin_time) for f in scene.frames)
    used = geometry.used_frames
    return PreparedScene(
        scene=scene, source=scene.source, name=scene.name,
        geometry=geometry, geometry_key=key, triangle_count=geometry.triangle_count,
        translucent_count=geometry.translucent_count,
        basis=cam.basis(), width=cam.width, height=cam.height, time=float(cam.time),
        shutter=cam.shutter, samples=cam.samples, seed=cam.seed, spp=render.spp,
        subpixel=subpixel, c=scene.c, ambient=render.ambient,
        background=np.asarray(render.background, np.float64),
        lambert=render.shading == "lambert", shadows=bool(render.shadows),
        searchlight=bool(render.searchlight), fragments=render.fragments,
        max_depth=render.max_depth, frames=tuple(scene.frames), frame_beta=betas,
        frame_gamma=gammas,
        frame_origins=origins, lights=lights,
        doppler=_prepare_doppler(scene, geometry, key, cache, doppler_tables) if doppler else None,
        needs_exact_shadows=bool(geometry.translucent_count) or any(
            used - {f} for f in frame_of),
        time_count=n_times, frame_offset=offsets, frame_matrices=matrices,
        frame_motions=frame_motions(betas, origins),
        vertex_extents=cache.extents_of(geometry, len(scene.frames)),
        info=MappingProxyType({"scene": scene.name, "triangles": geometry.triangle_count,
                               "polygons": geometry.polygons,
                               "degenerate_skipped": geometry.degenerate}))


def prepare_lights(scene: Scene, spectra: bool = False) -> PreparedLights:
    """The scene's lights as PreparedLights (spectra: with their spectra's keys, for the
    Doppler shading)."""
    frame_of = [scene.frame_index(li.frame) for li in scene.lights]
    return PreparedLights(
        count=len(frame_of), frame=np.array(frame_of, np.int64),
        position=np.array([li.position for li in scene.lights], np.float64).reshape(-1, 3),
        rgb=np.array([light_rgb(li) for li in scene.lights], np.float64).reshape(-1, 3),
        spectrum=_light_spectra(scene) if spectra else None)


@lru_cache(maxsize=64)
def _frame_motion(frames: tuple, c: float):
    """Per frame ((beta, origin, origin_time) tuples): gamma (F,), the origin event under the
    frame's linear event matrix (F, 4) and the event matrices (F, 2, 4, 4). Kept for the
    last few motions (a frame's velocity rarely changes between frames): never modified."""
    betas = np.array([b for b, _, _ in frames], np.float64).reshape(-1, 3)
    out = (gamma_of(betas),
           np.array([event_offset(np.array(b), c, None if o is None else np.array(o), t)
                     for b, o, t in frames],
                    np.float64).reshape(-1, 4),
           np.array([(event_matrix(b, c), event_matrix(-b, c)) for b in betas],
                    np.float64).reshape(-1, 2, 4, 4))
    return out


def _light_spectra(scene: Scene) -> tuple:
    from .spectral import light_spectrum
    return tuple(light_spectrum(li) for li in scene.lights)


def _prepare_doppler(scene: Scene, geometry: SceneGeometry, key, cache: SceneCache,
                     with_tables: bool) -> PreparedDoppler:
    """The palettes and the Doppler tables, the palettes' colours among their materials."""
    from .spectral import xyz_to_rgb_matrix
    from .textures import doppler_palettes
    palettes = doppler_palettes(scene, geometry)
    if not len(palettes):
        palettes = None
    if not with_tables:
        return PreparedDoppler(tables=None, palettes=palettes, xyz_to_rgb=xyz_to_rgb_matrix(),
                               light_table_row=-1, key=(None, key))
    tables, table_key = cache.tables_of(scene, palettes.colors if palettes is not None else None)
    if palettes is not None:
        tables.info["palette_colors"] = len(palettes.colors)
        tables.info["palettes"] = len(palettes)
    return PreparedDoppler(tables=tables, palettes=palettes, xyz_to_rgb=xyz_to_rgb_matrix(),
                           light_table_row=tables.light_table_row,
                           key=(table_key, key if palettes is not None else None))


__all__ = ["PreparedScene", "PreparedLights", "PreparedDoppler", "SceneCache", "prepare",
           "prepare_lights"]
