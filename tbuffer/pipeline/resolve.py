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
        self._host_blocks: list[np.ndarray] = []
        self._written = None                    # the last run's output buffer (map_outputs)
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
            range_z=np.inf):
        """Enqueues the kernel; returns host arrays rgb (H, W, 3), t, z, d (H, W) float32,
        prim_id, obj_id (H, W) uint32, which hold the image once map_outputs' map is done. doppler: None (RGB shading) or the device buffers (view, table1d, table2d,
        material, palette textures: bool) of the spectral Doppler shading. fragments: None or (buffer, slots) of the
        A-Buffer written by raster_fragments. shadow_tiles: None or the device buffers
        (tile_start, tile_tris) of the exact shadow lists (tbuffer/pipeline/shadows.py).
        range_z: the kernel's screening for the numeric-range checks (checks.py
        check_frame_range): views["range"] (uint8 per run of TB_RESOLVE_RUN pixels) is 1
        where a surface pixel has a non-finite T or Z or a Z below range_z."""
        from .triangles import round_up
        n = width * height
        buf, planes, views = self._output_planes(buffers, width, height)
        kernel = self.variant(doppler is not None, fragments[1] if fragments else 0,
                              doppler is not None and doppler[4])
        if doppler is None:                     # (RGB: small unread stand-ins)
            doppler = (buffers.get("doppler_unused_view", DOPPLER_VIEW.itemsize),
                       *(buffers.get("doppler_unused", 16),) * 3)
        fragments_buf = fragments[0] if fragments else buffers.get("fragments_unused", 16)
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
            range_z=np.float32(range_z),
            **{arg: plane for (_, arg, _, _), plane in zip(self.OUTPUTS + self.RUN_OUTPUTS,
                                                           planes)})
        kernel(queue, (round_up(-(-n // TB_RESOLVE_RUN), LOCAL_SIZE),), (LOCAL_SIZE,), *args)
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

    def _free_host_block(self, nbytes: int) -> np.ndarray:
        """A host block of nbytes that no Image still uses: a freed one is reused, since
        the first write to fresh memory costs a page fault per 4 KiB (~20 ms at 1080p)."""
        for raw in self._host_blocks:
            # references: the list, the loop variable and getrefcount's argument
            if raw.nbytes == nbytes and sys.getrefcount(raw) <= 3:
                return raw
        raw = np.empty(nbytes, np.uint8)
        self._host_blocks = [b for b in self._host_blocks if b.nbytes == nbytes][-3:] + [raw]
        return raw

    def _output_planes(self, buffers, width, height):
        """A fresh host array per frame (the Image keeps it), wrapped as the device buffer
        the kernel writes (CL_MEM_USE_HOST_PTR: no copy on a CPU device) and cut into aligned
        sub-buffers, one per output."""
        import pyopencl as cl
        n = width * height
        runs = -(-n // TB_RESOLVE_RUN)
        align = max(buffers.device.mem_base_addr_align // 8, 64)
        # (name, kernel parameter, dtype, values, shape of the host view) per plane
        layout = ([(name, arg, dt, n * k, (height, width) + ((k,) if k > 1 else ()))
                   for name, arg, dt, k in self.OUTPUTS]
                  + [(name, arg, dt, runs * k, (runs * k,))
                     for name, arg, dt, k in self.RUN_OUTPUTS])
        offsets, size = [], 0
        for _, _, dtype, count, _ in layout:
            offsets.append(size)
            size += -(-count * np.dtype(dtype).itemsize // align) * align
        raw = self._free_host_block(size + align)
        start = -raw.ctypes.data % align
        host = raw[start:start + size]
        buf = cl.Buffer(buffers.context, cl.mem_flags.WRITE_ONLY | cl.mem_flags.USE_HOST_PTR,
                        hostbuf=host)
        planes = [buf.get_sub_region(o, count * np.dtype(dt).itemsize)
                  for o, (_, _, dt, count, _) in zip(offsets, layout)]
        views = {name: host[o:o + count * np.dtype(dt).itemsize].view(dt).reshape(shape)
                 for o, (name, _, dt, count, shape) in zip(offsets, layout)}
        return buf, planes, views
