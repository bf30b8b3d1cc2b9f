"""Stage 2 host side: per-triangle setup (cl/triangles.cl)."""
from __future__ import annotations

from .frame_setup import TILE_W

LOCAL_SIZE = 64


def round_up(n: int, m: int) -> int:
    return max((n + m - 1) // m * m, m)


class TriangleStage:
    """Fills `setup` (TriSetup per triangle, 80 B) and `tile_box` (int4 per triangle)."""

    SETUP_BYTES = 80

    def __init__(self, programs, tile_height: int):
        self.kernel = programs.kernel("triangles.cl", "setup_triangles", TILE_W=TILE_W,
                                      TILE_H=tile_height)

    def run(self, queue, buffers, geometry_buffers, w_object, d_camera, cluster_visible,
            view_buf, frames_buf, triangles: int):
        """w_object, d_camera: the vertex stage's buffers (tbuffer/pipeline/vertices.py);
        cluster_visible: the cluster stage's flags, one per work-group (clusters.py)."""
        setup = buffers.get("setup", triangles * self.SETUP_BYTES)
        tile_box = buffers.get("tile_box", triangles * 16)
        g = geometry_buffers
        self.kernel(queue, (round_up(triangles, LOCAL_SIZE),), (LOCAL_SIZE,),
                    g["faces"], w_object, d_camera, g["frame_index"], g["flags"],
                    cluster_visible, view_buf,
                    frames_buf, setup, tile_box)
        return setup, tile_box
