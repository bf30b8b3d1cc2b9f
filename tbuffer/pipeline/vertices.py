"""Stage 2a host side: per-vertex setup (cl/vertices.cl), once per shared vertex."""
from __future__ import annotations

import numpy as np

from .frame_setup import pipeline_kernel
from .triangles import LOCAL_SIZE, round_up


class VertexStage:
    """Fills `screen` (float4 per vertex: where the camera sees it, projected on the image
    plane; cl/vertices.cl)."""

    def __init__(self, programs, tile_height: int):
        self.kernel = pipeline_kernel(programs, "setup_vertices", tile_height)

    def run(self, queue, buffers, geometry_buffers, view_buf, frames_buf, vertices: int):
        screen = buffers.get("vertex_screen", vertices * 16)
        g = geometry_buffers
        self.kernel(queue, (round_up(vertices, LOCAL_SIZE),), (LOCAL_SIZE,), g["vertices"],
                    g["vertex_frame"], view_buf, frames_buf, screen, np.int32(vertices))
        return screen
