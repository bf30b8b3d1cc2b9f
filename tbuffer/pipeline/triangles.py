"""Stage 2b host side: the triangle stage, per visible cluster its vertex transform and its
triangles' setup (cl/triangles.cl)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .constants import CLUSTER
from .frame_setup import pipeline_kernel
from .layouts import TRI_SETUP

CLUSTERS_PER_GROUP = 16  # work-group of setup_triangles (a cluster per work-item)
LIST_GROUPS = 64      # work-groups (of one work-item) of the kernels that loop over the
                      # candidates, whose number stays on the device


def round_up(n: int, m: int) -> int:
    return max((n + m - 1) // m * m, m)


def list_grid(triangles: int):
    """(global, local) sizes of a kernel looping over the clusters' candidates, LANES at a
    time (each work-item a contiguous share of the clusters)."""
    groups = min(LIST_GROUPS, -(-triangles // CLUSTER))
    return (max(groups, 1),), (1,)


@dataclass
class Candidates:
    """What the triangle stage leaves on the device for binning: the candidates (int:
    triangle index; cluster c's in slots c CLUSTER .. c CLUSTER + n_c - 1) and their
    numbers n_c (`cluster_counts`, int per cluster, plus TB_CLUSTER_BINNED of
    cl/tb_types.h where some are binned), and per slot its state `binned` (TB_BINNED,
    TB_DROPPED, TB_ONE_PIXEL or TB_FEW_PIXELS: the last two are in the Time-Buffer
    already), and for binned ones `tile_box` (int4: its tile box) and `tile_masks` (ulong:
    count_tiles writes its tile mask there); `setup` (TriSetup) per triangle, of the
    binned ones."""
    triangles: object
    cluster_counts: object
    binned: object
    tile_box: object
    tile_masks: object
    setup: object


class TriangleStage:
    """setup_triangles (cl/triangles.cl): per visible cluster, its vertices are transformed
    and its triangles whose conservative box holds a pixel centre go to its slots of the
    pass's candidate list and are set up."""

    def __init__(self, programs, tile_height: int):
        self.kernel = pipeline_kernel(programs, "setup_triangles", tile_height)

    def run(self, queue, buffers, geometry_buffers, cluster_visible, view_buf, frames_buf,
            triangles: int, cull_back: bool, tbuf) -> Candidates:
        """cluster_visible: the cluster stage's flags (clusters.py); tbuf: the Time-Buffer,
        cleared, which the one- and few-pixel triangles' keys go into."""
        g = geometry_buffers
        clusters = -(-triangles // CLUSTER)
        out = Candidates(buffers.get("candidates", triangles * 4),
                         buffers.get("cluster_candidates", clusters * 4),
                         buffers.get("binned", clusters * CLUSTER),  # (whole blocks stored)
                         buffers.get("tile_box", triangles * 16),
                         buffers.get("tile_masks", triangles * 8),
                         buffers.get("setup", triangles * TRI_SETUP.itemsize))
        self.kernel(queue, (round_up(clusters, CLUSTERS_PER_GROUP),), (CLUSTERS_PER_GROUP,),
                    g["cluster_lists"], g["cluster_points"], g["cluster_faces"],
                    g["frame_index"], g["flags"],
                    cluster_visible, g["cluster_frame"], view_buf, frames_buf, out.triangles,
                    out.cluster_counts, out.setup, out.tile_box, out.tile_masks, out.binned,
                    tbuf, np.int32(cull_back))
        return out
