"""The scene flattened into one triangle list shared by both renderers.

Primitive IDs count every triangle of every object in file order, before degenerate
triangles are dropped, so both renderers (and every run) report the same IDs.
"""
from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass

import numpy as np

from .errors import SceneError
from .scene import Scene
from .shapes import scene_object_mesh
from .textures import load_texture


@dataclass
class SceneGeometry:
    """Triangles at rest in their frames. T triangles, O objects, F frames, L lights.

    v0, v1, v2: (T, 3) float32 vertices in the triangle's own rest frame.
    vertices (V, 3) float32, vertex_frame (V,) int32, faces (T, 3) int32: the same triangles
    as an indexed mesh (v0 == vertices[faces[:, 0]]), shared vertices stored once.
    frame_index, obj_index, prim_id: (T,) int32 / uint32 / uint32.
    closed: (T,) bool, the triangle belongs to a closed outward-wound surface (its back
    faces are hidden by its front faces from any viewpoint outside it).
    shading_index (T,) int32: -1 for a flat untextured triangle (the geometric normal shades
    it, its object's colour alone), else its row K in the per-row arrays; the per-corner
    ones the renderers interpolate barycentrically at the hit:
    corner_normals (K, 3, 3) float32: unit normals at its corners v0, v1, v2 in its rest
    frame, on the side of its geometric normal (normalised after interpolation); used where
    smooth (K,) bool (objects with normals = "smooth"), else the geometric normal;
    corner_uv (K, 3, 2) float32: texture coordinates (u, v) at the corners (zero when it
    has no texture);
    factor (K, 3) float32: its base colour factor (a glTF material's; else 1), multiplying
    its object's colour; texture (K,) int32: its colour texture in textures (-1: none);
    textures: (H, W, 3) float32 linear RGB each, row 0 the image's top (tbuffer/textures.py).
    The reflectance at a hit is colour * factor * texel.
    color (O, 3), reflectivity/transmission/ior/opacity (O,) float32 per object.
    frame_count: number of frames (frame 0 is the camera frame); their velocities stay in the
    Scene, since the geometry is kept while only velocities change.
    """
    v0: np.ndarray
    v1: np.ndarray
    v2: np.ndarray
    vertices: np.ndarray
    vertex_frame: np.ndarray
    faces: np.ndarray
    frame_index: np.ndarray
    obj_index: np.ndarray
    prim_id: np.ndarray
    closed: np.ndarray
    shading_index: np.ndarray
    corner_normals: np.ndarray
    smooth: np.ndarray
    corner_uv: np.ndarray
    factor: np.ndarray
    texture: np.ndarray
    textures: list
    color: np.ndarray
    reflectivity: np.ndarray
    transmission: np.ndarray
    ior: np.ndarray
    opacity: np.ndarray
    frame_count: int
    polygons: int
    triangles_total: int       # including the degenerate ones that were dropped
    degenerate: int
    triangle_count: int = dataclasses.field(init=False)    # len(prim_id): a field, not a call

    def __post_init__(self):
        self.triangle_count = len(self.prim_id)

    @functools.cached_property
    def used_frames(self) -> frozenset:
        """Indices of the frames that hold at least one triangle."""
        return frozenset(np.unique(self.frame_index).tolist())

    @functools.cached_property
    def translucent(self) -> np.ndarray:
        """(T,) bool: the triangle's object has opacity < 1 (drawn by the A-Buffer pass).
        Kept: at a million triangles the gather costs milliseconds a frame."""
        return self.opacity[self.obj_index] < 1.0

    @functools.cached_property
    def translucent_count(self) -> int:
        """Triangles of objects with opacity < 1 (the A-Buffer's)."""
        return int(self.translucent.sum())

    def frame_triangles(self, f: int) -> np.ndarray:
        """Indices (into the triangle arrays) of the triangles at rest in frame f."""
        return np.nonzero(self.frame_index == f)[0]


def geometry_key(scene: Scene) -> tuple:
    """A key (nested tuples, hashable) that changes whenever the triangles or materials of
    the scene change. Built every frame: tuples of arrays' bytes and of plain values in
    their dicts' order, not a string (a repr of every number; ~35 us for 16 objects)."""
    def plain(v):
        if isinstance(v, np.ndarray):
            return v.dtype.str, v.shape, v.tobytes()
        return v if isinstance(v, (bool, int, float, str, type(None))) else str(v)
    def texture(o):                  # the file's path and modification time
        if o.texture is None:
            return None
        try:
            return str(o.texture), o.texture.stat().st_mtime_ns
        except OSError:
            return str(o.texture), None
    return (tuple((o.shape, o.frame, o.normals, texture(o),
                   tuple([(k, plain(v)) for k, v in o.params.items()]),
                   tuple([(k, plain(v)) for k, v in vars(o.material).items()]))
                  for o in scene.objects), tuple(f.name for f in scene.frames))


def build_geometry(scene: Scene) -> SceneGeometry:
    v0s, v1s, v2s, frames, objs, prims, closed = [], [], [], [], [], [], []
    verts, vert_frames, faces = [], [], []
    shading, normals, smooth, uvs, shaded = [], [], [], [], 0
    factors, row_textures, textures, texture_keys = [], [], [], {}

    def register(key, load):
        if key not in texture_keys:
            texture_keys[key] = len(textures)
            textures.append(load())
        return texture_keys[key]
    vertex_base = 0
    polygons = 0
    prim_base = 0
    degenerate = 0
    for oi, obj in enumerate(scene.objects):
        mesh = scene_object_mesh(scene, oi)
        if not np.all(np.isfinite(mesh.vertices)):
            raise SceneError(f"{scene.source}: object {oi} ({obj.name}) has NaN or infinite "
                             "coordinates")
        if np.abs(mesh.vertices).max(initial=0.0) > 1e30:
            raise SceneError(f"{scene.source}: object {oi} ({obj.name}) has coordinates beyond "
                             "1e30, out of the renderers' float32 range")
        # as the renderers see them: far from the origin float32 rounding can collapse a
        # triangle that is fine in float64 (its normal then 0/0: found by fuzzing)
        tri = mesh.vertices[mesh.faces].astype(np.float32).astype(np.float64)   # (M, 3, 3)
        e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
        area2 = np.linalg.norm(np.cross(e1, e2), axis=1)
        scale2 = np.maximum((e1 * e1).sum(1), (e2 * e2).sum(1))
        ok = area2 > 1e-9 * scale2
        # Dropped triangles keep their slot in the ID numbering.
        degenerate += int((~ok).sum())
        tri = tri[ok].astype(np.float32)
        v0s.append(tri[:, 0]); v1s.append(tri[:, 1]); v2s.append(tri[:, 2])
        frame = scene.frame_index(obj.frame)
        # vertices renumbered in order of first use: a cluster's gathers then stay local
        # whatever the mesh's own numbering (measured: 25 -> 20 ms of triangle setup at 1.31M)
        used, first = np.unique(mesh.faces[ok].ravel(), return_index=True)
        order = used[np.argsort(first)]
        renumber = np.empty(len(mesh.vertices), np.int64)
        renumber[order] = np.arange(len(order))
        verts.append(mesh.vertices[order].astype(np.float32))
        vert_frames.append(np.full(len(order), frame, np.int32))
        faces.append((renumber[mesh.faces[ok]] + vertex_base).astype(np.int32))
        vertex_base += len(order)
        frames.append(np.full(len(tri), frame, np.int32))
        objs.append(np.full(len(tri), oi, np.uint32))
        closed.append(np.full(len(tri), mesh.closed, bool))
        prims.append((prim_base + np.nonzero(ok)[0]).astype(np.uint32))
        # per triangle: texture (the object's, else its glTF material's) and colour factor
        texture = np.full(len(tri), -1, np.int32)
        factor = np.ones((len(tri), 3), np.float32)
        if mesh.materials is not None:
            per_material = [register((str(obj.params["path"]), m), lambda t=t: t)
                            if t is not None else -1
                            for m, (_, t) in enumerate(mesh.materials)]
            texture[:] = np.array(per_material, np.int32)[mesh.face_material[ok]]
            factor[:] = np.array([f for f, _ in mesh.materials], np.float32)[mesh.face_material[ok]]
        if obj.texture is not None:
            try:
                texture[:] = register(str(obj.texture), lambda: load_texture(obj.texture))
            except SceneError as e:
                raise SceneError(f"{scene.source}: object {oi} ({obj.name}): {e}") from None
        textured = bool(np.any(texture >= 0))
        if textured and (mesh.corner_uv is None or (mesh.uv_known is not None and np.any(
                ~mesh.uv_known[ok][texture >= 0]))):
            where = "" if mesh.corner_uv is None else " on some of its textured triangles"
            raise SceneError(f"{scene.source}: object {oi} ({obj.name}) has a texture, but "
                             f"its mesh file {obj.params.get('path')} has no texture "
                             f"coordinates{where}")
        if obj.normals == "smooth" or textured or np.any(factor != 1.0):
            face_n = np.cross(e1[ok], e2[ok])
            face_unit = face_n / np.linalg.norm(face_n, axis=1, keepdims=True)
            if obj.normals == "smooth":
                corner = mesh.smooth_normals()[ok]
                # on the geometric normal's side, which decides which side faces the viewer
                flip = np.einsum("mkj,mj->mk", corner, face_n) < 0.0
                corner = np.where(flip[..., None], -corner, corner)
                # a vertex whose faces' normals cancel has none: its faces' own stand in
                missing = ~(np.linalg.norm(corner, axis=-1) > 0.5)
                corner = np.where(missing[..., None], face_unit[:, None, :], corner)
            else:
                corner = np.repeat(face_unit[:, None, :], 3, axis=1)
            normals.append(corner.astype(np.float32))
            smooth.append(np.full(len(tri), obj.normals == "smooth"))
            uvs.append(mesh.corner_uv[ok].astype(np.float32) if textured
                       else np.zeros((len(tri), 3, 2), np.float32))
            factors.append(factor)
            row_textures.append(texture)
            shading.append(np.arange(shaded, shaded + len(tri), dtype=np.int32))
            shaded += len(tri)
        else:
            shading.append(np.full(len(tri), -1, np.int32))
        prim_base += len(mesh.faces)
        polygons += mesh.polygons
    if prim_base >= 2**32 - 1:
        raise SceneError(f"{scene.source}: {prim_base} triangles exceed the 32-bit ID range")

    def cat(parts, shape, dtype):
        return np.concatenate(parts) if parts else np.zeros(shape, dtype)

    mats = [o.material for o in scene.objects]
    return SceneGeometry(
        v0=cat(v0s, (0, 3), np.float32), v1=cat(v1s, (0, 3), np.float32),
        v2=cat(v2s, (0, 3), np.float32),
        vertices=cat(verts, (0, 3), np.float32), vertex_frame=cat(vert_frames, (0,), np.int32),
        faces=cat(faces, (0, 3), np.int32),
        frame_index=cat(frames, (0,), np.int32), obj_index=cat(objs, (0,), np.uint32),
        prim_id=cat(prims, (0,), np.uint32), closed=cat(closed, (0,), bool),
        shading_index=cat(shading, (0,), np.int32),
        corner_normals=cat(normals, (0, 3, 3), np.float32), smooth=cat(smooth, (0,), bool),
        corner_uv=cat(uvs, (0, 3, 2), np.float32),
        factor=cat(factors, (0, 3), np.float32), texture=cat(row_textures, (0,), np.int32),
        textures=textures,
        color=np.array([m.color for m in mats], np.float32).reshape(-1, 3),
        reflectivity=np.array([m.reflectivity for m in mats], np.float32),
        transmission=np.array([m.transmission for m in mats], np.float32),
        ior=np.array([m.ior for m in mats], np.float32),
        opacity=np.array([m.opacity for m in mats], np.float32),
        frame_count=len(scene.frames),
        polygons=polygons, triangles_total=prim_base, degenerate=degenerate)
