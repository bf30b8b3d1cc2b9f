"""Stage 2 host side: per-triangle setup (cl/triangles.cl)."""
from __future__ import annotations

import numpy as np

from .frame_setup import pipeline_kernel
from .layouts import TRI_SETUP

LOCAL_SIZE = 64       # triangles per work-group (a cluster)
LANES = 16            # triangles per work-item (float16 lanes, cl/triangles.cl)


def round_up(n: int, m: int) -> int:
    return max((n + m - 1) // m * m, m)


class TriangleStage:
    """Fills `binned` (uchar per triangle of a visible cluster: TB_BINNED, TB_DROPPED or
    TB_ONE_PIXEL of cl/tb_types.h) and for the binned ones `setup` (TriSetup) and
    `tile_box` (int4); for a triangle with one pixel centre in its box, tile_box holds that
    pixel and its key, which binning's count_tiles stores in the Time-Buffer."""

    def __init__(self, programs, tile_height: int):
        self.kernel = pipeline_kernel(programs, "setup_triangles", tile_height)

    def run(self, queue, buffers, geometry_buffers, screen, cluster_visible,
            view_buf, frames_buf, triangles: int, cull_back: bool):
        """screen: the vertex stage's buffer (tbuffer/pipeline/vertices.py);
        cluster_visible: the cluster stage's flags, one per work-group (clusters.py)."""
        setup = buffers.get("setup", triangles * TRI_SETUP.itemsize)
        tile_box = buffers.get("tile_box", triangles * 16)
        binned = buffers.get("binned", triangles)
        g = geometry_buffers
        self.kernel(queue, (round_up(triangles, LOCAL_SIZE) // LANES,), (LOCAL_SIZE // LANES,),
                    g["faces"], g["vertices"], screen, g["frame_index"], g["flags"],
                    cluster_visible, g["cluster_frame"], view_buf, frames_buf, setup, tile_box, binned,
                    np.int32(cull_back))
        return setup, tile_box, binned
