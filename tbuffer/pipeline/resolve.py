"""Stage 6 host side: resolve the Time-Buffer keys and shade (cl/resolve.cl).

Two builds of one kernel: the RGB one (no options) and the spectral Doppler one
(-DTB_DOPPLER=1, built on first use), which reads the tables of tbuffer/spectral.py.
"""
from __future__ import annotations

import sys

import numpy as np

from .constants import TB_RESOLVE_RUN
from .kernel_args import ordered_args
from .layouts import DOPPLER_VIEW, records

LOCAL_SIZE = 16       # work-items per work-group


def pack_doppler_view(tables, searchlight: bool, texture_rows: int, xyz_to_rgb,
                      light_table_row: int) -> np.ndarray:
    """The DopplerView struct of cl/tb_spectral.h for the tables of tbuffer/spectral.py
    (DopplerTables), with the XYZ -> RGB matrix and the tables' light row of the prepared
    scene (tbuffer.prepared.PreparedDoppler): one record of layouts.DOPPLER_VIEW."""
    out = records(DOPPLER_VIEW)
    dv = out[0]
    dv["xyz_to_rgb"][:, :3] = xyz_to_rgb
    n1, n2, U, V = tables.n1, tables.n2, tables.u_max, tables.v_max
    dv["grid1"] = [-U, (n1 - 1) / (2 * U), -V, (n1 - 1) / (2 * V)]
    dv["grid2"] = [-U, (n2 - 1) / (2 * U), -V, (n2 - 1) / (2 * V)]
    dv["n1"], dv["n2"], dv["spectra"] = n1, n2, tables.n_spectra
    dv["searchlight"] = 1 if searchlight else 0
    dv["light_table_row"] = light_table_row
    dv["texture_rows"] = texture_rows
    return out


class ResolveStage:
    def __init__(self, programs):
        self.programs = programs
        self._blocks: list[OutputBlock] = []   # _output_planes
        self._written = None                    # the last run's output buffer (map_outputs)
        self.finished = None                    # the last run's kernel event
        self.variants = {(False, 0, False): programs.kernel("resolve.cl", "resolve_shade")}

    @property
    def kernel(self):
        return self.variants[(False, 0, False)]

    def variant(self, doppler: bool, fragments: int, textures: bool = False):
        """The plain build, or one with Doppler (and palette textures) and/or A-Buffer
        compositing (built on first use)."""
        key = (bool(doppler), int(fragments), bool(doppler and textures))
        if key not in self.variants:
            defines = {}
            if doppler:
                defines["TB_DOPPLER"] = 1
            if key[2]:
                defines["TB_DOPPLER_TEXTURES"] = 1
            if fragments:
                defines["TB_FRAGMENTS"] = fragments
            self.variants[key] = self.programs.kernel("resolve.cl", "resolve_shade", **defines)
        return self.variants[key]

    def run(self, queue, buffers, tbuf, view_buf, frames_buf, lights_buf, g, maps_buf, info_buf,
            faces_buf, width, height, doppler=None, fragments=None, shadow_tiles=None,
            range_z=np.inf, preview=None):
        """Enqueues the kernel; returns host arrays rgb (H, W, 3), t, z, d (H, W) float32,
        prim_id, obj_id (H, W) uint32, which hold the image once map_outputs' map is done. doppler: None (RGB shading) or the device buffers (view, table1d, table2d,
        material, palette textures: bool) of the spectral Doppler shading. fragments: None or (buffer, slots) of the
        A-Buffer written by raster_fragments. shadow_tiles: None or the device buffers
        (tile_start, tile_tris) of the exact shadow lists (tbuffer/pipeline/shadows.py).
        range_z: the kernel's screening for the numeric-range checks (checks.py
        check_frame_range): views["range"] (uint8 per run of TB_RESOLVE_RUN pixels) is 1
        where a surface pixel has a non-finite T or Z or a Z below range_z. preview: None, or
        the kernel's (preview_table, preview_range) (preview.PreviewTables): then
        views["preview"] holds the 8-bit preview (cl/tb_preview.h)."""
        n = width * height
        buf, planes, views = self._output_planes(buffers, width, height)
        kernel = self.variant(doppler is not None, fragments[1] if fragments else 0,
                              doppler is not None and doppler[4])
        if doppler is None:                     # (RGB: small unread stand-ins)
            doppler = (buffers.get("doppler_unused_view", DOPPLER_VIEW.itemsize),
                       *(buffers.get("doppler_unused", 16),) * 3)
        fragments_buf = fragments[0] if fragments else buffers.get("fragments_unused", 16)
        if preview is None:                     # (no preview: range x 0, an unread stand-in)
            preview = (buffers.get("preview_unused", 16), np.zeros(4, np.int32))
        if shadow_tiles is None:
            shadow_tiles = (buffers.get("shadow_tiles_unused", 16),) * 2
        args = ordered_args(
            "resolve.cl", "resolve_shade", tbuffer=tbuf, view=view_buf, frames=frames_buf,
            lights=lights_buf, records=g["records"], shading=g["shading"], color=g["color"],
            texture_info=g["texture_info"], texels=g["texels"], shadow_maps=maps_buf,
            shadow_info=info_buf, shadow_faces=faces_buf, dv=doppler[0], table1d=doppler[1],
            table2d=doppler[2], material_index=doppler[3], fragments=fragments_buf,
            opacity=g["opacity"], shadow_tile_start=shadow_tiles[0],
            shadow_tile_tris=shadow_tiles[1],
            range_z=np.float32(range_z), preview_table=preview[0], preview_range=preview[1],
            **{arg: planes[name] for name, arg, _, _ in self.OUTPUTS + self.RUN_OUTPUTS
               + self.ASKED_OUTPUTS})
        groups = max(-(-n // (TB_RESOLVE_RUN * LOCAL_SIZE)), 1)
        self.finished = kernel(queue, (groups * LOCAL_SIZE,), (LOCAL_SIZE,), *args)
        self._written = buf
        return views

    def map_outputs(self, queue):
        """Maps the last run's output block without waiting (free on a CPU device, and an
        enqueued map returns at once): its host arrays hold the image once the queue has
        finished; release() the returned map then."""
        import pyopencl as cl
        buf, self._written = self._written, None
        mapped, _ = cl.enqueue_map_buffer(queue, buf, cl.map_flags.READ, 0, (buf.size,), np.uint8,
                                          is_blocking=False)
        return mapped.base

    # (channel, the kernel's parameter, dtype, values per pixel), in the host block's order
    OUTPUTS = (("rgb", "rgb", np.float32, 3), ("t", "t_out", np.float32, 1),
               ("z", "z_out", np.float32, 1), ("prim_id", "id_out", np.uint32, 1),
               ("obj_id", "obj_out", np.uint32, 1), ("d", "d_out", np.float32, 1))
    # the same, one value per run of TB_RESOLVE_RUN pixels (a flat array)
    RUN_OUTPUTS = (("range", "range_out", np.uint8, 1),)
    # what resolve writes only where a frame asks for it: the 8-bit preview (preview.py)
    ASKED_OUTPUTS = (("preview", "preview_out", np.uint8, 3),)

    def _output_planes(self, buffers, width, height):
        """A host block no Image still uses (the Image keeps its planes), wrapped as the
        device buffer the kernel writes (CL_MEM_USE_HOST_PTR: no copy on a CPU device) and
        cut into aligned sub-buffers, one per output; returns (buffer, sub-buffers, a fresh
        dict of the host views). A freed block is reused with its buffers and views (the
        first write to fresh memory costs a page fault per 4 KiB, ~20 ms at 1080p; the views
        and sub-buffers ~40 us a frame), the last OUTPUT_BLOCKS_KEPT of a size kept."""
        for block in self._blocks:
            if block.size == (width, height) and block.free():
                return block.buf, block.planes, dict(block.views)
        block = OutputBlock(buffers, width, height, self.OUTPUTS + self.ASKED_OUTPUTS,
                            self.RUN_OUTPUTS)
        self._blocks = [b for b in self._blocks if b.size == (width, height)
                        ][-(OUTPUT_BLOCKS_KEPT - 1):] + [block]
        return block.buf, block.planes, dict(block.views)


OUTPUT_BLOCKS_KEPT = 4


class OutputBlock:
    """One frame's output planes: a host block, its device buffer (CL_MEM_USE_HOST_PTR),
    one aligned sub-buffer (planes, by name) and one host view per output
    (ResolveStage.OUTPUTS, ASKED_OUTPUTS, RUN_OUTPUTS)."""

    def __init__(self, buffers, width: int, height: int, outputs, run_outputs):
        import pyopencl as cl
        self.size = (width, height)
        n = width * height
        runs = -(-n // TB_RESOLVE_RUN)
        align = max(buffers.device.mem_base_addr_align // 8, 64)
        # (name, kernel parameter, dtype, values, shape of the host view) per plane
        layout = ([(name, arg, dt, n * k, (height, width) + ((k,) if k > 1 else ()))
                   for name, arg, dt, k in outputs]
                  + [(name, arg, dt, runs * k, (runs * k,)) for name, arg, dt, k in run_outputs])
        offsets, size = [], 0
        for _, _, dtype, count, _ in layout:
            offsets.append(size)
            size += -(-count * np.dtype(dtype).itemsize // align) * align
        self.raw = np.empty(size + align, np.uint8)
        start = -self.raw.ctypes.data % align
        host = self.raw[start:start + size]
        self.buf = cl.Buffer(buffers.context, cl.mem_flags.WRITE_ONLY | cl.mem_flags.USE_HOST_PTR,
                             hostbuf=host)
        self.planes = {name: self.buf.get_sub_region(o, count * np.dtype(dt).itemsize)
                       for o, (name, _, dt, count, _) in zip(offsets, layout)}
        self.views = {name: host[o:o + count * np.dtype(dt).itemsize].view(dt).reshape(shape)
                      for o, (name, _, dt, count, shape) in zip(offsets, layout)}
        del host
        # references to the block's memory held by the block itself (views of a view name
        # the block as their base, as numpy keeps no chains): any more are a user's
        self._own_refs = self._references()

    def _references(self) -> list[int]:
        """Reference counts of the block's memory and of each of its views."""
        return [sys.getrefcount(self.raw)] + [sys.getrefcount(v) for v in self.views.values()]

    def free(self) -> bool:
        """No Image or other array outside the block uses its memory: nothing holds one of
        its views, nor a view of its own onto the block."""
        return all(n <= own for n, own in zip(self._references(), self._own_refs))
