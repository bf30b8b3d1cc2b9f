"""Shadows: for a light at rest in frame S_L, the receiver event e_P is lit by the photon
emitted at the retarded event of the light; the shadow test is that photon's null segment
against every occluder in its own rest frame (docs/conventions.md, Physics). Two kinds of occluders:

- static: the opaque occluders at rest with the light, in a cube map (six 90-degree faces
  of Time-Buffer keys, the first occluder along each ray) rendered in S_L from the light.
  They do not move in S_L, so one map is exact (up to its texels) for every emission time;
  it is cached on the device between frames.
- exact lists: every other occluder (moving relative to the light, or translucent), per
  frame and all on the device:
  1. window(): a reduction over the Time-Buffer (cl/shadow_window.cl) gives the light-frame
     times [earliest emission, latest emission, latest reception] of the visible receivers'
     photons (4 ints per light read back);
  2. the emission times are cut into K slices, the light directions into G x G tiles per
     cube face; occupancy() sets one bit per (slice, tile) that a receiver looks up;
  3. bin() (cl/shadow_bin.cl) puts each triangle, per slice, into the occupied tiles of a
     conservative bound of where it is while photons of that slice can meet it: count,
     prefix sum, fill (the list size is the one number read back);
  4. the resolve kernel tests each receiver's own photon segment against the triangles of
     its (slice, tile), in each triangle's rest frame (cl/tb_shadow.h exact_visibility),
     with raytrace_ref's lift and end gap.
  This is exact up to float rounding, so img.info["shadow_error_bound"] is 0; a translucent
  occluder passes (1 - opacity) per surface crossed, as in raytrace_ref. Where float32
  rounding of the events may exceed that epsilon, a RuntimeWarning is issued and recorded
  in img.info["shadow_exact"]["precision_warning"].
"""
from __future__ import annotations

import warnings

import numpy as np

from ..camera import camera_basis
from ..errors import caller_stacklevel
from .frame_setup import pack_frames, pack_view
from .kernel_args import ordered_args
from .layouts import SHADOW_INFO, records
from .opencl import wait_idle
ENTRY_BYTES = 8         # an exact-list entry: (triangle, fine box) int2 (cl/shadow_bin.cl)
# The exact lists' kernels, built as one program: every build costs a first frame ~130 ms
# even from PoCL's cache (an empty kernel's program as much), on the 2-core VM; without
# fragments (opaque scenes) the window, occupancy and binning kernels share one build.
SHADOW_PROGRAM = ("shadow_window.cl", "shadow_bin.cl")
MAX_UNOCCUPIED_ENTRIES = 1 << 21   # 16 MB of list entries (ShadowStage._skip_occupancy)
FACE_AXES = [((1, 0, 0), (0, 1, 0)), ((-1, 0, 0), (0, 1, 0)), ((0, 1, 0), (0, 0, 1)),
             ((0, -1, 0), (0, 0, 1)), ((0, 0, 1), (0, 1, 0)), ((0, 0, -1), (0, 1, 0))]


def face_bases(position, n: int):
    """The six fov-90 cameras of a cube map at `position` (order: +x -x +y -y +z -z)."""
    position = np.asarray(position, np.float64)
    # a step of the position's own scale: position + 1 rounds to position far out (a light
    # at 1e30: forward 0/0, found by fuzzing); only the direction matters
    step = max(1.0, float(np.abs(position).max()))
    return [camera_basis(position, position + step * np.array(f, float), up, 90.0, n, n)
            for f, up in FACE_AXES]


def faces_rows() -> np.ndarray:
    """(18 * 4,) float32: forward, right, up of each face, as cl/tb_shadow.h reads them."""
    rows = np.zeros((6, 3, 4), np.float32)
    for i, b in enumerate(face_bases((0, 0, 0), 2)):
        rows[i, 0, :3], rows[i, 1, :3], rows[i, 2, :3] = b.forward, b.right, b.up
    return rows.ravel()


def no_shadows(lights: int) -> np.ndarray:
    """ShadowInfo records (at least one) that make every light unshadowed: no maps."""
    out = records(SHADOW_INFO, max(lights, 1))
    out["first_face"], out["first_tile"] = -1, -1
    return out


class ShadowStage:
    """Renders and keeps the static shadow maps of a scene's lights and builds the exact
    lists of the other occluders every frame; see the module docstring."""

    def __init__(self, renderer, resolution: int = 512, tiles: int = 40, slices: int = 12,
                 pretest: bool = True, max_unoccupied_entries: int = MAX_UNOCCUPIED_ENTRIES):
        self.renderer = renderer
        # max_unoccupied_entries: skip occupancy() where the lists cannot outgrow this (0:
        # never skip; the lists' tiles that receivers read are the same either way).
        self.max_unoccupied_entries = max_unoccupied_entries
        # pretest: shadow_bin_count's capsule test before each slice's hull (False: every
        # slice the full way; the lists are the same, a cross-check of the shortcut).
        self.pretest = bool(pretest)
        self.resolution = resolution
        if not 1 <= tiles <= 64:
            raise ValueError("tiles must be in 1..64 (shadow_bin.cl packs tile boxes in 6 bits)")
        self.tiles = tiles              # G: exact-list tiles per cube face side
        if not 1 <= slices <= 32:
            raise ValueError("slices must be in 1..32 (shadow_bin.cl keeps a 32-bit slice mask)")
        self.slices = slices            # K: exact-list emission-time slices
        self._faces = faces_rows().reshape(6, 3, 4)[:, :, :3].astype(np.float64)
        self._occluder_cache: dict = {}       # (geometry key, light frame) -> _occluders
        self._worldline_key: dict = {}
        self._worldlines_cache: dict = {}
        self._static_key = None
        self._static: dict[int, np.ndarray] = {}      # light index -> host copy of its faces
        self._static_maps = None                      # their concatenation, when that is all
        self._pending = None                          # (stats, mapped entry count): frame_done

    def _render_cube(self, basis_position, t_from, betas, enabled, geometry, c, faces=range(6)):
        """Keys (6, N, N) uint64 of one cube map; faces not asked for stay empty (lit).
        (resolve reads them as occluder_distances.)"""
        import pyopencl as cl
        r = self.renderer
        n = self.resolution
        out = np.zeros((6, n, n), np.uint64)
        frames = pack_frames(betas, basis_position, t_from, c, enabled)
        for i, basis in enumerate(face_bases(basis_position, n)):
            if i not in faces:
                continue
            view = pack_view(basis, t_from, geometry.triangle_count, r.tile_height, c)
            # no back-face culling from a light: it may sit inside a closed object
            tbuf, _ = r.visibility(view, frames, basis, geometry.triangle_count, "shadow_tbuffer",
                                   cull_back=False)
            cl.enqueue_copy(r.queue, out[i], tbuf)
        return out

    def window(self, tbuf, view_buf, frames_buf, lights_buf, lights: int, height: int,
               fragments=None):
        """Per light, the light-frame earliest emission, latest emission and latest reception
        times of the photons lighting the visible receivers: (L, 3) float64 (+inf, -inf,
        -inf: no receivers; NaN or infinities otherwise: the times overflowed). Runs on the
        device; reads back 4 ints per light."""
        import pyopencl as cl
        r = self.renderer
        q, b = r.queue, r.buffers
        kernel = self._receiver_kernel("shadow_window", fragments)
        init = np.empty((max(lights, 1), 4), np.int32)
        init[:, 0], init[:, 1:] = np.iinfo(np.int32).max, np.iinfo(np.int32).min
        out_buf = b.upload(q, "shadow_window", init)
        frag_buf = fragments[0] if fragments else b.get("fragments_unused", 16)
        kernel(q, (-(-height // 16) * 16,), (16,),
               *ordered_args("shadow_window.cl", "shadow_window", tbuffer=tbuf, view=view_buf,
                             frames=frames_buf, lights=lights_buf, fragments=frag_buf,
                             window=out_buf))
        wait_idle(q)                              # (the read then finds the queue idle)
        cl.enqueue_copy(q, init, out_buf)
        return windows_of(init, lights)

    @staticmethod
    def epsilon(geometry) -> float:
        """raytrace_ref's epsilon (receiver lift and end gap): 1e-5 of the scene's size."""
        if not geometry.triangle_count:
            return 1e-5
        verts = np.concatenate([geometry.v0, geometry.v1, geometry.v2]).astype(np.float64)
        return 1e-5 * max(float(np.abs(verts).max()),
                          float(np.linalg.norm(verts.max(0) - verts.min(0))), 1e-6)

    def occupancy(self, receivers, info_rows, n_tiles: int):
        """Device buffer of one bit per exact-list tile (uint32 words): set where some
        visible receiver looks the tile up (the tile of its light direction in the slice of
        its emission time); a device pass over the Time-Buffer, nothing read back."""
        import pyopencl as cl
        from .triangles import round_up
        tbuf, view_buf, frames_buf, lights_buf, width, height, fragments = receivers
        r = self.renderer
        q, b = r.queue, r.buffers
        kernel = self._receiver_kernel("shadow_occupancy", fragments)
        n_words = (n_tiles + 31) // 32
        bits_buf = b.get("shadow_occupancy", 4 * n_words)
        cl.enqueue_fill_buffer(q, bits_buf, np.uint32(0), 0, 4 * n_words)
        info_buf = b.upload(q, "shadow_info_plan", info_rows)
        frag_buf = fragments[0] if fragments else b.get("fragments_unused", 16)
        n = width * height
        kernel(q, (round_up(n, 64),), (64,),
               *ordered_args("shadow_window.cl", "shadow_occupancy", tbuffer=tbuf, view=view_buf,
                             frames=frames_buf, lights=lights_buf, fragments=frag_buf,
                             info=info_buf, faces=r._faces_buf, bits=bits_buf))
        return bits_buf

    def _skip_occupancy(self, plans) -> bool:
        """Few exact-list triangles: binning each into every tile of its bound costs less
        than occupancy()'s pass over every pixel, and the tiles receivers read hold the same
        triangles either way; the lists then hold at most max_unoccupied_entries."""
        worst = sum(len(exact) * k * 6 * self.tiles ** 2 for _, _, exact, (_, _, k, _), _ in plans)
        return worst <= self.max_unoccupied_entries

    def every_tile(self, n_tiles: int):
        """occupancy()'s buffer with every tile's bit set."""
        import pyopencl as cl
        n_words = (n_tiles + 31) // 32
        bits_buf = self.renderer.buffers.get("shadow_occupancy", 4 * n_words)
        cl.enqueue_fill_buffer(self.renderer.queue, bits_buf, np.uint32(0xFFFFFFFF), 0,
                               4 * n_words)
        return bits_buf

    def _occluders(self, geometry, light_frame: int):
        """For a light at rest in `light_frame`: whether opaque triangles are at rest with it
        (a static map), the plane (unit normal (3,), offset) they all lie in or None, and the
        indices of the triangles the exact lists hold (those of other frames, and the
        translucent ones). Kept per geometry: each is a pass over every triangle."""
        key = (self.renderer.geometry_key, light_frame)
        if key not in self._occluder_cache:
            if self._occluder_cache and next(iter(self._occluder_cache))[0] != key[0]:
                self._occluder_cache.clear()
            at_rest = geometry.frame_index == light_frame
            static = at_rest & ~geometry.translucent
            self._occluder_cache[key] = (bool(np.any(static)), common_plane(geometry, static),
                                         np.nonzero(~at_rest | geometry.translucent)[0])
        return self._occluder_cache[key]

    def _defines(self) -> dict:
        return {} if self.pretest else {"TB_NO_PRETEST": 1}

    def _receiver_kernel(self, name, fragments):
        """A kernel of cl/shadow_window.cl over the receivers, built for the A-Buffer's
        slots when there are fragments (ProgramCache keeps each build)."""
        slots = fragments[1] if fragments else 0
        defines = self._defines() | ({"TB_FRAGMENTS": slots} if slots else {})
        return self.renderer.programs.kernel(SHADOW_PROGRAM, name, **defines)

    def _kernel(self, name):
        return self.renderer.programs.kernel(SHADOW_PROGRAM, name, **self._defines())

    def bin(self, plans, bits_buf, n_tiles: int, prepared):
        """Fill the exact lists on the device (cl/shadow_bin.cl), one light after the other:
        count (keeping each triangle's tile boxes), scan, fill. plans: (light index, light
        frame, triangle indices, (t_first, dt, K, t_last), first tile). Returns the device
        buffers (tile_start (n_tiles + 1,), tile_tris) and the number of (tile, triangle)
        entries; one int per light is read back, to size the lists, unless their bound is
        small (then the number is a mapped (1,) array, valid once the queue has finished)."""
        import pyopencl as cl
        r = self.renderer
        q, b = r.queue, r.buffers
        g = self.tiles
        counts = b.get("shadow_tile_counts", 4 * n_tiles)
        cl.enqueue_fill_buffer(q, counts, np.int32(0), 0, 4 * n_tiles)
        start = b.get("shadow_tile_start", 4 * (n_tiles + 1))
        cl.enqueue_fill_buffer(q, start, np.int32(0), 0, 4)
        count, fill = self._kernel("shadow_bin_count"), self._kernel("shadow_bin_fill")
        scan = self._kernel("shadow_scan")
        names = sorted(["shadow_tile_tris", "shadow_tile_tris_grown"], key=b.size, reverse=True)
        # A triangle enters each tile at most once per slice: where that bound is small, lists
        # of its size need no sizing read (and no wait for the queue).
        worst = sum(len(exact) * k * 6 * g * g for _, _, exact, (_, _, k, _), _ in plans)
        bounded = worst <= self.max_unoccupied_entries
        tris = b.get(names[0], ENTRY_BYTES * worst if bounded else 16)   # (the larger of the two)
        capacity, total = b.size(names[0]) // ENTRY_BYTES, 0
        end = np.zeros(1, np.int32)
        for li, lf, exact, (t_first, dt, k, t_last), first in plans:
            lines = self._worldlines(prepared, li, lf, exact)
            lines.rebase(q, t_first)
            n_exact = len(exact)
            size = (-(-n_exact // 64) * 64,)
            cull_buf = b.upload(q, "shadow_cull_objects", lines.exit_culled(t_first, t_last))
            boxes = b.get("shadow_boxes", 8 * n_exact * k * 6)    # one light's at a time
            slice_mask = b.get("shadow_slice_mask", 4 * n_exact)
            count(q, size, (64,), lines.x0, lines.v, np.int32(n_exact), np.int32(k),
                  np.float32(t_first), np.float32(dt), np.float32(t_last), np.float32(prepared.c),
                  np.int32(g), np.int32(first), r._faces_buf, bits_buf, counts, boxes,
                  slice_mask, lines.slot, cull_buf)
            n_light = k * 6 * g * g
            scan(q, (1,), None, counts, start, np.int32(first), np.int32(n_light))
            if bounded:
                fill(q, size, (64,), lines.tri, np.int32(n_exact), np.int32(k), np.int32(g),
                     np.int32(first), bits_buf, counts, start, boxes, slice_mask, tris)
                continue
            wait_idle(q)                          # (the read then finds the queue idle)
            cl.enqueue_copy(q, end, start, src_offset=4 * (first + n_light))
            if int(end[0]) < 0:                   # the 32-bit offsets wrapped
                from ..errors import DeviceError
                raise DeviceError("the exact shadow lists need more than 2^31 entries: reduce "
                                  "the occluders' triangle count or the number of lights")
            if int(end[0]) > capacity:            # grow, keeping the earlier lights' lists
                capacity = max(int(end[0]), 2 * capacity)
                grown = b.get(names[1], ENTRY_BYTES * capacity)
                if total:
                    cl.enqueue_copy(q, grown, tris, byte_count=ENTRY_BYTES * total)
                names.reverse()
                tris = grown
            total = int(end[0])
            fill(q, size, (64,), lines.tri, np.int32(n_exact), np.int32(k), np.int32(g),
                 np.int32(first), bits_buf, counts, start, boxes, slice_mask, tris)
        if bounded:                               # the entry count, read once the frame waits
            total = cl.enqueue_map_buffer(q, start, cl.map_flags.READ, 4 * n_tiles, (1,),
                                          np.int32, is_blocking=False)[0]
        return start, tris, total

    def _worldlines(self, prepared, li, light_frame, exact) -> "_Worldlines":
        """The worldlines of light li's exact-list triangles on the device, uploaded once per
        geometry, frame velocities and light position (_Worldlines)."""
        geometry, frames, c = prepared.geometry, prepared.frames, prepared.c
        x_light = prepared.lights.position[li]
        key = (self.renderer.geometry_key, light_frame, c,
               tuple((tuple(f.beta), tuple(f.origin), f.origin_time) for f in frames),
               tuple(np.asarray(x_light).tolist()))
        if self._worldline_key.get(li) != key:
            m = len(exact)
            xa = np.empty((m, 3, 3))
            ta = np.empty((m, 3))
            va = np.empty((m, 3, 3))
            fi = geometry.frame_index[exact]
            frame_light = frames[light_frame]
            for f in np.unique(fi):
                sel = np.nonzero(fi == f)[0]
                tri = exact[sel]
                verts = np.stack([geometry.v0[tri], geometry.v1[tri], geometry.v2[tri]], 1)
                x, t, vel = worldlines_in_light_frame(verts.reshape(-1, 3), frames[f].beta,
                                                      frame_light.beta, c, frames[f],
                                                      frame_light)
                xa[sel], ta[sel], va[sel] = x.reshape(-1, 3, 3), t.reshape(-1, 3), vel.reshape(-1, 3, 3)
            xa -= np.asarray(x_light, np.float64)
            self._worldlines_cache[li] = _Worldlines(self.renderer, li, xa, ta, va, exact,
                                                     geometry)
            self._worldline_key[li] = key
        return self._worldlines_cache[li]

    def _static_key_of(self, prepared):
        lights = prepared.lights
        return (self.renderer.geometry_key, lights.frame.tobytes(), lights.position.tobytes(),
                self.resolution)

    def static_maps_due(self, prepared) -> bool:
        """Whether prepare() renders a static map this frame (its first with these lights
        and geometry): those passes reuse the camera pass's tile lists, so the camera pass
        is checked for overflow before them."""
        fresh = self._static_key_of(prepared) != self._static_key
        return any((fresh or li not in self._static)
                   and self._occluders(prepared.geometry, int(prepared.lights.frame[li]))[0]
                   for li in range(prepared.lights.count))

    def frame_done(self) -> None:
        """After the frame's wait: the exact lists' entry count into the frame's stats,
        where bin() left it to be read then."""
        if self._pending is not None:
            stats, total = self._pending
            stats["exact_pairs"] = int(total[0])
            total.base.release()
            self._pending = None

    def prepare(self, prepared, eps: float, receivers=None):
        """Static maps and exact lists for every light of a prepared scene
        (tbuffer.prepared.PreparedScene). receivers: None (no exact lists needed) or the
        visible pass's device buffers (tbuf, view, frames, lights, width, height, fragments or
        None) for window() and occupancy(). Returns (maps (M, N, N) float32 occluder
        distances (occluder_distances), info: ShadowInfo records (layouts.SHADOW_INFO),
        lists: None or the device buffers (tile_start, tile_tris) of the exact lists, error
        bound in scene units, stats dict)."""
        n = self.resolution
        geometry, lights = prepared.geometry, prepared.lights
        n_lights, n_frames = lights.count, len(prepared.frames)
        key = self._static_key_of(prepared)
        if key != self._static_key:
            self._static, self._static_key, self._static_maps = {}, key, None
        maps, info = [], no_shadows(n_lights)
        faces = 0
        stats = {"exact_triangles": 0, "exact_pairs": 0}
        g, k = self.tiles, self.slices
        windows = None
        if receivers is not None:
            tbuf, view_buf, frames_buf, lights_buf, _, height, fragments = receivers
            windows = self.window(tbuf, view_buf, frames_buf, lights_buf, n_lights,
                                  height, fragments)
        plans, tiles_done = [], 0
        for li in range(n_lights):
            lf = int(lights.frame[li])
            info[li]["face_resolution"] = n
            info[li]["lift"], info[li]["end_gap"] = eps, eps
            opaque_at_rest, plane, exact = self._occluders(geometry, lf)
            if plane is not None:
                info[li]["static_planar"] = 1
                info[li]["static_plane"] = [*plane[0], plane[1]]
            if opaque_at_rest:
                if li not in self._static:
                    # In the light's frame: its own occluders at rest, the light as camera.
                    betas = np.zeros((n_frames, 3))
                    enabled = [f == lf for f in range(n_frames)]
                    self._static[li] = occluder_distances(self._render_cube(
                        lights.position[li], 0.0, betas, enabled, geometry, prepared.c))
                maps.append(self._static[li])
                info[li]["first_face"] = faces
                faces += 6
            if windows is None or len(exact) == 0:
                continue
            lo, mid, hi = windows[li]
            if lo > mid:                              # no visible receivers
                continue
            if not np.all(np.isfinite([lo, mid, hi])):   # times near 1e30 at beta ~ 1
                from ..errors import SceneError
                raise SceneError(f"{prepared.source}: exact shadows: light {li}: the shadow "
                                 "window's event times overflow: move the scene's times "
                                 "towards 0")
            if not lo <= mid <= hi:
                continue
            # Float rounding of the kernels' receiver events: pad the window a little.
            pad = 1e-4 * (hi - lo) + 1e-5 * max(abs(lo), abs(hi), 1.0)
            lo, mid, hi = lo - pad, mid + pad, hi + pad
            dt = (mid - lo) / k
            # Exact to float rounding: warn where float32 event coordinates are too coarse
            # for raytrace_ref's epsilon (lift and end gap) that both renderers use.
            speed = max(float(np.linalg.norm(b)) for b in prepared.frame_beta)
            magnitude = (max(abs(lo), abs(hi)) * prepared.c * (1 + 2 * speed / np.sqrt(
                max(1 - speed * speed, 1e-12))) + eps * 1e5)
            if 4 * magnitude * 2.0 ** -24 > eps:     # a few float32 roundings
                stats["precision_warning"] = (
                    f"light {li}: event coordinates up to {magnitude:.3g} scene units in "
                    f"float32 round to more than the shadow epsilon {eps:.3g}: moving-occluder "
                    "shadows may show acne or leaks (move the scene's times towards 0)")
                warnings.warn("exact shadows: " + stats["precision_warning"], RuntimeWarning,
                              stacklevel=caller_stacklevel())
            info[li]["slice_start"], info[li]["slice_length"] = lo, dt
            info[li]["slices"] = k
            info[li]["first_tile"], info[li]["tiles_per_side"] = tiles_done, g
            plans.append((li, lf, exact, (lo, dt, k, hi), tiles_done))
            tiles_done += k * 6 * g * g
        lists = None
        if plans:
            bits = (self.every_tile(tiles_done) if self._skip_occupancy(plans)
                    else self.occupancy(receivers, info, tiles_done))
            start, tris, total = self.bin(plans, bits, tiles_done, prepared)
            lists = (start, tris)
            stats["exact_triangles"] = sum(len(p[2]) for p in plans)
            if isinstance(total, np.ndarray):     # (frame_done fills it in)
                self._pending = (stats, total)
            else:
                stats["exact_pairs"] = total
        if faces == len(self._static) * 6 and self._static_maps is not None:
            all_maps = self._static_maps          # static maps only: the same array as before
        else:
            all_maps = np.concatenate(maps) if maps else np.full((1, 1, 1), np.inf, np.float32)
            if faces == len(self._static) * 6:
                self._static_maps = all_maps
        return all_maps, info, lists, 0.0, stats


class _Worldlines:
    """One light's exact-list triangles on the device, for cl/shadow_bin.cl: x0, v (3 T, 4)
    float32 per vertex, its light-frame position relative to the light at a reference time
    t_ref (xyz; w = t_ref) and its velocity; tri (T,) int32 the triangle indices; slot (T,)
    int32 each triangle's object among `objects`, -1 for faces of open or translucent
    surfaces. rebase() moves t_ref to the frame's window when it has drifted away, so the
    float32 positions stay as exact as where they were uploaded.

    Exit faces: a photon from the light (the origin of the light frame) enters a face from
    its front side, so the light must be in front of the face's plane when the photon
    leaves. A face of a closed opaque surface with the light behind its plane at both ends
    of the window (n . P0(t) is linear in t: the face translates rigidly) can only be an
    exit, and every photon such a surface blocks also crosses an entry, as long as the light
    is outside it. shadow_bin_count drops those faces of the objects exit_culled() names."""

    def __init__(self, renderer, li, xa, ta, va, exact, geometry):
        q, b = renderer.queue, renderer.buffers
        self._buffers, self._name = b, f"shadow_worldline_x0/{li}"
        self._x_at_0 = xa - ta[..., None] * va                     # (T, 3, 3) at time 0
        self._va = va
        self._speed = float(np.abs(va).max(initial=0.0))
        self.t_ref, self._scale, self.x0 = None, 1.0, None
        obj = geometry.obj_index[exact]
        self.objects, slot = np.unique(obj, return_inverse=True)
        # Per object its box at time 0 and its velocity (points at rest in one frame share
        # one light-frame velocity).
        self.lo = np.full((len(self.objects), 3), np.inf)
        self.hi = np.full((len(self.objects), 3), -np.inf)
        np.minimum.at(self.lo, slot, self._x_at_0.min(axis=1))
        np.maximum.at(self.hi, slot, self._x_at_0.max(axis=1))
        self.velocity = np.zeros((len(self.objects), 3))
        self.velocity[slot] = va[:, 0]
        # Faces of open or translucent surfaces always stay: slot -1.
        closed_opaque = geometry.closed[exact] & (geometry.opacity[obj] >= 1.0)
        slot = np.where(closed_opaque, slot, -1)
        v = np.zeros((va.size // 3, 4), np.float32)
        v[:, :3] = va.reshape(-1, 3)
        self.v = b.upload(q, f"shadow_worldline_v/{li}", v)
        self.tri = b.upload(q, f"shadow_worldline_tri/{li}", exact.astype(np.int32))
        self.slot = b.upload(q, f"shadow_worldline_slot/{li}", slot.astype(np.int32))

    def rebase(self, queue, t_first: float) -> None:
        """Upload x0 at t_ref = t_first unless the kernels' step from t_ref to the window
        moves the vertices less than 1% of their distance from the light."""
        if self.t_ref is not None and abs(t_first - self.t_ref) * self._speed <= 0.01 * self._scale:
            return
        x_ref = self._x_at_0 + t_first * self._va
        x0 = np.empty((x_ref.size // 3, 4), np.float32)
        x0[:, :3], x0[:, 3] = x_ref.reshape(-1, 3), t_first
        self.x0 = self._buffers.upload(queue, self._name, x0)
        self.t_ref = t_first
        self._scale = float(np.linalg.norm(x_ref, axis=-1).max(initial=0.0)) + 1.0

    def exit_culled(self, t_first: float, t_last: float) -> np.ndarray:
        """(objects,) int32: 1 where shadow_bin_count may drop exit faces over the window
        [t_first, t_last]: objects whose swept box (at both ends, moving linearly) does not
        hold the light."""
        ends = [(self.lo + t * self.velocity, self.hi + t * self.velocity)
                for t in (t_first, t_last)]
        lo = np.minimum(ends[0][0], ends[1][0])
        hi = np.maximum(ends[0][1], ends[1][1])
        pad = 1e-6 * (np.abs(lo) + np.abs(hi)) + 1e-9
        around_light = np.all((lo - pad <= 0.0) & (hi + pad >= 0.0), axis=1)
        return (~around_light).astype(np.int32)


def common_plane(geometry, mask):
    """The plane (unit normal (3,), offset w: n . x = w) that all triangles `mask` (T,) bool
    lie in, within 1e-6 of the scene's size, or None (none selected, or not coplanar)."""
    idx = np.nonzero(mask)[0]
    if len(idx) == 0:
        return None
    verts = np.concatenate([geometry.v0[idx], geometry.v1[idx], geometry.v2[idx]]).astype(np.float64)
    normals = np.cross(geometry.v1[idx] - geometry.v0[idx], geometry.v2[idx] - geometry.v0[idx])
    k = int(np.argmax(np.einsum("ij,ij->i", normals, normals)))
    n = normals[k].astype(np.float64)
    if not np.linalg.norm(n) > 0:
        return None
    n /= np.linalg.norm(n)
    w = float(n @ geometry.v0[idx[k]].astype(np.float64))
    size = max(float(np.abs(verts).max()), 1e-6)
    return (n, w) if np.abs(verts @ n - w).max() <= 1e-6 * size else None


def occluder_distances(keys: np.ndarray) -> np.ndarray:
    """The first occluder's distance s (float32) of each Time-Buffer key (cl/tb_keys.h
    time_key: s's bits inverted in the high word), +inf where no key (0): what the resolve
    kernel's shadow-map lookups compare (cl/tb_shadow.h cube_visibility)."""
    keys = np.asarray(keys, np.uint64)
    s = (~(keys >> np.uint64(32)).astype(np.uint32)).view(np.float32)
    return np.where(keys != 0, s, np.float32(np.inf))


def windows_of(ints: np.ndarray, lights: int) -> np.ndarray:
    """cl/shadow_window.cl's ints (L, 4) -> ShadowStage.window's (L, 3) float64 windows; a
    light that no receiver reached (its ints as initialised) gets (+inf, -inf, -inf)."""
    out = decode_ordered(ints).astype(np.float64)[:lights, :3]
    out[ints[:lights, 0] == np.iinfo(np.int32).max] = (np.inf, -np.inf, -np.inf)
    return out


def decode_ordered(ints: np.ndarray) -> np.ndarray:
    """Inverse of cl/shadow_window.cl ordered(): int32 -> float32."""
    i = np.asarray(ints, np.int32)
    return np.where(i >= 0, i, i ^ np.int32(0x7fffffff)).astype(np.int32).view(np.float32)


def worldlines_in_light_frame(x_rest, beta, beta_light, c: float = 1.0, frame=None,
                              frame_light=None):
    """Worldlines in the light's frame (velocity beta_light) of points at rest in the frame
    of velocity beta (x_rest (N, 3), rest coordinates): an event (x0 (N, 3), t0 (N,)) on each
    and the velocity v (N, 3), so the point is at x0 + (t - t0) v at light-frame time t
    (Lorentz-contracted, moving with the frame's velocity in the light frame). frame and
    frame_light (scene Frames, optional) bring their origin events (docs/scenes.md); without
    them both frames coincide with S at 0, 0."""
    from ..relativity import camera_from_object, object_from_camera, velocity_in_frame
    x_rest = np.asarray(x_rest, np.float64)
    o, ot = (None, 0.0) if frame is None else (frame.origin, frame.origin_time)
    ol, olt = (None, 0.0) if frame_light is None else (frame_light.origin, frame_light.origin_time)
    x_s, t_s = camera_from_object(x_rest, np.zeros(len(x_rest)), beta, c, o, ot)
    xa, ta = object_from_camera(x_s, t_s, beta_light, c, ol, olt)
    # one velocity for the whole frame, from the boost itself: a difference of two events
    # along each worldline cancels to 0 / 0 where the times are large (an origin time of 1e19)
    v = velocity_in_frame(beta, beta_light, c)
    return xa, ta, np.broadcast_to(v, xa.shape).copy()


