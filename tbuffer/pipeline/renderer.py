"""The T-Buffer renderer: the pipeline of docs/ARCHITECTURE.md on an OpenCL device.

1 setup (host, per imaging time) -> 2a clusters (culling) -> 2b triangles (each visible
cluster's vertices transformed, then its candidates set up; one- and few-pixel keys stored)
-> 3 binning -> 4-5 raster + atom_max -> (shadows) -> 6 resolve/shade.
Kernels are built once, when the Renderer is made; geometry stays on the device while the
scene's objects do not change, so repeated frames (animations, benchmarks) only upload the
few hundred bytes of the per-frame setup.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from .binning import BinningStage
from .constants import TB_CULL_BACK, TB_TRANSLUCENT
from ..camera import imaging_times, subpixel_offsets
from ..checks import (check_device_memory, check_float32_range, check_renderable,
                      check_times_in_range, coordinates_in_play, vertex_extents)
from ..errors import SceneError
from .device_buffers import DeviceBuffers
from .frame_setup import pack_lights, pack_scene_frames, pack_scene_view
from ..geometry import SceneGeometry, build_geometry, geometry_key
from ..image import Image
from ..lights import light_rgb
from .layouts import TEXTURE_INFO, TRI_RECORD, TRI_SHADING, records
from .devices import create_context, device_label
from .opencl import ProgramCache, check_device, wait_idle
from .raster import RasterStage
from .resolve import ResolveStage, pack_doppler_view
from ..scene import Scene
from .shadows import ShadowStage, faces_rows, no_shadows
from .clusters import ClusterStage
from .triangles import TriangleStage


@dataclass
class VisibilityPass:
    """What one visibility pass left on the device: its View and FrameView buffers, its
    tile bins (chunks, totals, tile lists, list capacity, triangle setup; None without
    triangles), and a marker event at the end of binning."""
    view: object
    frames: object
    bins: tuple
    binned: object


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


def seconds(first, second) -> float:
    """Device time between two completed markers."""
    return max(second.profile.end - first.profile.end, 0) * 1e-9


class Renderer:
    """T-Buffer renderer on one OpenCL device (default: PoCL on the CPU)."""

    def __init__(self, device: str | None = None, context=None, tile_height: int = 16,
                 shadow_resolution: int = 512):
        import pyopencl as cl
        # skipped_devices: the devices preferred over this one whose probe failed, with why
        self.context, self.skipped_devices = (context, []) if context else create_context(device)
        self.device = self.context.devices[0]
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
        self.build_seconds = time.perf_counter() - t0
        self.buffers = DeviceBuffers(self.context)
        self.shadows = ShadowStage(self, shadow_resolution)
        self._uploaded_maps = None
        self._eps, self._eps_key = 1e-5, None     # shadow lift / end gap (ShadowStage.epsilon)
        self._faces_buf = self.buffers.upload(self.queue, "shadow_faces", faces_rows())
        self._no_shadows_lights = None
        self.geometry_key = None
        self._cluster_event, self._cluster_visible = None, None   # visibility: reused stage
        self._geometry: SceneGeometry | None = None
        self._geometry_buffers: dict = {}
        self._doppler_key = None
        self._doppler_tables = None
        self._extents = None              # (geometry, checks.vertex_extents of it)
        self._doppler_cache: dict = {}          # tables key -> DopplerTables (host)
        self._doppler_buffers: dict = {}

    @property
    def device_name(self) -> str:
        """The device and its runtime: 'pthread-AMD EPYC (PoCL 3.0-rc2, LLVM 14.0.6)'."""
        return device_label(self.device)

    def device_memory_need(self, scene: Scene, geometry: SceneGeometry) -> dict:
        """{what: (device bytes, bytes of its largest buffer)} of a render, for
        check_device_memory: per triangle its records, setup, cluster and tile rows (~220 B,
        measured on the buffers a frame allocates); per pixel the output planes (one buffer,
        resolve's), the Time-Buffer's key and the A-Buffer's fragment keys."""
        from .layouts import TRI_SETUP
        n_tri = geometry.triangle_count
        per_tri = TRI_RECORD.itemsize + TRI_SETUP.itemsize + 36 + 16 + 8 + 4 * 4 + 2
        shaded = len(geometry.corner_normals) * TRI_SHADING.itemsize
        texels = sum(t.shape[0] * t.shape[1] for t in geometry.textures) * 16
        pixels = scene.camera.width * scene.camera.height
        slots = scene.render.fragments if geometry.translucent_count else 0
        outputs = sum(k * np.dtype(dt).itemsize for _, _, dt, k in ResolveStage.OUTPUTS) * pixels
        cam = scene.camera
        return {
            f"{geometry.triangle_count} triangles":
                (n_tri * per_tri + shaded + texels,
                 max(n_tri * TRI_SETUP.itemsize, n_tri * TRI_RECORD.itemsize, shaded, texels)),
            f"a {cam.width}x{cam.height} image":
                (outputs + pixels * 8 * (1 + slots), max(outputs, pixels * 8 * max(slots, 1))),
        }

    def check_device_memory(self, scene: Scene, geometry: SceneGeometry) -> None:
        """DeviceError before any allocation when the render cannot fit on the device."""
        d = self.device
        check_device_memory(scene, self.device_memory_need(scene, geometry),
                            d.global_mem_size, d.max_mem_alloc_size, d.name.strip())

    def prepare(self, scene: Scene) -> SceneGeometry:
        """Build the scene's triangles and upload them (skipped when the objects are unchanged)."""
        key = geometry_key(scene)
        if key != self.geometry_key:
            geometry = build_geometry(scene)
            self.check_device_memory(scene, geometry)       # before the uploads
            q, b = self.queue, self.buffers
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
            self._geometry, self.geometry_key = geometry, key
        return self._geometry

    def prepare_doppler(self, scene: Scene, geometry: SceneGeometry | None = None):
        """Build and upload the spectral Doppler tables (tbuffer/spectral.py); skipped while
        the materials, light spectra and velocity ranges are unchanged (the last few table
        sets are kept on the host, so switching between scenes only re-uploads them).
        Textured or base-coloured triangles of `geometry` add their palettes' colours to the
        materials (tbuffer/textures.py doppler_palettes) and their palette maps to the
        material buffer (doppler_material_buffer)."""
        from ..spectral import build_doppler_tables, doppler_tables_key
        from ..textures import doppler_palettes
        palettes = doppler_palettes(scene, geometry) if geometry is not None else None
        if palettes is not None and not len(palettes):
            palettes = None
        extra = palettes.colors if palettes is not None else None
        table_key = doppler_tables_key(scene, extra)
        key = (table_key, self.geometry_key if palettes is not None else None)
        if key != self._doppler_key:
            tables = self._doppler_cache.pop(table_key, None)
            if tables is None:
                t0 = time.perf_counter()
                tables = build_doppler_tables(scene, extra_colors=extra)
                tables.info["build_seconds"] = time.perf_counter() - t0
            self._doppler_cache[table_key] = tables   # most recent last; a few kept
            while len(self._doppler_cache) > 8:
                self._doppler_cache.pop(next(iter(self._doppler_cache)))
            material, texture_rows = doppler_material_buffer(tables, palettes)
            q, b = self.queue, self.buffers
            self._doppler_buffers = {
                "table1d": b.upload(q, "doppler_table1d", tables.table1d),
                "table2d": b.upload(q, "doppler_table2d", tables.table2d),
                "material": b.upload(q, "doppler_material", material),
                "texture_rows": texture_rows,
            }
            self._doppler_tables, self._doppler_key = tables, key
            if palettes is not None:
                tables.info["palette_colors"] = len(palettes.colors)
                tables.info["palettes"] = len(palettes)
        return self._doppler_tables

    def render(self, scene: Scene) -> Image:
        """Render `scene`; with shutter > 0, RGB averages the imaging-time samples and
        T, Z, ID, OBJ (and D) are those of the latest sample, which lies in the last stratum
        of the shutter, up to shutter/samples before camera.time (exactly camera.time
        without a shutter). With render.spp = N > 1 each imaging time is N passes, each with
        the pixel grid shifted to one sub-pixel position (tbuffer.camera.subpixel_offsets),
        RGB their average, and one more pass at the pixel centres of the latest time gives
        the other channels. The passes of one imaging time share its cluster stage; the
        triangle stage, binning, raster, shadows and resolve run per pass."""
        t_start = time.perf_counter()
        self._cluster_event = None        # stages are shared within one render, never across
        geometry = self.prepare(scene)
        self.check_device_memory(scene, geometry)           # this resolution, kept geometry
        check_renderable(scene, geometry)
        cam = scene.camera
        basis = cam.basis()
        doppler = None
        spectral_rows = None
        if scene.render.doppler:
            tables = self.prepare_doppler(scene, geometry)
            spectral_rows = tables.light_rows
            d = self._doppler_buffers
            view = self.buffers.upload(self.queue, "doppler_view",
                                       pack_doppler_view(tables, scene.render.searchlight,
                                                         d["texture_rows"]))
            doppler = (view, d["table1d"], d["table2d"], d["material"], d["texture_rows"] > 0)
        lights_rows = pack_lights(scene, light_rgb, spectral_rows)
        timings = {"scan": 0.0, "tbuffer": 0.0, "shading": 0.0}
        if scene.render.shadows:
            timings["shadows"] = 0.0
        times = imaging_times(cam)
        spp = scene.render.spp
        # passes: (imaging time, sub-pixel position) with radiance; with spp > 1 one more at
        # the pixel centres of the latest time for the channels only (as the tracer's)
        passes = [(ti, tuple(o)) for ti in range(len(times))
                  for o in subpixel_offsets(cam, spp, ti)]
        if spp > 1:
            passes.append((len(times) - 1, None))
        rgb_sum = None
        info = {}
        for ti, offset in passes:
            out, stage, event_info = self._render_event(scene, geometry, basis, float(times[ti]),
                                                        lights_rows, doppler,
                                                        offset or (0.5, 0.5),
                                                        shade=offset is not None)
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
        timings["total"] = time.perf_counter() - t_start
        info.update({"renderer": "tbuffer", "device": self.device_name, "scene": scene.name,
                     "precision": self.precision,
                     "triangles": geometry.triangle_count, "polygons": geometry.polygons,
                     "degenerate_skipped": geometry.degenerate, "samples": len(times),
                     "spp": spp,
                     "device_bytes": self.buffers.total_bytes,
                     "device_bytes_per_triangle": self.buffers.total_bytes
                     / max(geometry.triangle_count, 1),
                     "imaging_times": [float(t) for t in times]})
        if doppler is not None:
            info["doppler"] = dict(self._doppler_tables.info,
                                   searchlight=bool(scene.render.searchlight))
        # D: Doppler factor of the visible surface (of the latest imaging time), 0 = nothing.
        weights = len(times) * spp
        rgb = rgb_sum if len(passes) == 1 else (rgb_sum / weights).astype(np.float32)
        check_times_in_range(scene, out["t"], out["z"])
        if self._extents is None or self._extents[0] is not geometry:
            self._extents = (geometry, vertex_extents(geometry, len(scene.frames)))
        check_float32_range(scene, coordinates_in_play(scene, self._extents[1], times),
                            out["z"], out["obj_id"], "move the objects at rest in the camera "
                            "frame nearer the origin, or give them a frame with an origin "
                            "near them")
        return Image(rgb=rgb, t=out["t"], z=out["z"],
                     prim_id=out["prim_id"], obj_id=out["obj_id"], timings=timings, info=info,
                     extra={"D": out["d"]})

    def visibility(self, view_rows, frame_rows, basis, triangles, name="tbuffer", check=True,
                   cull_back=True):
        """Stages 2-5 for one view: returns the Time-Buffer (device, ulong per pixel) and
        the pass's device inputs and bins (VisibilityPass), which later stages reuse.
        Nothing waits on the device here unless `check`: then the pass is run again until
        its tile lists fit (else the caller checks `self.binning.overflowed(q)` once the
        queue has run, and renders again). cull_back: drop the back faces of closed opaque
        surfaces (camera views: the camera is never inside one; not from a light)."""
        q, b = self.queue, self.buffers
        view_buf = b.upload_rows(q, name + "_view", view_rows)
        frames_buf = b.upload_rows(q, name + "_frames", frame_rows)
        pixels = basis.width * basis.height
        # The cluster stage depends on the imaging event and the camera axes, not
        # on where the pixel grid lies: a pass at another sub-pixel position of the same view
        # in the same render (no other pass since) reuses its output, which stays in its
        # device buffer.
        grid_free = view_rows.copy()
        grid_free["p00"], grid_free["sample"] = 0.0, 0.0
        grid_free["lights"] = 0              # nor on the lights (the channels' pass has none)
        event = (name, frame_rows.tobytes(), grid_free.tobytes(), cull_back, self.geometry_key)
        while True:
            tbuf = self.raster.clear(q, b, pixels, name)
            bins = None
            if triangles:
                if event != self._cluster_event:
                    visible = self.clusters.run(q, b, self._geometry_buffers, view_buf,
                                                frames_buf, cull_back)
                    self._cluster_event, self._cluster_visible = event, visible
                candidates = self.triangles.run(q, b, self._geometry_buffers,
                                                self._cluster_visible, view_buf, frames_buf,
                                                triangles, cull_back, tbuf)
                bins = (*self.binning.run(q, b, candidates, view_buf, basis, triangles,
                                          view_rows[0]["sample"][:2]),
                        candidates.setup)
            binned = VisibilityPass(view_buf, frames_buf, bins, cl_marker(q))
            if bins is not None:
                self.raster.run(q, tbuf, bins, view_buf, pixels)
            if not check or not bins or not self.binning.overflowed(q):
                return tbuf, binned
            self._cluster_event = None               # the pass runs again, all of it

    def _render_event(self, scene, geometry, basis, t_from, lights_rows, doppler=None,
                      pixel_offset=(0.5, 0.5), shade=True):
        """One pass. shade False: only T, Z, ID, OBJ and D are wanted (the pixel-centre
        pass of spp > 1): no lights in its view and no shadows (its RGB is left unlit).
        The device idles between frames and takes ~0.1 ms to wake: the setup rows are
        packed before the first command, and the lights go up once the pass is enqueued."""
        q, b = self.queue, self.buffers
        W, H = basis.width, basis.height
        n_tri = geometry.triangle_count
        view_rows = pack_scene_view(basis, scene, n_tri, t_from, self.tile_height, pixel_offset)
        if not shade:
            view_rows["lights"] = 0
        frame_rows = pack_scene_frames(scene, basis, t_from)
        started = cl_marker(q)
        # Shadow passes bin into the same lists: with shadows the pass is checked now.
        shadows = bool(shade and scene.render.shadows and scene.lights)
        tbuf, binned = self.visibility(view_rows, frame_rows, basis, n_tri, check=shadows)
        lights_buf = b.upload_rows(q, "lights", lights_rows)
        fragments = None
        info = {}
        if geometry.translucent_count:
            slots = scene.render.fragments
            fragments_buf, dropped = self.raster.run_fragments(q, b, binned.bins, binned.view,
                                                               tbuf, W * H, slots)
            fragments = (fragments_buf, slots)
            info["fragments_dropped"] = dropped
        rastered = cl_marker(q)
        if shadows:
            sh = self.shadows
            if self._eps_key != self.geometry_key:
                self._eps, self._eps_key = sh.epsilon(geometry), self.geometry_key
            receivers = ((tbuf, binned.view, binned.frames, lights_buf, W, H, fragments)
                         if self._needs_exact(geometry, scene) else None)
            maps, shadow_info, lists, bound, stats = sh.prepare(
                scene, geometry, self._eps, receivers)
            info["shadow_error_bound"] = bound
            info["shadow_exact"] = stats
            if maps is not self._uploaded_maps:       # static maps stay on the device
                b.upload(q, "shadow_maps", maps)
                self._uploaded_maps = maps
            maps_buf = b.get("shadow_maps", maps.nbytes)
            info_buf = b.upload(q, "shadow_info", shadow_info)
            tiles = lists                             # None: no exact lists
            wait_idle(q)
        else:
            maps_buf = b.get("shadow_maps", 16)
            info_buf = self._no_shadows_buffer(len(scene.lights))
            tiles = None
        shadowed = cl_marker(q)
        out = self.resolve.run(q, b, tbuf, binned.view, binned.frames, lights_buf,
                               self._geometry_buffers, maps_buf, info_buf, self._faces_buf, W, H,
                               doppler, fragments, tiles)
        self.raster.left_cleared("tbuffer", tbuf)
        done = cl_marker(q)
        unchecked = bool(n_tri and not shadows)
        outputs = self.resolve.map_outputs(q)
        totals = self.binning.map_totals(q) if unchecked else None
        # The frame's one wait, after the maps (enqueued, not waited for: a blocking read
        # or map, like clFinish, may spin and take a core from PoCL's workers; wait_idle
        # sleeps)
        wait_idle(q)
        outputs.release()
        if unchecked and self.binning.overflowed(q, totals):  # lists outgrew buffers
            return self._render_event(scene, geometry, basis, t_from, lights_rows, doppler,
                                      pixel_offset, shade)
        stage = {"scan": seconds(started, binned.binned), "tbuffer": seconds(binned.binned, rastered),
                 "shadows": seconds(rastered, shadowed), "shading": seconds(shadowed, done)}
        return out, stage, info

    def _no_shadows_buffer(self, lights: int):
        """ShadowInfo rows with no maps, uploaded once per light count."""
        if self._no_shadows_lights != lights:
            self.buffers.upload(self.queue, "no_shadows", no_shadows(lights))
            self._no_shadows_lights = lights
        return self.buffers.get("no_shadows", 16)

    @staticmethod
    def _needs_exact(geometry, scene) -> bool:
        """Any occluder for the exact lists: not at rest with some light, or translucent."""
        used = geometry.used_frames
        return bool(geometry.translucent_count) or any(
            used - {scene.frame_index(l.frame)} for l in scene.lights)
