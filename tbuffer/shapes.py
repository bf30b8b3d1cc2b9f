"""Triangle meshes of the scene shapes, in the coordinates of the object's rest frame.

Each builder returns a Mesh: vertices (N, 3) float64, faces (M, 3) int64 and the number of
polygons (quads count once) the paper's tables would report. Shapes with an exact surface
normal (sphere, cylinder, teapot patches) and mesh files with their own normals also give
corner normals, used by `normals = "smooth"`; the others get area-weighted ones
(Mesh.smooth_normals). Every builder gives texture coordinates (u, v) at the face corners
(v = 0 at the image's bottom row, as OBJ's vt; the mappings are in docs/scenes.md).
"""
from __future__ import annotations

import inspect
import json
from dataclasses import dataclass
from functools import lru_cache
from importlib import resources
from pathlib import Path

import numpy as np

from .errors import SceneError


@dataclass
class Mesh:
    vertices: np.ndarray   # (N, 3) float64
    faces: np.ndarray      # (M, 3) int64
    polygons: int          # paper-style polygon count (a quad is one polygon)
    closed: bool = False   # closed surfaces wound outward: back faces are never visible
    # (M, 3, 3) float64 unit normal at each corner of each face (the exact surface normal or
    # the file's), or None: area-weighted vertex normals (smooth_normals)
    corner_normals: np.ndarray | None = None
    # (M, 3, 2) float64 texture coordinates (u, v) at the face corners, or None (none known)
    corner_uv: np.ndarray | None = None
    # (M,) bool: the faces whose corner_uv came from the file (the others hold zeros: a mesh
    # file's parts without texture coordinates), or None: all of them (or corner_uv is None)
    uv_known: np.ndarray | None = None
    # a glTF file's materials: (base colour factor (3,) float64 linear, base colour texture
    # (H, W, 3) float32 linear or None) each, and the material of each face (M,) int64
    materials: list | None = None
    face_material: np.ndarray | None = None

    @staticmethod
    def concatenate(meshes: list["Mesh"]) -> "Mesh":
        offsets = np.cumsum([0] + [len(m.vertices) for m in meshes[:-1]])
        normals = None
        if any(m.corner_normals is not None for m in meshes):
            normals = np.concatenate([m.smooth_normals() for m in meshes])
        uv = None
        if all(m.corner_uv is not None for m in meshes):
            uv = np.concatenate([m.corner_uv for m in meshes])
        return Mesh(np.concatenate([m.vertices for m in meshes]),
                    np.concatenate([m.faces + o for m, o in zip(meshes, offsets)]),
                    sum(m.polygons for m in meshes), all(m.closed for m in meshes), normals, uv)

    def smooth_normals(self) -> np.ndarray:
        """(M, 3, 3) float64 unit normals at the face corners: corner_normals, else the
        area-weighted normals of the vertices, coincident vertices merged (an STL's
        triangles then share their normals too)."""
        if self.corner_normals is not None:
            return self.corner_normals
        return area_weighted_normals(self.vertices, self.faces)


def unit_rows(v: np.ndarray) -> np.ndarray:
    """Rows of v (..., 3) scaled to unit length (zero rows stay zero)."""
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.where(n > 0.0, n, 1.0)


def area_weighted_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(M, 3, 3) corner normals: at each vertex (coincident ones merged) the sum of its faces'
    unnormalised cross products (twice their areas times their normals), normalised."""
    _, merged = np.unique(vertices, axis=0, return_inverse=True)
    merged = merged.reshape(-1)
    tri = vertices[faces]
    face_n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    at_vertex = np.zeros((merged.max(initial=-1) + 1, 3))
    for k in range(3):
        np.add.at(at_vertex, merged[faces[:, k]], face_n)
    return unit_rows(at_vertex[merged[faces]])


def _unwrap_seam(u: np.ndarray) -> np.ndarray:
    """Corner u (M, 3) of an angle mapped to [0, 1): a face straddling the seam (its corners
    more than half a turn apart) gets 1 added to its small ones, so that it interpolates
    across the seam (wrap mode repeat samples u and u - 1 alike)."""
    straddles = (u.max(axis=1) - u.min(axis=1)) > 0.5
    return np.where(straddles[:, None] & (u < 0.5), u + 1.0, u)


def _angle_uv(x: np.ndarray, z: np.ndarray, on_axis: np.ndarray) -> np.ndarray:
    """u = 0.5 + atan2(x, z) / 2 pi at face corners (M, 3), seam unwrapped; corners on the
    axis (on_axis (M, 3) bool, where the angle is undefined) take the mean of the others."""
    u = _unwrap_seam(0.5 + np.arctan2(x, z) / (2.0 * np.pi))
    others = np.where(on_axis, 0.0, u).sum(axis=1) / np.maximum((~on_axis).sum(axis=1), 1)
    return np.where(on_axis, others[:, None], u)


def _face_uv(p: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """Planar (u, v) of corners p (M, 3, 3) (in units of the face's size, centred) on faces
    with axis-aligned outward normals (M, 3): v up (+y) on the sides, towards -z on a face
    looking up, +z on one looking down; u = v x n, so the image reads upright from outside."""
    up = np.where(np.abs(normal[:, 1:2]) > 0.5, np.array([[0.0, 0.0, -1.0]]) * normal[:, 1:2],
                  np.array([[0.0, 1.0, 0.0]]))
    right = np.cross(up, normal)
    return np.stack([np.einsum("mkj,mj->mk", p, right) + 0.5,
                     np.einsum("mkj,mj->mk", p, up) + 0.5], axis=-1)


def _quads_to_triangles(quads: np.ndarray) -> np.ndarray:
    """(Q, 4) vertex indices, counter-clockwise -> (2Q, 3) triangles."""
    return np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])


def _grid_quads(nu: int, nv: int, offset: int = 0) -> np.ndarray:
    """Quads of a (nu+1) x (nv+1) vertex grid stored row-major."""
    i, j = np.meshgrid(np.arange(nu), np.arange(nv), indexing="ij")
    a = (i * (nv + 1) + j).ravel() + offset
    return np.stack([a, a + nv + 1, a + nv + 2, a + 1], axis=1)


# trimesh's icosahedron (trimesh.creation.icosahedron), written out with the subdivision
# below so that sphere scenes start without importing trimesh (~0.5 s). The triangles come
# out identical to trimesh.creation.icosphere's, in the same order, bit for bit (only the
# numbering of the shared vertices may differ); tests/test_checks.py holds them equal.
_ICO_A, _ICO_B = 0.5257311121191336, 0.85065080835204
_ICOSAHEDRON_VERTICES = np.array([
    [-_ICO_A, _ICO_B, 0.0], [_ICO_A, _ICO_B, 0.0], [-_ICO_A, -_ICO_B, 0.0], [_ICO_A, -_ICO_B, 0.0],
    [0.0, -_ICO_A, _ICO_B], [0.0, _ICO_A, _ICO_B], [0.0, -_ICO_A, -_ICO_B], [0.0, _ICO_A, -_ICO_B],
    [_ICO_B, 0.0, -_ICO_A], [_ICO_B, 0.0, _ICO_A], [-_ICO_B, 0.0, -_ICO_A], [-_ICO_B, 0.0, _ICO_A]])
_ICOSAHEDRON_FACES = np.array([
    [0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4],
    [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9],
    [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]], dtype=np.int64)


def _subdivide(vertices: np.ndarray, faces: np.ndarray):
    """Each triangle into four (trimesh.remesh.subdivide's order): one midpoint per edge."""
    edges = np.sort(faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    unique, inverse = np.unique(edges, axis=0, return_inverse=True)
    mid = vertices[unique].mean(axis=1)
    m = inverse.reshape(-1, 3) + len(vertices)
    f = np.column_stack([faces[:, 0], m[:, 0], m[:, 2], m[:, 0], faces[:, 1], m[:, 1],
                         m[:, 2], m[:, 1], faces[:, 2], m[:, 0], m[:, 1], m[:, 2]]).reshape(-1, 3)
    return np.vstack((vertices, mid)), f


def _to_radius(vertices: np.ndarray, radius: float) -> np.ndarray:
    scalar = np.sqrt(np.dot(vertices ** 2, [1, 1, 1]))
    unit = vertices / scalar.reshape((-1, 1))
    vertices += unit * (radius - scalar).reshape((-1, 1))
    return vertices


def sphere(center=(0, 0, 0), radius=1.0, subdivisions=3) -> Mesh:
    """An icosphere: the icosahedron subdivided `subdivisions` times, 20 * 4^n triangles."""
    radius, n = float(radius), int(subdivisions)
    v, f = _ICOSAHEDRON_VERTICES.copy(), _ICOSAHEDRON_FACES.copy()
    for _ in range(n):
        v, f = _subdivide(v, f)
        v = _to_radius(v, radius)
    if n <= 0:
        v = _to_radius(v, radius)
    n = unit_rows(v)[f]
    # equirectangular: u = 0.5 + atan2(x, z) / 2 pi (0.5 facing +z, growing towards +x),
    # v = 0.5 + asin(y) / pi (1 at the north pole, +y)
    uv = np.stack([_angle_uv(n[..., 0], n[..., 2], np.hypot(n[..., 0], n[..., 2]) < 1e-9),
                   0.5 + np.arcsin(np.clip(n[..., 1], -1.0, 1.0)) / np.pi], axis=-1)
    return Mesh(v + center, f, len(f), closed=True, corner_normals=n, corner_uv=uv)


def box_size(size) -> np.ndarray:
    """A scalar or (3,) size -> (3,) float64."""
    return np.broadcast_to(np.asarray(size, dtype=np.float64), (3,)).copy()


# trimesh.creation.box's corners and outward-wound triangles, written out so that scenes of
# boxes (bars) start without importing trimesh (~0.5 s); tests/test_scene.py keeps them equal.
_BOX_CORNERS = np.array([[i, j, k] for i in (-0.5, 0.5) for j in (-0.5, 0.5) for k in (-0.5, 0.5)])
_BOX_FACES = np.array([[1, 3, 0], [4, 1, 0], [0, 3, 2], [2, 4, 0], [1, 7, 3], [5, 1, 4],
                       [5, 7, 1], [3, 7, 2], [6, 4, 2], [2, 7, 6], [6, 5, 4], [7, 5, 6]],
                      dtype=np.int64)


def box(center=(0, 0, 0), size=(1.0, 1.0, 1.0)) -> Mesh:
    size = box_size(size)
    tri = _BOX_CORNERS[_BOX_FACES]
    normal = np.round(unit_rows(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])))
    return Mesh(_BOX_CORNERS * size + center, _BOX_FACES.copy(), 6, closed=True,
                corner_uv=_face_uv(tri, normal))


# trimesh merges vertices on an integer grid of its tolerance (1e-8): coordinates past this
# overflow it (numpy's "invalid value encountered in cast"); _trimesh_cylinder does the same
MERGE_LIMIT = 1e10


def _trimesh_cylinder(radius: float, sides: int, segment) -> tuple[np.ndarray, np.ndarray]:
    """trimesh.creation.cylinder(radius, sections=sides, segment=segment)'s vertices and
    faces, bit for bit (its steps, in its order: align_vectors, revolve, transform_points,
    merge_vertices; tests/test_checks.py compares the two), without importing trimesh: its
    import costs a process ~1 CPU-second, and the lattice's 3 count^2 rods took ~0.7 ms
    each through it (0.45 here)."""
    segment = np.asarray(segment, np.float64)
    vector = segment[1] - segment[0]
    height = np.linalg.norm(vector)
    midpoint = segment[0] + (vector * 0.5)
    # align_vectors([0, 0, 1], vector): rotation between the two SVD frames
    au = np.linalg.svd(np.array([0.0, 0.0, 1.0]).reshape((-1, 1)))[0]
    bu = np.linalg.svd(vector.reshape((-1, 1)))[0]
    if np.linalg.det(au) < 0:
        au[:, -1] *= -1.0
    if np.linalg.det(bu) < 0:
        bu[:, -1] *= -1.0
    rotation = np.eye(4)
    rotation[:3, :3] = bu.dot(au.T)
    translation = np.eye(4)
    translation[:3, 3] = midpoint
    transform = np.dot(translation, rotation)
    # revolve the profile (0, -h/2) (r, -h/2) (r, h/2) (0, h/2) about z
    half = abs(float(height)) / 2.0
    profile = np.array([[0, -half], [radius, -half], [radius, half], [0, half]], np.float64)
    theta = np.linspace(0, np.pi * 2.0, sides + 1)
    ring = np.column_stack((np.cos(theta), np.sin(theta)))
    per = len(profile)
    vertices = np.column_stack((np.tile(ring, (1, per)).reshape((-1, 2))
                                * np.tile(profile[:, 0], len(ring)).reshape((-1, 1)),
                                np.tile(profile[:, 1], len(ring))))[:-per]
    single = np.tile(np.array([0, per, 1, 1, per, per + 1]), per - 1).reshape((-1, 3))
    single += np.tile(np.arange(per - 1), (2, 1)).T.reshape((-1, 1))
    tri = vertices[single]
    edges = tri[:, 1:, :] - tri[:, :2, :]
    area = np.sqrt((np.cross(edges[:, 0], edges[:, 1]) ** 2).sum(axis=1)) / 2.0
    single = single[area > 1e-8]
    offset = np.tile(np.arange(sides) * per, (len(single), 1)).T.reshape((-1, 1))
    faces = (np.tile(single.ravel(), sides).reshape((-1, 3)) + offset) % len(vertices)
    if np.abs(transform - np.eye(4)).max() >= 1e-8:
        vertices = np.dot(transform, np.column_stack((vertices, np.ones(len(vertices)))).T).T[:, :3]
        if np.linalg.det(transform[:3, :3]) < 0.0:
            faces = np.ascontiguousarray(np.fliplr(faces))
    else:
        vertices = np.ascontiguousarray(vertices.copy())
    # merge vertices equal on trimesh's 1e-8 grid, in order of first use
    referenced = np.zeros(len(vertices), bool)
    referenced[faces] = True
    grid = (vertices * (10 ** 8)).round().astype(np.int64)[referenced]
    _, first, group = np.unique(grid, axis=0, return_index=True, return_inverse=True)
    order = first.argsort()
    inverse = np.zeros(len(vertices), np.int64)
    inverse[referenced] = order.argsort()[np.ravel(group)]
    keep = np.nonzero(referenced)[0][first[order]]
    return vertices[keep], inverse[faces]


def cylinder(center=(0, 0, 0), radius=0.5, height=1.0, axis=(0, 1, 0), sides=16) -> Mesh:
    axis = np.asarray(axis, dtype=np.float64)
    n = np.linalg.norm(axis)
    if n == 0:
        raise SceneError("cylinder axis must not be zero")
    half = axis / n * height / 2
    center = np.asarray(center, dtype=np.float64)
    try:     # (past MERGE_LIMIT the vertex merge's grid overflows)
        with np.errstate(all="raise"):
            v, f = _trimesh_cylinder(float(radius), int(sides), [center - half, center + half])
    except FloatingPointError:
        raise SceneError(f"a cylinder of radius {radius:g} and height {height:g} at "
                         f"{center.tolist()} is too large to build (coordinates up to about "
                         "1e10 units)") from None
    # exact normals: radial on the side, the axis on the caps (whose faces are normal to it)
    a = axis / n
    tri = v[f]
    face_n = unit_rows(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]))
    cap = np.abs(face_n @ a) > 0.999
    rel = tri - center
    radial = unit_rows(rel - (rel @ a)[..., None] * a)
    normals = np.where(cap[:, None, None], face_n[:, None, :], radial)
    # texture: the side wraps once around the axis (u as a sphere's about its axis, with e1
    # in place of +z and e2 = axis x e1 of +x; v = 0 at the base), the caps planar
    helper = np.array([0.0, 0.0, 1.0]) if abs(a[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    e1 = unit_rows(helper - (helper @ a) * a)
    e2 = np.cross(a, e1)
    x1, x2, along = rel @ e2, rel @ e1, rel @ a
    side = np.stack([_angle_uv(x1, x2, np.hypot(x1, x2) < 1e-9 * max(radius, 1e-300)),
                     along / float(height) + 0.5], axis=-1)
    facing = (face_n @ a)[:, None]                 # +1 top cap, -1 bottom cap
    caps = np.stack([x1 / (2.0 * radius) + 0.5, -facing * x2 / (2.0 * radius) + 0.5], axis=-1)
    uv = np.where(cap[:, None, None], caps, side)
    return Mesh(v, f, int(sides) + 2, closed=True, corner_normals=normals, corner_uv=uv)


def plane(center=(0, 0, 0), normal=(0, 1, 0), size=(10.0, 10.0, 10.0), divisions=1) -> Mesh:
    """A square grid of divisions^2 quads, size[0] x size[1], facing `normal`."""
    normal = np.asarray(normal, dtype=np.float64)
    if np.linalg.norm(normal) == 0:
        raise SceneError("plane normal must not be zero")
    normal = normal / np.linalg.norm(normal)
    size = np.broadcast_to(np.asarray(size, dtype=np.float64), (3,)) if np.ndim(size) == 0 else np.asarray(size)
    helper = np.array([1.0, 0, 0]) if abs(normal[0]) < 0.9 else np.array([0, 0, 1.0])
    u = np.cross(normal, helper)
    u /= np.linalg.norm(u)
    v = np.cross(u, normal)
    n = int(divisions)
    s = np.linspace(-0.5, 0.5, n + 1)
    a, b = np.meshgrid(s * size[0], s * size[1], indexing="ij")
    verts = np.asarray(center) + a.reshape(-1, 1) * u + b.reshape(-1, 1) * v
    faces = _quads_to_triangles(_grid_quads(n, n))
    # texture: u along v (size[1]), v along u (size[0]): v x u = normal, so the image reads
    # upright from the side the normal points to (normal +z: u along +x, v along +y)
    sa, sb = np.meshgrid(s + 0.5, s + 0.5, indexing="ij")
    uv = np.stack([sb.ravel(), sa.ravel()], axis=1)[faces]
    return Mesh(verts, faces, n * n, corner_uv=uv)


@lru_cache(maxsize=1)
def _teapot_data():
    data = json.loads(resources.files("tbuffer.data").joinpath("newell_teapot.json").read_text())
    # Data is z-up; our scenes are y-up: (x, y, z) -> (x, z, -y).
    v = np.asarray(data["vertices"], dtype=np.float64)
    v = np.stack([v[:, 0], v[:, 2], -v[:, 1]], axis=1)
    return v, np.asarray(data["patches"], dtype=np.int64)


def teapot(center=(0, 0, 0), scale=1.0, tessellation=17) -> Mesh:
    """Newell's 32 bicubic Bezier patches, each tessellated into n x n quads.

    The default n = 17 gives 32 * 289 = 9,248 quads, close to the paper's 9,121 polygons.
    The model is centred on its bounding box, y up, spout towards +x.
    """
    control, patches = _teapot_data()
    n = int(tessellation)
    t = np.linspace(0.0, 1.0, n + 1)
    bern = np.stack([(1 - t) ** 3, 3 * t * (1 - t) ** 2, 3 * t ** 2 * (1 - t), t ** 3], axis=1)
    dbern = np.stack([-3 * (1 - t) ** 2, 3 * (1 - t) ** 2 - 6 * t * (1 - t),
                      6 * t * (1 - t) - 3 * t ** 2, 3 * t ** 2], axis=1)
    cp = control[patches].reshape(len(patches), 4, 4, 3)
    pts = np.einsum("ui,vj,pijk->puvk", bern, bern, cp).reshape(-1, 3)
    # The patches' analytic normals dP/du x dP/dv (the quads run +u then +v, so this is
    # their winding's side). Where a patch is degenerate (the lid's and the bottom's
    # centres), the cross product vanishes: those vertices take area-weighted normals.
    du = np.einsum("ui,vj,pijk->puvk", dbern, bern, cp).reshape(-1, 3)
    dv = np.einsum("ui,vj,pijk->puvk", bern, dbern, cp).reshape(-1, 3)
    normal = np.cross(du, dv)
    quads = np.concatenate([_grid_quads(n, n, p * (n + 1) ** 2) for p in range(len(patches))])
    faces = _quads_to_triangles(quads)
    length = np.linalg.norm(normal, axis=1)
    degenerate = length <= 1e-6 * max(float(length.max()), 1e-300)
    corner = unit_rows(normal)[faces]
    bad = degenerate[faces]
    corner[bad] = area_weighted_normals(pts, faces)[bad]
    # texture: each patch holds the whole image in its own (u, v) parameters
    pu, pv = np.meshgrid(t, t, indexing="ij")
    uv = np.tile(np.stack([pu.ravel(), pv.ravel()], axis=1), (len(patches), 1))[faces]
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    pts = (pts - (lo + hi) / 2) * scale + center
    return Mesh(pts, faces, len(quads), corner_normals=corner, corner_uv=uv)


def bars(center=(0, 0, 0), rows=7, columns=16, spacing=1.0, bar_size=(0.3, 3.0, 0.3),
         base=True) -> Mesh:
    """A regular array of rectangular bars standing on a base slab (paper Figures 3-6).

    The default 7 x 16 bars plus the slab are 113 boxes, 678 quads as in the paper.
    """
    bar_size = np.broadcast_to(np.asarray(bar_size, dtype=np.float64), (3,))
    center = np.asarray(center, dtype=np.float64)
    xs = (np.arange(columns) - (columns - 1) / 2) * spacing
    zs = (np.arange(rows) - (rows - 1) / 2) * spacing
    meshes = [box(center + [x, 0.0, z], bar_size) for z in zs for x in xs]
    if base:
        slab = np.array([columns * spacing, 0.2 * bar_size[1] / 3.0, rows * spacing])
        meshes.append(box(center + [0.0, -(bar_size[1] + slab[1]) / 2, 0.0], slab))
    return Mesh.concatenate(meshes)


def lattice(center=(0, 0, 0), count=12, spacing=1.0, node_radius=0.12, rod_radius=0.04) -> Mesh:
    """The REST-frame lattice: spheres at the count^3 grid nodes joined by 3 count^2 rods."""
    center = np.asarray(center, dtype=np.float64)
    k = (np.arange(count) - (count - 1) / 2) * spacing
    nodes = np.stack(np.meshgrid(k, k, k, indexing="ij"), axis=-1).reshape(-1, 3) + center
    ball = sphere((0, 0, 0), node_radius, 1)
    nv = len(ball.vertices)
    balls = Mesh((ball.vertices[None] + nodes[:, None]).reshape(-1, 3),
                 (ball.faces[None] + nv * np.arange(len(nodes))[:, None, None]).reshape(-1, 3),
                 ball.polygons * len(nodes), closed=True,
                 corner_normals=np.tile(ball.corner_normals, (len(nodes), 1, 1)),
                 corner_uv=np.tile(ball.corner_uv, (len(nodes), 1, 1)))
    length = (count - 1) * spacing
    rods = []
    for axis in range(3 if count > 1 else 0):      # one node: a ball and no rods
        a, b = [i for i in range(3) if i != axis]
        for u in k:
            for v in k:
                c = center.copy()
                c[a] += u
                c[b] += v
                direction = np.zeros(3)
                direction[axis] = 1.0
                rods.append(cylinder(c, rod_radius, length, direction, 8))
    return Mesh.concatenate([balls] + rods)


def _file_normals(part) -> np.ndarray | None:
    """The vertex normals a trimesh part read from its file (None when it has none: trimesh
    would compute them, and keeps those it read in its cache until the mesh changes)."""
    cache = getattr(getattr(part, "_cache", None), "cache", {})
    n = cache.get("vertex_normals")
    if n is None or np.shape(n) != np.shape(part.vertices):
        return None
    return np.asarray(n, dtype=np.float64)


MESH_KINDS = {".obj": "OBJ", ".ply": "PLY", ".stl": "STL", ".gltf": "glTF", ".glb": "glTF"}


def _unreadable(path: Path, e: Exception) -> str:
    """Why trimesh could not read `path`, in one line: its own messages range from 'Not a
    ply file!' to 'list index out of range', and some span lines."""
    kind = MESH_KINDS.get(path.suffix.lower())
    detail = " ".join(str(e).split()) or type(e).__name__
    if kind is None:
        return f"unknown mesh format {path.suffix or '(no suffix)'!r} (OBJ, PLY, STL, glTF)"
    return f"not a valid {kind} file (trimesh: {detail})"


def load_mesh_file(path: Path) -> Mesh:
    """OBJ/PLY/STL/glTF through trimesh, the parts of a scene file (each placed by its node
    transform) flattened into one triangle mesh, with the file's vertex normals."""
    import trimesh
    path = Path(path)
    if not path.is_file():
        raise SceneError(f"mesh file not found: {path}")
    try:
        loaded = trimesh.load(str(path), force="scene", process=False)
        parts = [(loaded.graph[node][0], loaded.geometry[loaded.graph[node][1]])
                 for node in loaded.graph.nodes_geometry]
    except Exception as e:  # trimesh raises many types for unreadable files
        raise SceneError(f"cannot read mesh file {path}: {_unreadable(path, e)}") from None
    parts = [(np.asarray(m, np.float64), g) for m, g in parts
             if isinstance(g, trimesh.Trimesh) and len(g.faces)]
    if not parts:
        raise SceneError(f"mesh file {path} contains no triangles")
    gltf = path.suffix.lower() in (".gltf", ".glb")
    if gltf:
        _check_gltf_images(path)
    verts, faces, own_faces, normals, uvs, base = [], [], [], [], [], 0
    materials, face_material, seen = [], [], {}
    for matrix, g in parts:
        v = np.asarray(g.vertices, dtype=np.float64)
        f = np.asarray(g.faces, np.int64)
        linear = matrix[:3, :3]
        verts.append(v @ linear.T + matrix[:3, 3])
        own_faces.append(f)
        faces.append(f + base)
        base += len(v)
        n = _file_normals(g)
        normals.append(None if n is None else
                       unit_rows(n @ np.linalg.inv(linear))[f])   # (M^-T n) per corner
        uv = getattr(g.visual, "uv", None)
        uvs.append(None if uv is None or len(uv) != len(v) else np.asarray(uv, np.float64)[f])
        if gltf:
            material = getattr(g.visual, "material", None)
            if id(material) not in seen:
                seen[id(material)] = len(materials)
                materials.append(_gltf_material(material, path))
            face_material.append(np.full(len(f), seen[id(material)], np.int64))
    v, f = np.concatenate(verts), np.concatenate(faces)
    if not np.all(np.isfinite(v)):
        raise SceneError(f"mesh file {path} has NaN or infinite vertex coordinates")
    corner = None
    if any(n is not None for n in normals):
        # a part without normals: its own faces' (its indices need not start at 0, as when
        # glTF primitives share one POSITION accessor)
        own = [n if n is not None else area_weighted_normals(verts[i], own_faces[i])
               for i, n in enumerate(normals)]
        corner = np.concatenate(own)
        if not np.all(np.isfinite(corner)):
            raise SceneError(f"mesh file {path} has NaN or infinite vertex normals")
    # Closed: once coincident vertices are merged (STL stores each triangle's own), every
    # edge is shared by exactly two faces, consistently wound, enclosing a positive volume
    # (wound outward). The triangles themselves stay as in the file (process=False). Past
    # MERGE_LIMIT trimesh's merge overflows its integer grid: such a mesh counts as open.
    closed = False
    if len(v) and np.abs(v).max() <= MERGE_LIMIT:
        m = trimesh.Trimesh(v, f, process=False)
        m.merge_vertices()
        closed = bool(m.is_watertight and m.is_winding_consistent and m.volume > 0)
    # parts without texture coordinates get zeros (marked in uv_known): only a textured
    # triangle needs them (build_geometry checks)
    uv = uv_known = None
    if any(u is not None for u in uvs):
        uv = np.concatenate([u if u is not None else np.zeros((len(f_), 3, 2))
                             for u, f_ in zip(uvs, own_faces)])
        if not all(u is not None for u in uvs):
            uv_known = np.concatenate([np.full(len(f_), u is not None)
                                       for u, f_ in zip(uvs, own_faces)])
    if uv is not None and not np.all(np.isfinite(uv)):
        raise SceneError(f"mesh file {path} has NaN or infinite texture coordinates")
    return Mesh(v, f, len(f), closed=closed, corner_normals=corner, corner_uv=uv,
                uv_known=uv_known, materials=materials or None,
                face_material=np.concatenate(face_material) if gltf else None)


def _gltf_json(path: Path) -> dict | None:
    """The JSON document of a .gltf or .glb file (None if it cannot be read: trimesh has
    read the file by then and says why itself)."""
    import struct
    try:
        data = path.read_bytes()
        if data[:4] == b"glTF":                        # GLB: the first chunk is the JSON
            length, kind = struct.unpack_from("<I4s", data, 12)
            if kind != b"JSON":
                return None
            data = data[20:20 + length]
        doc = json.loads(data.decode("utf-8"))
        return doc if isinstance(doc, dict) else None
    except (OSError, ValueError, struct.error):
        return None


def _check_gltf_images(path: Path) -> None:
    """SceneError naming the file when a material's baseColorTexture image is an external
    file that does not exist (trimesh only logs it, and the mesh would render untextured)."""
    from urllib.parse import unquote
    doc = _gltf_json(path)
    if doc is None:
        return
    try:
        for material in doc.get("materials", []):
            ref = material.get("pbrMetallicRoughness", {}).get("baseColorTexture")
            if ref is None:
                continue
            image = doc["images"][doc["textures"][ref["index"]]["source"]]
            uri = image.get("uri")
            if uri is None or uri.startswith("data:"):
                continue
            file = path.parent / unquote(uri)
            if not file.is_file():
                raise SceneError(f"mesh file {path}: baseColorTexture image file not found: "
                                 f"{file}")
    except (AttributeError, KeyError, IndexError, TypeError):
        return                           # malformed references: trimesh's to judge


def _gltf_material(material, path):
    """(base colour factor (3,) linear, base colour texture (H, W, 3) linear or None) of a
    glTF primitive's material as trimesh reads it (its baseColorFactor to 1/255 a channel;
    the texture sRGB-decoded per the glTF spec); no material: white, no texture."""
    from .textures import texture_from_image
    factor = getattr(material, "baseColorFactor", None)
    if factor is None:
        factor = np.ones(3)
    else:                                # trimesh keeps it as uint8 RGBA
        factor = np.asarray(factor)
        factor = factor[:3] / (255.0 if factor.dtype.kind == "u" else 1.0)
    image = getattr(material, "baseColorTexture", None)
    texture = None if image is None else texture_from_image(image, f"{path} baseColorTexture")
    return factor, texture


BUILDERS = {"sphere": sphere, "box": box, "cylinder": cylinder, "plane": plane,
            "teapot": teapot, "bars": bars, "lattice": lattice}


# The triangles each builder makes, from its parameters alone (tests/test_clear_errors.py
# checks them against the builders): a scene too large for the device is refused before
# any is built (seconds at millions of triangles). Degenerate ones are dropped only later
# (geometry.py): an upper bound of what is drawn, the exact count of what is built.
TRIANGLES = {
    "sphere": lambda subdivisions: 20 * 4 ** subdivisions,
    "box": lambda: 12,
    "cylinder": lambda sides: 4 * sides,
    "plane": lambda divisions: 2 * divisions ** 2,
    "teapot": lambda tessellation: 64 * tessellation ** 2,
    "bars": lambda rows, columns, base: 12 * (rows * columns + bool(base)),
    "lattice": lambda count: 80 * count ** 3 + (96 * count ** 2 if count > 1 else 0),
}


def built_triangles(shape: str, params: dict) -> int:
    """The number of triangles build_mesh(shape, params) makes; 0 for a mesh file (not read
    yet). Parameters not given take the builder's defaults."""
    if shape not in TRIANGLES:
        return 0
    return int(TRIANGLES[shape](*(params.get(n, default)
                                  for n, default in _count_parameters(shape))))


@lru_cache(maxsize=None)
def _count_parameters(shape: str) -> tuple:
    """((name, the builder's default), ...) of TRIANGLES[shape]'s parameters."""
    defaults = inspect.signature(BUILDERS[shape]).parameters
    return tuple((n, defaults[n].default) for n in inspect.signature(TRIANGLES[shape]).parameters)


def scene_object_mesh(scene, index: int) -> Mesh:
    """build_mesh of scene.objects[index]; its errors name the scene file and the object
    (as texture errors do: 'SCENE.toml: object 3 (mesh3): cannot read mesh file ...')."""
    obj = scene.objects[index]
    try:
        return build_mesh(obj.shape, obj.params)
    except SceneError as e:
        raise SceneError(f"{scene.source}: object {index} ({obj.name}): {e}") from None


def build_mesh(shape: str, params: dict) -> Mesh:
    """Mesh of one scene object in its rest frame, with its optional 4x4 transform applied."""
    params = dict(params)
    transform = params.pop("transform", None)
    if shape == "mesh":
        mesh = load_mesh_file(params["path"])
    else:
        mesh = BUILDERS[shape](**params)
    if transform is not None:
        v = mesh.vertices @ transform[:3, :3].T + transform[:3, 3]
        normals = mesh.corner_normals
        if normals is not None:          # normals transform by the inverse transpose
            normals = unit_rows(normals @ np.linalg.inv(transform[:3, :3]))
        # a mirroring transform turns the winding inside out
        mesh = Mesh(v, mesh.faces, mesh.polygons,
                    mesh.closed and np.linalg.det(transform[:3, :3]) > 0, normals, mesh.corner_uv,
                    mesh.uv_known, mesh.materials, mesh.face_material)
    return mesh
