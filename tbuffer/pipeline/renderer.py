"""The T-Buffer renderer: the pipeline of docs/ARCHITECTURE.md on an OpenCL device.

prepare (the model, tbuffer/prepared.py; once per scene change) -> upload (once per
prepared scene: its triangles, textures and Doppler tables go to the device while their
keys are unchanged) -> per imaging time: 1 setup (host) -> 2a clusters (culling) ->
2b triangles (each visible cluster's vertices transformed, then its candidates set up;
one- and few-pixel keys stored) -> 3 binning -> 4-5 raster + atom_max (4b: the A-Buffer's
fragments) -> shadows -> 6 resolve/shade.
Kernels are built once, when the Renderer is made, so repeated frames (animations,
benchmarks) only upload the few hundred bytes of the per-frame setup.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from .binning import BinningStage
from .constants import TB_CULL_BACK, TB_TRANSLUCENT
from ..camera import exposure_times
from ..checks import check_camera_outside, check_frame_range, frame_range
from ..errors import SceneError
from .device_buffers import DeviceBuffers, check_device_memory
from .frame_setup import (frame_events, frames_template, pack_frames, pack_lights, view_at,
                          view_template)
from ..geometry import SceneGeometry
from ..image import Image, preview_key, preview_table
from .layouts import TEXTURE_INFO, TRI_RECORD, TRI_SHADING, records
from .devices import create_context, device_label
from .opencl import ProgramCache, check_device, hold_queue, release_queue, wait_idle
from ..prepared import PreparedScene, SceneCache
from .preview import PreviewTables
from .raster import RasterStage, tbuffer_bytes
from .resolve import ResolveStage, pack_doppler_view
from ..scene import Scene
from .shadows import ShadowStage, faces_rows, no_shadows
from .clusters import ClusterStage
from .triangles import TriangleStage


@dataclass
class VisibilityPass:
    """What one visibility pass left on the device: its View and FrameView buffers, its
    tile bins (chunks, totals, tile lists, list capacity, triangle setup; None without
    triangles), and an event at the end of binning."""
    view: object
    frames: object
    bins: tuple
    binned: object


class _ClusterEvent:
    """What the cluster stage of a visibility pass depends on (the view's name, its FrameView
    rows, its View rows but for the pixel grid's place and the lights, back-face culling,
    the geometry), kept as the rows themselves (not changed once packed) and compared only
    when another pass of the same render asks (render.spp: most frames have one pass)."""

    def __init__(self, name, frame_rows, view_rows, cull_back, geometry_key):
        self.fixed = (name, cull_back, geometry_key)
        self.frame_rows, self.view_rows = frame_rows, view_rows
        self._key = None

    def key(self) -> tuple:
        if self._key is None:
            grid_free = self.view_rows.copy()
            grid_free["p00"], grid_free["sample"] = 0.0, 0.0
            grid_free["lights"] = 0        # nor on the lights (the channels' pass has none)
            self._key = (self.fixed, self.frame_rows.tobytes(), grid_free.tobytes())
        return self._key

    def same(self, other: "_ClusterEvent") -> bool:
        return self.fixed == other.fixed and self.key() == other.key()


FLOAT32_MAX = float(np.finfo(np.float32).max)

# What a scene refused by the T-Buffer's numeric-range check can do (checks.check_frame_range)
RANGE_REMEDY = ("move the objects at rest in the camera frame nearer the origin, or give them a "
                "frame with an origin near them")


def triangle_flags(geometry: SceneGeometry) -> np.ndarray:
    """(T,) uint8 per triangle for cl/triangles.cl: TB_TRANSLUCENT (the A-Buffer pass draws
    it), TB_CULL_BACK (opaque and closed: drop it when it faces away from the ray)."""
    translucent = geometry.translucent
    return (translucent * TB_TRANSLUCENT + (geometry.closed & ~translucent) * TB_CULL_BACK
            ).astype(np.uint8)


def triangle_records(geometry: SceneGeometry) -> np.ndarray:
    """TriRecord per triangle (layouts.TRI_RECORD): vertices with the frame, object and
    primitive indices as bits in their w, and the unit normal with the triangle's
    TriShading row (-1: flat) in its w."""
    out = records(TRI_RECORD, geometry.triangle_count)
    out["v0"][:, :3], out["v1"][:, :3], out["v2"][:, :3] = geometry.v0, geometry.v1, geometry.v2
    out["v0"][:, 3] = geometry.frame_index.astype(np.int32).view(np.float32)
    out["v1"][:, 3] = geometry.obj_index.astype(np.uint32).view(np.float32)
    out["v2"][:, 3] = geometry.prim_id.astype(np.uint32).view(np.float32)
    # float32, as always (the images depend on these bits); the rare triangle whose edges
    # overflow a float32 cross product (vertices near 1e30) in float64
    with np.errstate(over="ignore", invalid="ignore"):
        normal = np.cross(geometry.v1 - geometry.v0, geometry.v2 - geometry.v0)
        length = np.linalg.norm(normal, axis=1, keepdims=True)
    bad = ~np.isfinite(length[:, 0]) | (length[:, 0] == 0)
    if bad.any():
        e1, e2 = (np.asarray(v[bad] - geometry.v0[bad], np.float64)
                  for v in (geometry.v1, geometry.v2))
        wide = np.cross(e1, e2)
        normal = normal.astype(np.float64)
        normal[bad], length = wide, length.astype(np.float64)
        length[bad] = np.linalg.norm(wide, axis=1, keepdims=True)
    out["normal"][:, :3] = normal / length
    out["normal"][:, 3] = geometry.shading_index.astype(np.int32).view(np.float32)
    return out


def triangle_shading(geometry: SceneGeometry) -> np.ndarray:
    """TriShading rows (layouts.TRI_SHADING) of the smooth or textured triangles (one zeroed
    row when there are none: a buffer is never empty)."""
    k = len(geometry.corner_normals)
    out = records(TRI_SHADING, max(k, 1))
    for c, name in enumerate(("n0", "n1", "n2")):
        out[name][:k, :3] = geometry.corner_normals[:, c]
        out[name][:k, 3] = geometry.corner_uv[:, c, 0]
    out["tex_v"][:k, :3] = geometry.corner_uv[:, :, 1]
    out["tex_v"][:k, 3] = geometry.smooth
    out["material"][:k, :3] = geometry.factor
    out["material"][:k, 3] = geometry.texture.astype(np.int32).view(np.float32)
    return out


def texture_buffers(geometry: SceneGeometry):
    """(texels (N, 4) float32 of every texture, top row first; TextureInfo rows), each at
    least one row long."""
    infos = records(TEXTURE_INFO, max(len(geometry.textures), 1))
    texels, first = [np.zeros((0, 4), np.float32)], 0
    for info, tex in zip(infos, geometry.textures):
        h, w, _ = tex.shape
        info["first"], info["width"], info["height"] = first, w, h
        rows = np.zeros((h * w, 4), np.float32)
        rows[:, :3] = tex.reshape(-1, 3)
        texels.append(rows)
        first += h * w
    texels = np.concatenate(texels) if first else np.zeros((1, 4), np.float32)
    return texels, infos


def doppler_material_buffer(tables, palettes):
    """The Doppler kernel's int material buffer: the table material of each object (and a
    trailing 0); with palettes (tbuffer/textures.py DopplerPalettes) then, from texture_rows
    on, per TriShading row the offset of its palette map (-1: none), and the maps, each
    width, height and its texels' table materials, top row first. Returns (buffer,
    texture_rows: 0 without palettes)."""
    head = np.append(tables.material_of_object, 0).astype(np.int32)
    if palettes is None:
        return head, 0
    texture_rows = len(head)
    offsets, parts, at = [], [], texture_rows + len(palettes.row_map)
    for m in palettes.maps:
        h, w = m.shape
        offsets.append(at)
        parts.append(np.concatenate([[w, h], tables.material_of_extra[m.ravel()]]))
        at += 2 + h * w
    offsets = np.asarray(offsets, np.int64)
    rows = np.where(palettes.row_map >= 0, offsets[np.maximum(palettes.row_map, 0)], -1)
    if at >= 2**31:
        raise SceneError("the Doppler palette maps exceed 2^31 entries")
    return np.concatenate([head, rows] + parts).astype(np.int32), texture_rows


def cl_marker(queue):
    """An event that completes when everything enqueued before it has (profiling on)."""
    import pyopencl as cl
    return cl.enqueue_marker(queue)


def stage_seconds(markers, names) -> dict:
    """{name: device seconds between consecutive completed markers}: names[i] is the time
    from markers[i] to markers[i + 1] (each marker's end asked of the runtime once)."""
    import pyopencl as cl
    asked = {}                  # (a stage that enqueued nothing ends with its neighbour's event)
    ends = [asked[m] if m in asked else asked.setdefault(m, m.get_profiling_info(
        cl.profiling_info.END)) for m in markers]
    return {name: max(b - a, 0) * 1e-9 for name, a, b in zip(names, ends, ends[1:])}


class Renderer:
    """T-Buffer renderer on one OpenCL device (default: PoCL on the CPU)."""

    def __init__(self, device: str | None = None, context=None, tile_height: int = 16,
                 shadow_resolution: int = 512):
        import pyopencl as cl
        # skipped_devices: the devices preferred over this one whose probe failed, with why
        self.context, self.skipped_devices = (context, []) if context else create_context(device)
        self.device = self.context.devices[0]
        self._device_name = None
        self.precision = check_device(self.device)
        # profiling on: stage times come from marker events, not from waiting on the device
        self.queue = cl.CommandQueue(self.context,
                                     properties=cl.command_queue_properties.PROFILING_ENABLE)
        self.programs = ProgramCache(self.context)
        t0 = time.perf_counter()
        self.tile_height = tile_height
        self.clusters = ClusterStage(self.programs, tile_height)
        self.triangles = TriangleStage(self.programs, tile_height)
        self.binning = BinningStage(self.programs, tile_height)
        self.raster = RasterStage(self.programs, tile_height)
        self.resolve = ResolveStage(self.programs)
        self.preview_tables = PreviewTables()
        self.build_seconds = time.perf_counter() - t0
        self.buffers = DeviceBuffers(self.context)
        self.shadows = ShadowStage(self, shadow_resolution)
        self._uploaded_maps = None
        self._faces_buf = self.buffers.upload(self.queue, "shadow_faces", faces_rows())
        self._no_shadows_lights = None
        # resolve's screening for the range checks: it flags surface pixels with Z below
        # this (twice the last frame's bound: the first frame, +inf, flags them all)
        self._range_z = np.float32(np.inf)
        self._cluster_event, self._cluster_visible = None, None   # visibility: reused stage
        # The model's caches (geometry, Doppler tables) and what is on the device: the
        # prepared scene last uploaded, its geometry (under geometry_key) and Doppler tables.
        self.scenes = SceneCache(before_build=self.check_triangles)
        self._uploaded: PreparedScene | None = None
        self.geometry_key = None
        self._geometry: SceneGeometry | None = None
        self._geometry_buffers: dict = {}
        self._eps, self._eps_key = 1e-5, None     # shadow lift / end gap (ShadowStage.epsilon)
        self._doppler_key = None
        self._doppler_buffers: dict = {}
        self._doppler_view_rows = None
        self._lights_rows = None
        self._templates, self._templates_of = {}, None   # _setup_templates
        self._held_maps: list = []                       # _release_held_maps

    @property
    def device_name(self) -> str:
        """The device and its runtime: 'pthread-AMD EPYC (PoCL 3.0-rc2, LLVM 14.0.6)'
        (asked of the runtime once: every frame's Image.info names it)."""
        if self._device_name is None:
            self._device_name = device_label(self.device)
        return self._device_name

    @staticmethod
    def triangle_bytes(n_tri: int) -> tuple[int, int]:
        """(device bytes, bytes of the largest buffer) of n_tri triangles' rows: per
        triangle its records, setup, cluster and tile rows (~220 B, measured on the buffers
        a frame allocates)."""
        from .layouts import TRI_SETUP
        per_tri = TRI_RECORD.itemsize + TRI_SETUP.itemsize + 36 + 16 + 8 + 4 * 4 + 2
        return n_tri * per_tri, n_tri * max(TRI_SETUP.itemsize, TRI_RECORD.itemsize)

    def device_memory_need(self, scene: Scene, geometry: SceneGeometry | None = None,
                           triangles: int = 0) -> dict:
        """{what: (device bytes, bytes of its largest buffer)} of a render, for
        check_device_memory: its triangles' rows (triangle_bytes), shading rows and texels;
        per pixel the output planes (one buffer, resolve's), the Time-Buffer's key and the
        A-Buffer's fragment keys. Without a geometry (before it is built): that of
        `triangles` triangles, less what only a built one tells (shading rows, texels,
        fragment slots)."""
        n_tri = triangles if geometry is None else geometry.triangle_count
        tri_total, tri_largest = self.triangle_bytes(n_tri)
        shaded = texels = slots = 0
        if geometry is not None:
            shaded = len(geometry.corner_normals) * TRI_SHADING.itemsize
            texels = sum(t.shape[0] * t.shape[1] for t in geometry.textures) * 16
            slots = scene.render.fragments if geometry.translucent_count else 0
        pixels = scene.camera.width * scene.camera.height
        outputs = pixels * sum(k * np.dtype(dt).itemsize for _, _, dt, k
                               in ResolveStage.OUTPUTS + ResolveStage.ASKED_OUTPUTS)
        cam = scene.camera
        return {
            f"{n_tri} triangles": (tri_total + shaded + texels, max(tri_largest, shaded, texels)),
            f"a {cam.width}x{cam.height} image":
                (outputs + tbuffer_bytes(pixels) + pixels * 8 * slots,
                 max(outputs, tbuffer_bytes(pixels), pixels * 8 * slots)),
        }

    def check_device_memory(self, scene: Scene, geometry: SceneGeometry) -> None:
        """DeviceError before any allocation when the render cannot fit on the device."""
        d = self.device
        check_device_memory(scene, self.device_memory_need(scene, geometry),
                            d.global_mem_size, d.max_mem_alloc_size, d.name.strip())

    def check_triangles(self, scene: Scene, triangles: int) -> None:
        """The SceneCache's check before it builds a geometry: DeviceError when the
        `triangles` the scene's shapes make cannot fit on the device, so that millions of
        them are refused at once, not after seconds of building (the rest is checked once
        built: check_device_memory)."""
        d = self.device
        total, largest = self.triangle_bytes(triangles)
        if total > d.global_mem_size or largest > d.max_mem_alloc_size:
            check_device_memory(scene, self.device_memory_need(scene, triangles=triangles),
                                d.global_mem_size, d.max_mem_alloc_size, d.name.strip())

    def prepare(self, scene: Scene) -> SceneGeometry:
        """Prepare `scene` (tbuffer.prepared.prepare, through this renderer's SceneCache) and
        upload it; returns its geometry (tools and tests look at the triangles)."""
        prepared = self.scenes.prepare(scene)
        self.upload(prepared)
        return prepared.geometry

    def upload(self, prepared: PreparedScene) -> None:
        """Put a prepared scene on the device, once: its triangles, textures and cluster
        bounds while its geometry_key is unchanged (renderer.geometry_key; None forces it),
        its Doppler tables while their key is, and the packed rows of the lights and the
        Doppler view. DeviceError before any allocation when it cannot fit."""
        if prepared is self._uploaded and prepared.geometry_key == self.geometry_key:
            return
        self._uploaded = None
        geometry = prepared.geometry
        self.check_device_memory(prepared.scene, geometry)   # this resolution, any geometry
        q, b = self.queue, self.buffers
        if prepared.geometry_key != self.geometry_key:
            def f4(a):
                out = np.zeros((len(a), 4), np.float32)
                out[:, :3] = a
                return out
            flags = triangle_flags(geometry)
            self._geometry_buffers = {
                "records": b.upload(q, "triangle_records", triangle_records(geometry)),
                "shading": b.upload(q, "triangle_shading", triangle_shading(geometry)),
                "frame_index": b.upload(q, "frame_index", geometry.frame_index),
                "color": b.upload(q, "color", f4(geometry.color)),
                "flags": b.upload(q, "triangle_flags", flags),
                "opacity": b.upload(q, "opacity", geometry.opacity),
            }
            texels, infos = texture_buffers(geometry)
            self._geometry_buffers["texels"] = b.upload(q, "texels", texels)
            self._geometry_buffers["texture_info"] = b.upload(q, "texture_info", infos)
            self._geometry_buffers.update(self.clusters.upload(q, b, geometry, flags,
                                                               (flags & TB_CULL_BACK) != 0))
            self._geometry, self.geometry_key = geometry, prepared.geometry_key
        spectral_rows = None
        self._doppler_view_rows = None
        if prepared.doppler is not None:
            d = prepared.doppler
            if d.key != self._doppler_key:
                material, texture_rows = doppler_material_buffer(d.tables, d.palettes)
                self._doppler_buffers = {
                    "table1d": b.upload(q, "doppler_table1d", d.tables.table1d),
                    "table2d": b.upload(q, "doppler_table2d", d.tables.table2d),
                    "material": b.upload(q, "doppler_material", material),
                    "texture_rows": texture_rows,
                }
                self._doppler_key = d.key
            spectral_rows = d.tables.light_rows
            self._doppler_view_rows = pack_doppler_view(
                d.tables, prepared.searchlight, self._doppler_buffers["texture_rows"],
                d.xyz_to_rgb, d.light_table_row)
        lights = prepared.lights
        self._lights_rows = pack_lights(lights.position, lights.frame, lights.rgb, spectral_rows)
        self._uploaded = prepared

    def render(self, scene: Scene | PreparedScene, imaging_time: float | None = None,
               preview: tuple | None = None) -> Image:
        """Render `scene` at its camera's time: prepare it (the model's work, kept while its
        parts' keys are unchanged: tbuffer/prepared.py) and render that frame. Given a
        PreparedScene, render its frame at imaging_time (render_frame). preview: the
        (exposure, tonemap) of a PNG preview the caller will write (render_frame)."""
        t_start = time.perf_counter()
        if isinstance(scene, PreparedScene):
            return self.render_frame(scene, imaging_time, t_start, preview)
        if imaging_time is not None:
            raise TypeError("imaging_time is for a prepared scene (set scene.camera.time)")
        return self.render_frame(self.scenes.prepare(scene), t_start=t_start, preview=preview)

    def render_frame(self, prepared: PreparedScene, imaging_time: float | None = None,
                     t_start: float | None = None, preview: tuple | None = None) -> Image:
        """One frame of a prepared scene with the camera's exposure ending at imaging_time
        (default: the scene camera's time). With shutter > 0, RGB averages the imaging-time
        samples and T, Z, ID, OBJ (and D) are those of the latest sample, which lies in the
        last stratum of the shutter, up to shutter/samples before imaging_time (exactly
        imaging_time without a shutter). With render.spp = N > 1 each imaging time is N
        passes, each with the pixel grid shifted to one sub-pixel position
        (prepared.subpixel), RGB their average, and one more pass at the pixel centres of
        the latest time gives the other channels. The passes of one imaging time share its
        cluster stage; the triangle stage, binning, raster, shadows and resolve run per pass.
        Per frame the model is asked only what depends on the time (tbuffer/prepared.py).
        preview (exposure, tonemap): the device makes the 8-bit preview of those settings
        with the frame (Image.previews; resolve: cl/tb_preview.h) where a table gives it
        (image.preview_table) and the frame is one pass; else Image.preview makes it."""
        t_start = time.perf_counter() if t_start is None else t_start
        self._cluster_event = None        # stages are shared within one render, never across
        self.upload(prepared)
        p = prepared
        t_camera = p.time if imaging_time is None else float(imaging_time)
        times = exposure_times(t_camera, p.shutter, p.samples, p.seed)
        # the imaging events in each frame's rest coordinates, once per imaging time: the
        # camera check's, the passes' FrameView rows and the range check's camera extents
        events = [frame_events(p.frame_motions, p.basis.position, float(t), p.c,
                               terms=p.camera_boost) for t in times]
        camera_events = (events[0][:, None, :3] if len(events) == 1     # (frames, times, 3)
                         else np.stack(events, axis=1)[:, :, :3])
        check_camera_outside(p.scene, p.geometry, times, t_camera, camera_events)
        doppler = None
        if p.doppler is not None:
            d = self._doppler_buffers
            view = self.buffers.upload(self.queue, "doppler_view", self._doppler_view_rows)
            doppler = (view, d["table1d"], d["table2d"], d["material"], d["texture_rows"] > 0)
        timings = {"scan": 0.0, "tbuffer": 0.0, "shading": 0.0}
        if p.shadows:
            timings["shadows"] = 0.0
        spp = p.spp
        # passes: (imaging time, sub-pixel position) with radiance; with spp > 1 one more at
        # the pixel centres of the latest time for the channels only (as the tracer's)
        passes = [(ti, tuple(o)) for ti in range(len(times)) for o in p.subpixel[ti]]
        if spp > 1:
            passes.append((len(times) - 1, None))
        rgb_sum = None
        info = {}
        frame_info = {}
        preview_of = None           # (its key, its tables), where the device makes it
        if preview is not None and len(passes) == 1:
            table = preview_table(*preview)
            preview_of = None if table is None else (preview_key(*preview), table)

        def while_last_pass_runs():
            # what needs no output, while the device runs the last pass: Python after the
            # frame's wait runs several times slower (docs/ARCHITECTURE.md, frame budget)
            camera_extents = np.abs(camera_events).max(axis=(1, 2))
            frame_info["range"] = frame_range(p.scene, p.vertex_extents, times, linear=False,
                                              camera_extents=camera_extents)
            frame_info["info"] = self._frame_info(p, times)

        for i, (ti, offset) in enumerate(passes):
            out, stage, event_info = self._render_event(
                p, float(times[ti]), doppler, offset or (0.5, 0.5), shade=offset is not None,
                events=events[ti], while_running=while_last_pass_runs if i + 1 == len(passes)
                else None, preview=preview_of)
            for k in timings:
                timings[k] += stage[k]
            if offset is None:                    # the channels' pass: its colour unlit
                continue
            # over the samples: the largest error bound, every dropped fragment
            if "shadow_error_bound" in event_info:
                info["shadow_error_bound"] = max(info.get("shadow_error_bound", 0.0),
                                                 event_info["shadow_error_bound"])
            if "shadow_exact" in event_info:      # the exact lists' sizes, latest sample
                info["shadow_exact"] = event_info["shadow_exact"]
            if "fragments_dropped" in event_info:
                info["fragments_dropped"] = (info.get("fragments_dropped", 0)
                                             + event_info["fragments_dropped"])
            if len(passes) == 1:
                rgb_sum = out["rgb"]
            elif rgb_sum is None:
                rgb_sum = out["rgb"].astype(np.float64)
            else:
                rgb_sum += out["rgb"]
        # (a per-frame host cost like any other: inside the frame's time; the channels are
        # read only where resolve's screening of the last pass flagged a run of pixels)
        z_bound = check_frame_range(p.scene, p.vertex_extents, times, out["t"], out["z"],
                                    out["obj_id"], linear=False, remedy=RANGE_REMEDY,
                                    screened=(out["range"], self._range_z),
                                    in_range=frame_info["range"])
        self._range_z = np.float32(min(2.0 * z_bound, FLOAT32_MAX))
        timings["total"] = time.perf_counter() - t_start
        info.update(frame_info["info"])
        # D: Doppler factor of the visible surface (of the latest imaging time), 0 = nothing.
        weights = len(times) * spp
        rgb = rgb_sum if len(passes) == 1 else (rgb_sum / weights).astype(np.float32)
        return Image(rgb=rgb, t=out["t"], z=out["z"],
                     prim_id=out["prim_id"], obj_id=out["obj_id"], timings=timings, info=info,
                     extra={"D": out["d"]},
                     previews={preview_of[0]: out["preview"]} if preview_of else {})

    def visibility(self, view_rows, frame_rows, basis, triangles, name="tbuffer", check=True,
                   cull_back=True):
        """Stages 2-5 for one view: returns the Time-Buffer (device, ulong per pixel) and
        the pass's device inputs and bins (VisibilityPass), which later stages reuse.
        Nothing waits on the device here unless `check`: then the pass is run again until
        its tile lists fit (else the caller checks `self.binning.overflowed(q)` once the
        queue has run, and renders again). cull_back: drop the back faces of closed opaque
        surfaces (camera views: the camera is never inside one; not from a light)."""
        q, b = self.queue, self.buffers
        self._release_held_maps()       # (before binning and resolve write those buffers)
        view_buf = b.upload_rows(q, name + "_view", view_rows)
        frames_buf = b.upload_rows(q, name + "_frames", frame_rows)
        pixels = basis.width * basis.height
        # The cluster stage depends on the imaging event and the camera axes, not
        # on where the pixel grid lies: a pass at another sub-pixel position of the same view
        # in the same render (no other pass since) reuses its output, which stays in its
        # device buffer. (Its inputs are kept, and compared only when a later pass comes.)
        event = _ClusterEvent(name, frame_rows, view_rows, cull_back, self.geometry_key)
        while True:
            tbuf = self.raster.clear(q, b, pixels, name)
            bins = None
            if triangles:
                if self._cluster_event is None or not event.same(self._cluster_event):
                    visible = self.clusters.run(q, b, self._geometry_buffers, view_buf,
                                                frames_buf, cull_back)
                    self._cluster_event, self._cluster_visible = event, visible
                candidates = self.triangles.run(q, b, self._geometry_buffers,
                                                self._cluster_visible, view_buf, frames_buf,
                                                triangles, cull_back, tbuf)
                bins = (*self.binning.run(q, b, candidates, view_buf, basis, triangles,
                                          view_rows[0]["sample"][:2]),
                        candidates.setup)
            # (binning's last kernel ends the stage: no marker where it ran)
            binned = VisibilityPass(view_buf, frames_buf, bins,
                                    self.binning.finished if bins is not None else cl_marker(q))
            if bins is not None:
                self.raster.run(q, tbuf, bins, view_buf, pixels)
            if not check or not bins or not self.binning.overflowed(q):
                return tbuf, binned
            self._cluster_event = None               # the pass runs again, all of it

    def _render_event(self, prepared: PreparedScene, t_from, doppler=None,
                      pixel_offset=(0.5, 0.5), shade=True, events=None, while_running=None,
                      preview=None):
        """One pass. shade False: only T, Z, ID, OBJ and D are wanted (the pixel-centre
        pass of spp > 1): no lights in its view and no shadows (its RGB is left unlit).
        events: frame_setup.frame_events at t_from, where the caller has them.
        while_running: called once the pass is enqueued, before the wait (host work that
        needs no output, done while the device runs). preview: None, or (key, tables) of
        the 8-bit preview that resolve writes beside the pass's RGB (out["preview"]).
        The device idles between frames and takes ~0.1 ms to wake: the setup rows are
        packed before the first command, and the lights go up once the pass is enqueued."""
        q, b = self.queue, self.buffers
        p = prepared
        basis = p.basis
        W, H = basis.width, basis.height
        n_tri = p.triangle_count
        view_fixed, frames_fixed = self._setup_templates(p, pixel_offset)
        view_rows = view_at(view_fixed, basis, t_from)
        if not shade:
            view_rows["lights"] = 0
        frame_rows = pack_frames(p.frame_beta, basis.position, t_from, p.c,
                                 origins=p.frame_origins, template=frames_fixed, events=events)
        # Static shadow maps' passes bin into the same lists: before them the pass is checked.
        shadows = bool(shade and p.shadows and p.lights.count)
        checked = shadows and self.shadows.static_maps_due(p)
        # the pass's first commands wait until binning's first kernel is enqueued (it
        # releases them; opencl.hold_queue): the marker's end starts the stage times
        started = hold_queue(q)
        try:
            tbuf, binned = self.visibility(view_rows, frame_rows, basis, n_tri, check=checked)
        finally:
            release_queue(q)             # (no triangles, or an error: nothing else would)
        lights_buf = b.upload_rows(q, "lights", self._lights_rows)
        fragments = None
        info = {}
        if p.translucent_count:
            slots = p.fragments
            fragments_buf, dropped = self.raster.run_fragments(q, b, binned.bins, binned.view,
                                                               tbuf, W * H, slots)
            fragments = (fragments_buf, slots)
            info["fragments_dropped"] = dropped
        # (raster's kernel ends the stage where it is the last: no marker)
        rastered = (cl_marker(q) if p.translucent_count else
                    self.raster.finished if binned.bins is not None else binned.binned)
        if shadows:
            sh = self.shadows
            if self._eps_key != self.geometry_key:
                self._eps, self._eps_key = sh.epsilon(p.geometry), self.geometry_key
            receivers = ((tbuf, binned.view, binned.frames, lights_buf, W, H, fragments)
                         if p.needs_exact_shadows else None)
            maps, shadow_info, lists, bound, stats = sh.prepare(p, self._eps, receivers)
            info["shadow_error_bound"] = bound
            info["shadow_exact"] = stats
            if maps is not self._uploaded_maps:       # static maps stay on the device
                b.upload(q, "shadow_maps", maps)
                self._uploaded_maps = maps
            maps_buf = b.get("shadow_maps", maps.nbytes)
            info_buf = b.upload(q, "shadow_info", shadow_info)
            tiles = lists                             # None: no exact lists
        else:
            maps_buf = b.get("shadow_maps", 16)
            info_buf = self._no_shadows_buffer(p.lights.count)
            tiles = None
        # (no shadow work enqueued: the raster marker ends that stage too, one command less)
        shadowed = cl_marker(q) if shadows else rastered
        out = self.resolve.run(q, b, tbuf, binned.view, binned.frames, lights_buf,
                               self._geometry_buffers, maps_buf, info_buf, self._faces_buf, W, H,
                               doppler, fragments, tiles, range_z=self._range_z,
                               preview=self.preview_tables.arguments(q, b, *preview)
                               if preview else None)
        self.raster.left_cleared("tbuffer", tbuf)
        done = self.resolve.finished           # (resolve's own event: no marker)
        unchecked = bool(n_tri and not checked)
        outputs = self.resolve.map_outputs(q)
        totals = self.binning.map_totals(q) if unchecked else None
        if while_running is not None:
            while_running()
        # The frame's one wait, after the maps (enqueued, not waited for: the wait is one
        # clFinish, opencl.wait_idle)
        wait_idle(q)
        # (the maps are released with the next pass's commands: an unmap here is a PoCL
        # command that wakes its workers, ~10-20 us of the host thread after the wait)
        self._held_maps.append(outputs)
        b.release_retired()
        self.shadows.frame_done()
        if totals is not None:
            self._held_maps.append(totals.base)
        if unchecked and self.binning.overflowed(q, totals, keep_map=True):  # lists outgrew
            # (while_running again: the buffers' bytes have grown)
            return self._render_event(p, t_from, doppler, pixel_offset, shade, events,
                                      while_running, preview)
        stage = stage_seconds((started, binned.binned, rastered, shadowed, done),
                              ("scan", "tbuffer", "shadows", "shading"))
        return out, stage, info

    def _release_held_maps(self) -> None:
        """Unmaps the last pass's output block and list totals (enqueued: in-order, before
        any command that writes them)."""
        for mapped in self._held_maps:
            mapped.release()
        self._held_maps.clear()

    def _frame_info(self, p: PreparedScene, times) -> dict:
        """An Image's info but for the shadow and fragment counts."""
        device_bytes = self.buffers.total_bytes
        info = {"renderer": "tbuffer", "device": self.device_name, **p.info,
                "precision": self.precision, "samples": len(times), "spp": p.spp,
                "device_bytes": device_bytes,
                "device_bytes_per_triangle": device_bytes / max(p.triangle_count, 1),
                "imaging_times": [float(t) for t in times]}
        if p.doppler is not None:
            info["doppler"] = dict(p.doppler.tables.info, searchlight=p.searchlight)
        return info

    def _setup_templates(self, prepared: PreparedScene, pixel_offset):
        """The View and FrameView records' members that do not depend on the imaging
        event (frame_setup.view_template, frames_template), packed once per prepared scene
        and sub-pixel position: a frame fills in only its imaging event."""
        if self._templates_of is not prepared:
            self._templates, self._templates_of = {}, prepared
        key = tuple(pixel_offset)
        if key not in self._templates:
            p = prepared
            self._templates[key] = (
                view_template(p.basis, p.triangle_count, self.tile_height, p.c, p.ambient,
                              p.background, p.lights.count, len(p.frames), p.lambert,
                              pixel_offset),
                frames_template(p.frame_beta, p.c, p.frame_origins))
        return self._templates[key]

    def _no_shadows_buffer(self, lights: int):
        """ShadowInfo rows with no maps, uploaded once per light count."""
        if self._no_shadows_lights != lights:
            self.buffers.upload(self.queue, "no_shadows", no_shadows(lights))
            self._no_shadows_lights = lights
        return self.buffers.get("no_shadows", 16)
