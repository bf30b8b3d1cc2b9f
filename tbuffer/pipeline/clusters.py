"""Stage 2a host side: clusters and their culling (cl/clusters.cl).

Clusters are the work-items of the triangle stage: CLUSTER consecutive triangles. Built
once per geometry:
- their static bounds in their rest frame (a sphere round the vertices, a cone round the
  normals): per view a kernel flags the clusters that are back-facing or off screen, and
  the triangle stage skips them whole;
- their own vertices (cluster_vertices): each cluster's triangles index a list of the
  vertices they use, stored together, so that the triangle stage transforms a visible
  cluster's vertices in its own memory and reads nothing of the others.
"""
from __future__ import annotations

import numpy as np

from ..geometry import SceneGeometry
from .constants import CLUSTER, LANES
from .frame_setup import pipeline_kernel
from .triangles import round_up

NO_CONE = -2.0             # cone.w of a cluster without the back-facing test


def clustered(a: np.ndarray) -> np.ndarray:
    """(T, ...) per-triangle values -> (K, CLUSTER, ...), the last cluster padded with
    copies of the last triangle's."""
    K = -(-len(a) // CLUSTER)
    pad = K * CLUSTER - len(a)
    a = np.concatenate([a, np.repeat(a[-1:], pad, axis=0)]) if pad else a
    return a.reshape(K, CLUSTER, *a.shape[1:])


def cluster_bounds(geometry: SceneGeometry, cull_back: np.ndarray):
    """Per cluster of CLUSTER triangles (the last one padded): sphere (K, 4) float32
    (centre in the rest frame, radius), cone (K, 4) float32 (unit axis, cos of its
    half-angle, or NO_CONE), frame (K,) int32: -1 for a cluster spanning two frames (never
    culled). cull_back: (T,) bool, triangles on closed opaque surfaces."""
    K = -(-geometry.triangle_count // CLUSTER)
    tri = np.stack([geometry.v0, geometry.v1, geometry.v2], axis=1).astype(np.float64)
    points = clustered(tri).reshape(K, CLUSTER * 3, 3)
    lo, hi = points.min(axis=1), points.max(axis=1)
    centre = (lo + hi) / 2
    radius = np.linalg.norm(points - centre[:, None], axis=2).max(axis=1)
    radius = radius * (1 + 1e-5) + 1e-6 * np.abs(centre).max(axis=1)

    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    n = clustered(n)
    axis = n.sum(axis=1)
    length = np.linalg.norm(axis, axis=1, keepdims=True)
    axis = np.divide(axis, length, out=np.zeros_like(axis), where=length > 1e-9)
    cos_alpha = np.einsum("kij,kj->ki", n, axis).min(axis=1) - 1e-5
    testable = clustered(cull_back).all(axis=1) & (cos_alpha > 0.0)

    frames = clustered(geometry.frame_index)
    one_frame = (frames == frames[:, :1]).all(axis=1)
    sphere = np.zeros((K, 4), np.float32)
    sphere[:, :3], sphere[:, 3] = centre, radius
    cone = np.zeros((K, 4), np.float32)
    cone[:, :3], cone[:, 3] = axis, np.where(testable, cos_alpha, NO_CONE)
    return sphere, cone, np.where(one_frame, frames[:, 0], -1).astype(np.int32)


def cluster_vertices(geometry: SceneGeometry, flags: np.ndarray):
    """Per cluster of CLUSTER triangles (the last one padded with copies of the last
    triangle), the vertices its triangles use, in the order of the mesh's numbering:
    lists (K, 4) int32 (first, n, flags, 0): cluster k's are points[first:first + n]
    (n <= 3 CLUSTER), each list starting a block of LANES entries and padded to whole
    blocks, which the triangle stage loads as aligned vectors; flags: its triangles' flags
    (`flags`, (T,) uint8) where they are all alike, else -1;
    points (N, 4) float32, xyz: the vertex in its rest frame, w: its frame index (int bits);
    the padding is zeros (frame 0);
    faces (K * CLUSTER,) uint32, a triangle's three indices into its cluster's vertices,
    8 bits each (bits 0-7: vertex 0, 8-15: vertex 1, 16-23: vertex 2). Shared vertices on
    a cluster's border are stored once per cluster that uses them (about 1.4x the mesh's
    vertices for sphere patches)."""
    V = len(geometry.vertices)
    faces = clustered(geometry.faces.astype(np.int64)).reshape(-1, 3)
    K = len(faces) // CLUSTER
    cluster = np.arange(K * CLUSTER, dtype=np.int64) // CLUSTER
    used, local = np.unique(cluster[:, None] * V + faces, return_inverse=True)
    used_first = np.searchsorted(used // V, np.arange(K + 1))
    local = local.reshape(-1, 3) - used_first[cluster][:, None]
    blocks = -(-np.diff(used_first) // LANES)
    first = np.concatenate([[0], np.cumsum(blocks) * LANES]).astype(np.int32)
    at = np.arange(len(used)) - used_first[used // V] + first[used // V]
    vertex = used % V
    points = np.zeros((max(first[-1], 1), 4), np.float32)
    points[at, :3] = geometry.vertices[vertex]
    points[at, 3] = geometry.vertex_frame[vertex].view(np.float32)
    packed = (local[:, 0] | local[:, 1] << 8 | local[:, 2] << 16).astype(np.uint32)
    per_cluster = clustered(flags)
    alike = (per_cluster == per_cluster[:, :1]).all(axis=1)
    lists = np.stack([first[:-1], np.diff(used_first), np.where(alike, per_cluster[:, 0].astype(np.int32), -1),
                      np.zeros(K)], axis=1).astype(np.int32)
    return lists, points, packed


class ClusterStage:
    def __init__(self, programs, tile_height: int):
        self.kernel = pipeline_kernel(programs, "cull_clusters", tile_height)

    def upload(self, queue, buffers, geometry: SceneGeometry, flags: np.ndarray,
               cull_back: np.ndarray) -> dict:
        """The static cluster bounds and the clusters' vertices on the device (once per
        geometry). flags: (T,) the triangles' flags; cull_back: (T,) bool, closed opaque."""
        sphere, cone, frame = cluster_bounds(geometry, cull_back)
        pad = -len(frame) % LANES          # the kernel reads LANES clusters at a time
        sphere, cone = (np.pad(a, ((0, pad), (0, 0))) for a in (sphere, cone))
        frame = np.pad(frame, (0, pad), constant_values=-1)
        lists, points, faces = cluster_vertices(geometry, flags)
        return {"cluster_lists": buffers.upload(queue, "cluster_lists", lists),
                "cluster_points": buffers.upload(queue, "cluster_points", points),
                "cluster_faces": buffers.upload(queue, "cluster_faces", faces),
                "cluster_sphere": buffers.upload(queue, "cluster_sphere", sphere),
                "cluster_cone": buffers.upload(queue, "cluster_cone", cone),
                "cluster_frame": buffers.upload(queue, "cluster_frame", frame),
                "clusters": len(frame) - pad}

    def run(self, queue, buffers, geometry_buffers, view_buf, frames_buf, cull_back: bool):
        """Returns the per-cluster visibility flags (uchar per cluster) for one view;
        cull_back: drop back-facing clusters (camera views only)."""
        g = geometry_buffers
        k = g["clusters"]
        visible = buffers.get("cluster_visible", k)
        self.kernel(queue, (round_up(-(-k // LANES), 16),), (16,), g["cluster_sphere"], g["cluster_cone"],
                    g["cluster_frame"], view_buf, frames_buf, visible, np.int32(k),
                    np.int32(cull_back))
        return visible
