"""Stage 2 host side: per-triangle setup (cl/triangles.cl)."""
from __future__ import annotations

import numpy as np

from .frame_setup import pipeline_kernel
from .layouts import TRI_SETUP

LOCAL_SIZE = 64


def round_up(n: int, m: int) -> int:
    return max((n + m - 1) // m * m, m)


class TriangleStage:
    """Fills `setup` (TriSetup per binned triangle), `tile_box` (int4 per triangle)
    and, for triangles with one pixel centre in their box, `point_key` (ulong, 0: none) and
    `point_pixel` (int)."""

    def __init__(self, programs, tile_height: int):
        self.kernel = pipeline_kernel(programs, "setup_triangles", tile_height)

    def run(self, queue, buffers, geometry_buffers, screen, cluster_visible,
            view_buf, frames_buf, triangles: int, cull_back: bool):
        """screen: the vertex stage's buffer (tbuffer/pipeline/vertices.py);
        cluster_visible: the cluster stage's flags, one per work-group (clusters.py)."""
        setup = buffers.get("setup", triangles * TRI_SETUP.itemsize)
        tile_box = buffers.get("tile_box", triangles * 16)
        point_key = buffers.get("point_key", triangles * 8)
        point_pixel = buffers.get("point_pixel", triangles * 4)
        g = geometry_buffers
        self.kernel(queue, (round_up(triangles, LOCAL_SIZE),), (LOCAL_SIZE,),
                    g["faces"], g["vertices"], screen, g["frame_index"], g["flags"],
                    cluster_visible, view_buf, frames_buf, setup, tile_box, point_key, point_pixel,
                    np.int32(cull_back))
        return setup, tile_box, point_key, point_pixel
