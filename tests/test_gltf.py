"""glTF 2.0 (.gltf and .glb) as a mesh shape: node transforms (a hierarchy), each
primitive's baseColorFactor and baseColorTexture, NORMAL and TEXCOORD_0 (v = 0 at the
image's top, per the glTF spec). The files are written here, by hand."""
from __future__ import annotations

import base64
import io
import json
import struct

import numpy as np
import pytest
from PIL import Image as PILImage

from tbuffer.geometry import build_geometry

from conftest import run_main, saved_on_failure, scene_from_toml
from test_textures import CODES, bilinear, decoded

FACTOR_A = [0.2, 0.6, 0.4]          # multiples of 1/255: trimesh keeps them at 8 bits
FACTOR_B = [0.8, 0.2, 0.2]
PARENT, CHILD_SCALE = [2.2, 0.0, -3.0], 0.5


def gltf_document(binary_chunk: bool):
    """(JSON dict, binary buffer): a unit quad (z = 0, normal +z, uv (0, 0) at its top-left
    corner) as two meshes: A with material 0 (factor A and the CODES texture) at node
    translation (0, 0, -3); B with material 1 (factor B) on a child node (scale 0.5,
    90 degrees about z) of a parent translated to PARENT."""
    pos = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], np.float32)
    nrm = np.tile(np.array([0, 0, 1], np.float32), (4, 1))
    uv = np.array([[0, 1], [1, 1], [1, 0], [0, 0]], np.float32)
    idx = np.array([0, 1, 2, 0, 2, 3], np.uint16)
    blobs = [pos.tobytes(), nrm.tobytes(), uv.tobytes(), idx.tobytes() + b"\0\0"]
    views, offset = [], 0
    for b in blobs:
        views.append({"buffer": 0, "byteOffset": offset, "byteLength": len(b)})
        offset += len(b)
    data = b"".join(blobs)
    accessors = [
        {"bufferView": 0, "componentType": 5126, "count": 4, "type": "VEC3",
         "min": [-1, -1, 0], "max": [1, 1, 0]},
        {"bufferView": 1, "componentType": 5126, "count": 4, "type": "VEC3"},
        {"bufferView": 2, "componentType": 5126, "count": 4, "type": "VEC2"},
        {"bufferView": 3, "componentType": 5123, "count": 6, "type": "SCALAR"}]
    png = io.BytesIO()
    PILImage.fromarray(CODES).save(png, format="PNG")
    attributes = {"POSITION": 0, "NORMAL": 1, "TEXCOORD_0": 2}
    s = np.sqrt(0.5)
    doc = {
        "asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0, 1]}],
        "nodes": [{"mesh": 0, "translation": [0.0, 0.0, -3.0]},
                  {"translation": PARENT, "children": [2]},
                  {"mesh": 1, "scale": [CHILD_SCALE] * 3, "rotation": [0.0, 0.0, s, s]}],
        "meshes": [{"primitives": [{"attributes": attributes, "indices": 3, "material": 0}]},
                   {"primitives": [{"attributes": attributes, "indices": 3, "material": 1}]}],
        "materials": [
            {"pbrMetallicRoughness": {"baseColorFactor": FACTOR_A + [1.0],
                                      "baseColorTexture": {"index": 0}}},
            {"pbrMetallicRoughness": {"baseColorFactor": FACTOR_B + [1.0]}}],
        "textures": [{"source": 0}],
        "images": [{"uri": "data:image/png;base64," + base64.b64encode(png.getvalue()).decode()}],
        "accessors": accessors, "bufferViews": views,
        "buffers": [{"byteLength": len(data)}]}
    if not binary_chunk:
        doc["buffers"][0]["uri"] = ("data:application/octet-stream;base64,"
                                    + base64.b64encode(data).decode())
    return doc, data


def write_gltf(path):
    doc, _ = gltf_document(False)
    path.write_text(json.dumps(doc))


def write_glb(path):
    doc, data = gltf_document(True)
    text = json.dumps(doc).encode()
    text += b" " * (-len(text) % 4)
    data += b"\0" * (-len(data) % 4)
    chunks = (struct.pack("<I4s", len(text), b"JSON") + text
              + struct.pack("<I4s", len(data), b"BIN\0") + data)
    path.write_bytes(struct.pack("<4sII", b"glTF", 2, 12 + len(chunks)) + chunks)


SCENE = """
[camera]
fov = 60.0
width = 72
height = 36
[render]
shading = "SHADING"
ambient = 0.2
[[frames]]
name = "ship"
beta = [BETA, 0.0, 0.0]
origin_time = -3.0
[[objects]]
shape = "mesh"
path = "PATH"
frame = "ship"
normals = "smooth"
[[lights]]
position = [1.0, 2.0, 1.0]
intensity = 8.0
"""


@pytest.mark.parametrize("ext", ["gltf", "glb"])
def test_gltf_nodes_materials_normals_and_uvs(ext, tmp_path):
    (write_gltf if ext == "gltf" else write_glb)(tmp_path / f"q.{ext}")
    scene = scene_from_toml(SCENE.replace("PATH", f"q.{ext}").replace("SHADING", "flat")
                            .replace("BETA", "0.0"), tmp_path)
    g = build_geometry(scene)
    assert g.triangle_count == 4
    v = np.stack([g.v0, g.v1, g.v2], axis=1).astype(np.float64)
    quad = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], np.float64)
    expect_a = quad + [0, 0, -3]
    rot = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1]], np.float64)      # 90 degrees about z
    expect_b = CHILD_SCALE * quad @ rot.T + PARENT
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    rows = g.shading_index
    a = g.texture[rows] == 0                     # the parts in trimesh's node order
    assert a.sum() == 2
    np.testing.assert_allclose(v[a], expect_a[faces], atol=1e-6)
    np.testing.assert_allclose(v[~a], expect_b[faces], atol=1e-6)
    np.testing.assert_allclose(g.corner_normals[rows], np.broadcast_to([0, 0, 1], (4, 3, 3)), atol=1e-6)
    np.testing.assert_allclose(g.factor[rows[a]], [FACTOR_A] * 2, atol=1e-6)
    np.testing.assert_allclose(g.factor[rows[~a]], [FACTOR_B] * 2, atol=1e-6)
    assert np.all(g.texture[rows[~a]] == -1)
    # glTF's TEXCOORD_0 has v = 0 at the image's top: ours at the bottom
    uv_file = np.array([[0, 1], [1, 1], [1, 0], [0, 0]], np.float64)
    np.testing.assert_allclose(g.corner_uv[rows[a]], (uv_file * [1, -1] + [0, 1])[faces], atol=1e-6)
    np.testing.assert_allclose(g.textures[0], decoded(CODES), rtol=1e-6)


def test_gltf_quad_at_rest_shows_factor_times_texture(renderer, tracer, tmp_path):
    write_gltf(tmp_path / "q.gltf")
    scene = scene_from_toml(SCENE.replace("PATH", "q.gltf").replace("SHADING", "flat")
                            .replace("BETA", "0.0"), tmp_path)
    d = scene.camera.basis().pixel_directions()
    p = d * (-3.0 / d[..., 2:3])
    in_a = (np.abs(p[..., 0]) < 0.97) & (np.abs(p[..., 1]) < 0.97)
    in_b = (np.abs(p[..., 0] - PARENT[0]) < 0.47) & (np.abs(p[..., 1]) < 0.47)
    assert in_a.sum() > 150 and in_b.sum() > 30
    expect_a = 0.8 * np.array(FACTOR_A) * bilinear(decoded(CODES), (p[..., 0] + 1) / 2,
                                                   (p[..., 1] + 1) / 2)
    for name, render in (("tbuffer", renderer.render), ("raytrace", tracer.render)):
        img = render(scene)
        with saved_on_failure(f"gltf_quad_{name}", image=img):
            np.testing.assert_allclose(img.rgb[in_a], expect_a[in_a], rtol=1e-4, atol=1e-5)
            np.testing.assert_allclose(img.rgb[in_b], np.broadcast_to(0.8 * np.array(FACTOR_B),
                                                                      (in_b.sum(), 3)), rtol=1e-5)


def test_renderers_agree_on_a_gltf_at_09c(renderer, tracer, tmp_path):
    write_glb(tmp_path / "q.glb")
    scene = scene_from_toml(SCENE.replace("PATH", "q.glb").replace("SHADING", "lambert")
                            .replace("BETA", "0.9"), tmp_path)
    ref = renderer.render(scene)
    img = tracer.render(scene)
    with saved_on_failure("gltf_agree", raytrace=img, tbuffer=ref):
        covered = ref.covered | img.covered
        assert covered.sum() > 200
        assert (ref.prim_id == img.prim_id)[covered].mean() >= 0.99
        same = (ref.prim_id == img.prim_id) & ref.covered
        np.testing.assert_allclose(img.rgb[same], ref.rgb[same], rtol=1e-3, atol=1e-5)


def test_a_broken_gltf_is_a_one_line_error(tmp_path, capsys):
    (tmp_path / "q.gltf").write_text('{"asset": {"version": "2.0"}, "meshes": [')
    path = tmp_path / "scene.toml"
    path.write_text(SCENE.replace("PATH", "q.gltf").replace("SHADING", "flat")
                    .replace("BETA", "0.0"))
    assert run_main("render", path, "-o", tmp_path / "x.exr") == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "cannot read mesh file" in err[0], err


def write_primitives(path, positions, primitives, materials=(), image_uri=None):
    """A .gltf of one mesh over one shared POSITION accessor (positions (N, 3)); each
    primitive a dict: "indices" (K,), optional "normals" (N, 3) and "uv" (N, 2) attributes,
    optional "material" index. materials: (factor RGB, textured) each; image_uri: the one
    image's uri (default the CODES PNG inline)."""
    blobs, accessors = [], []

    def accessor(array, kind, ctype):
        b = array.tobytes()
        accessors.append({"bufferView": len(blobs), "componentType": ctype,
                          "count": len(array), "type": kind})
        if kind == "VEC3" and not blobs:
            accessors[-1].update(min=array.min(0).tolist(), max=array.max(0).tolist())
        blobs.append(b + b"\0" * (-len(b) % 4))
        return len(accessors) - 1

    pos = accessor(np.asarray(positions, np.float32), "VEC3", 5126)
    prims = []
    for p in primitives:
        attributes = {"POSITION": pos}
        if "normals" in p:
            attributes["NORMAL"] = accessor(np.asarray(p["normals"], np.float32), "VEC3", 5126)
        if "uv" in p:
            attributes["TEXCOORD_0"] = accessor(np.asarray(p["uv"], np.float32), "VEC2", 5126)
        prim = {"attributes": attributes,
                "indices": accessor(np.asarray(p["indices"], np.uint16), "SCALAR", 5123)}
        if "material" in p:
            prim["material"] = p["material"]
        prims.append(prim)
    views, offset = [], 0
    for b in blobs:
        views.append({"buffer": 0, "byteOffset": offset, "byteLength": len(b)})
        offset += len(b)
    data = b"".join(blobs)
    if image_uri is None:
        png = io.BytesIO()
        PILImage.fromarray(CODES).save(png, format="PNG")
        image_uri = "data:image/png;base64," + base64.b64encode(png.getvalue()).decode()
    mats = []
    for factor, textured in materials:
        pbr = {"baseColorFactor": list(factor) + [1.0]}
        if textured:
            pbr["baseColorTexture"] = {"index": 0}
        mats.append({"pbrMetallicRoughness": pbr})
    doc = {"asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0]}],
           "nodes": [{"mesh": 0}], "meshes": [{"primitives": prims}],
           "accessors": accessors, "bufferViews": views,
           "buffers": [{"byteLength": len(data), "uri": "data:application/octet-stream;base64,"
                        + base64.b64encode(data).decode()}]}
    if mats:
        doc["materials"] = mats
        doc["textures"] = [{"source": 0}]
        doc["images"] = [{"uri": image_uri}]
    path.write_text(json.dumps(doc))


# two unit quads: 0-3 at z = -3 facing +z, 4-7 at x = 2 facing +x
TWO_QUADS = np.array([[-1, -1, -3], [1, -1, -3], [1, 1, -3], [-1, 1, -3],
                      [2, -1, -4], [2, 1, -4], [2, 1, -2], [2, -1, -2]], np.float64)
QUAD_UV = np.tile([[0, 1], [1, 1], [1, 0], [0, 0]], (2, 1))


def quad_indices(first):
    return np.array([0, 1, 2, 0, 2, 3]) + first


def geometry_of(path, tmp_path):
    scene = scene_from_toml(SCENE.replace("PATH", path.name).replace("SHADING", "flat")
                            .replace("BETA", "0.0"), tmp_path)
    return build_geometry(scene)


@pytest.mark.parametrize("second", ["no_uv", "no_material"])
def test_a_textured_primitive_beside_one_without_uvs_loads(second, tmp_path):
    """Parts without TEXCOORD_0 (or without a material) get zero uvs; only a textured
    triangle needs them."""
    other = {"indices": quad_indices(4)}
    if second == "no_uv":
        other["material"] = 1
    write_primitives(tmp_path / "m.gltf", TWO_QUADS,
                     [{"indices": quad_indices(0), "uv": QUAD_UV, "material": 0}, other],
                     materials=[(FACTOR_A, True), (FACTOR_B, False)])
    g = geometry_of(tmp_path / "m.gltf", tmp_path)
    rows = g.shading_index
    textured = g.texture[rows] >= 0
    assert textured.sum() == 2
    v0 = g.v0.astype(np.float64)
    assert np.all(v0[textured][:, 2] == -3) and np.all(v0[~textured][:, 0] == 2)
    uv_file = QUAD_UV[:4].astype(np.float64)
    np.testing.assert_allclose(g.corner_uv[rows[textured]],
                               (uv_file * [1, -1] + [0, 1])[[[0, 1, 2], [0, 2, 3]]], atol=1e-6)
    assert np.all(g.corner_uv[rows[~textured]] == 0)


def test_a_textured_primitive_without_uvs_is_an_error(tmp_path):
    from tbuffer.errors import SceneError
    write_primitives(tmp_path / "m.gltf", TWO_QUADS,
                     [{"indices": quad_indices(0), "uv": QUAD_UV, "material": 1},
                      {"indices": quad_indices(4), "material": 0}],
                     materials=[(FACTOR_A, True), (FACTOR_B, False)])
    with pytest.raises(SceneError, match="has no texture coordinates on some of its textured"):
        geometry_of(tmp_path / "m.gltf", tmp_path)


def test_area_weighted_normals_of_a_primitive_not_starting_at_vertex_0(tmp_path):
    """Two primitives over one POSITION accessor, the second (vertices 4-7, facing +x)
    without normals: its area-weighted normals are its own faces', (1, 0, 0)."""
    normals = np.tile([0.0, 0.0, 1.0], (8, 1))
    write_primitives(tmp_path / "m.gltf", TWO_QUADS,
                     [{"indices": quad_indices(0), "normals": normals},
                      {"indices": quad_indices(4)}])
    g = geometry_of(tmp_path / "m.gltf", tmp_path)
    side = g.v0[:, 0] == 2
    assert side.sum() == 2
    rows = g.shading_index
    np.testing.assert_allclose(g.corner_normals[rows[side]],
                               np.broadcast_to([1, 0, 0], (2, 3, 3)), atol=1e-6)
    np.testing.assert_allclose(g.corner_normals[rows[~side]],
                               np.broadcast_to([0, 0, 1], (2, 3, 3)), atol=1e-6)


def test_a_missing_base_colour_texture_file_is_a_one_line_error(tmp_path, capsys):
    write_primitives(tmp_path / "m.gltf", TWO_QUADS[:4],
                     [{"indices": quad_indices(0), "uv": QUAD_UV[:4], "material": 0}],
                     materials=[(FACTOR_A, True)], image_uri="gone%20away.png")
    path = tmp_path / "scene.toml"
    path.write_text(SCENE.replace("PATH", "m.gltf").replace("SHADING", "flat")
                    .replace("BETA", "0.0"))
    assert run_main("render", path, "-o", tmp_path / "x.exr") == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "gone away.png" in err[0] and "not found" in err[0], err
