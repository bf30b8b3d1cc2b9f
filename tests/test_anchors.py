"""The CPU anchors of issue 27 (tbuffer/tools/anchors): Embree's coherent packets agree with
embreex's rtcIntersect1 and with the T-Buffer, Mesa llvmpipe's classical frame with the
T-Buffer's at beta = 0. Small scenes; no timing asserts (the speeds are `tbuffer bench`'s)."""
from __future__ import annotations

import functools
import os

import numpy as np
import pytest

from tbuffer.errors import TBufferError
from tbuffer.geometry import build_geometry
from tbuffer.scene import load_scene
from tbuffer.tools.bench.scenes import dense_scene, sphere_grid_scene

NONE = 0xFFFFFFFF
# The packet tests on one pytest-xdist worker: each packet width's numba kernel compiles once
# a process (~2 CPU-seconds; it calls Embree through a function pointer, so it is not cached).
PACKETS = pytest.mark.xdist_group("embree_packets")


def _packets_or_skip():
    from tbuffer.tools.anchors.embree_packets import packets_available
    ok, why = packets_available()
    if not ok:
        pytest.skip(why)


def _opengl_or_skip():
    from tbuffer.tools.anchors.llvmpipe import llvmpipe_available
    ok, why = llvmpipe_available()
    if not ok:
        if os.environ.get("TBUFFER_REQUIRE_OPENGL") == "1":
            pytest.fail(f"TBUFFER_REQUIRE_OPENGL=1 but {why}")
        pytest.skip(why)


@functools.lru_cache(maxsize=1)
def _scenes():
    """The three scenes, made once a process (read only by the tests)."""
    return [load_scene("teapot", width=160, height=120, beta=(0.0, 0.0, 0.0)),  # open surfaces
            sphere_grid_scene(2, 224, 160, 0.0),                                 # closed ones
            dense_scene(192, 108, 0.0, subdivisions=2)]


@functools.lru_cache(maxsize=None)
def _reference_hits(which):
    """_embreex_hits of _scenes()[which], once a process (both packet widths compare to it)."""
    return _embreex_hits(_scenes()[which])


def _embreex_hits(scene):
    """embreex's rtcIntersect1 per pixel centre (unit directions): (t, primID) as (H, W)."""
    from embreex import rtcore as rtc
    from embreex import rtcore_scene as rtcs
    from embreex.mesh_construction import TriangleMesh
    g = build_geometry(scene)
    cam = scene.camera
    es = rtcs.EmbreeScene(rtc.EmbreeDevice())
    TriangleMesh(es, np.ascontiguousarray(np.stack([g.v0, g.v1, g.v2], axis=1), np.float32))
    d = cam.basis().pixel_directions().astype(np.float32).reshape(-1, 3)
    o = np.ascontiguousarray(np.broadcast_to(np.asarray(cam.position, np.float32), d.shape))
    res = es.run(o, d, output=1)
    prim = np.where(res["primID"] < 0, NONE, res["primID"]).astype(np.uint32)
    shape = (cam.height, cam.width)
    return res["tfar"].reshape(shape), prim.reshape(shape)


def _triangle_index_image(img, scene):
    """The T-Buffer image's prim_id as an index into build_geometry's triangles."""
    g = build_geometry(scene)
    index = np.full(int(g.prim_id.max()) + 1, NONE, np.uint32)
    index[g.prim_id] = np.arange(len(g.prim_id), dtype=np.uint32)
    out = np.full(img.prim_id.shape, NONE, np.uint32)
    hit = img.prim_id != NONE
    out[hit] = index[img.prim_id[hit]]
    return out


def _on_outline(ids):
    """Pixels whose 3x3 neighbourhood holds another triangle (or the background)."""
    p = np.pad(ids, 1, mode="edge")
    h, w = ids.shape
    out = np.zeros(ids.shape, bool)
    for dy in range(3):
        for dx in range(3):
            out |= p[dy:dy + h, dx:dx + w] != ids
    return out


def _agreement(ids, reference):
    """(fraction of the pixels covered in either image with the same triangle, whether
    every other such pixel lies on an outline of the reference)."""
    covered = (ids != NONE) | (reference != NONE)
    differ = covered & (ids != reference)
    return 1.0 - differ.sum() / max(covered.sum(), 1), bool((~_on_outline(reference))[differ].sum() == 0)


@PACKETS
@pytest.mark.parametrize("packet", [8, 16])
def test_packets_agree_with_rtcintersect1(packet):
    _packets_or_skip()
    from tbuffer.tools.anchors.embree_packets import EmbreePackets
    for which, scene in enumerate(_scenes()):
        t_ref, prim_ref = _reference_hits(which)
        with EmbreePackets(scene, threads=2, packet=packet) as ep:
            t, prim = ep.hits()
            seconds, hits = ep.frame()
        assert (prim != NONE).any(), scene.name
        assert seconds > 0 and hits == int((prim != NONE).sum())
        # the same BVH library and rays: the same triangles, up to the rare tie on an edge
        same = np.mean(prim == prim_ref)
        assert same >= 0.999, (scene.name, same)
        both = (prim != NONE) & (prim_ref != NONE)
        np.testing.assert_allclose(t[both], t_ref[both], rtol=1e-4, atol=1e-5)
        assert np.isinf(t[prim == NONE]).all()


@PACKETS
def test_packets_agree_with_the_tbuffer_at_rest(renderer):
    _packets_or_skip()
    from tbuffer.tools.anchors.embree_packets import EmbreePackets
    scene = sphere_grid_scene(2, 56, 40, 0.0)
    with EmbreePackets(scene, threads=2) as ep:
        _, prim = ep.hits()
    same, outlines = _agreement(prim, _triangle_index_image(renderer.render(scene), scene))
    assert same >= 0.99 and outlines, same


def test_packets_bad_input():
    _packets_or_skip()
    from tbuffer.tools.anchors.embree_packets import EmbreePackets
    scene = sphere_grid_scene(1, 16, 16, 0.0)
    with pytest.raises(TBufferError, match="packet size must be 8 or 16"):
        EmbreePackets(scene, packet=4)


@pytest.mark.parametrize("which", [0, 1, 2])
def test_llvmpipe_agrees_with_the_tbuffer_at_rest(renderer, which):
    """>= 99% of the covered pixels show the same triangle; the rest lie on outlines (the
    two rasterizers' tie rules on shared edges differ). Closed surfaces are culled."""
    _opengl_or_skip()
    from tbuffer.tools.anchors.llvmpipe import Llvmpipe
    scene = _scenes()[which]
    with Llvmpipe(scene, threads=2) as lp:
        ids = lp.ids()
        assert lp.frame() > 0
        closed = lp.closed_count
    reference = _triangle_index_image(renderer.render(scene), scene)
    assert (reference != NONE).any()
    same, outlines = _agreement(ids, reference)
    assert same >= 0.99 and outlines, (scene.name, same)
    assert (closed > 0) == (which > 0)          # the teapot is open, the spheres closed


def test_llvmpipe_culls_only_closed_surfaces(renderer):
    """Back faces drawn where nothing culls them: a closed sphere seen from inside shows
    nothing (culled), an open plane seen from its back still shows."""
    _opengl_or_skip()
    from tbuffer.scene import parse_scene
    from tbuffer.tools.anchors.llvmpipe import Llvmpipe
    base = {"camera": {"position": [0, 0, 0], "look_at": [0, 0, -1], "up": [0, 1, 0],
                       "fov": 60, "width": 32, "height": 24}}
    inside = parse_scene(dict(base, objects=[{"shape": "sphere", "radius": 5.0,
                                              "subdivisions": 1}]), source="t")
    with Llvmpipe(inside) as lp:
        assert (lp.ids() == NONE).all()
        assert lp.closed_count == lp.triangles
    # a plane facing the camera, then facing away: open, so drawn either way
    for normal_z in (1.0, -1.0):
        plane = parse_scene(dict(base, objects=[{"shape": "plane", "center": [0, 0, -3],
                                                 "size": [4, 4], "normal": [0, 0, normal_z]}]),
                            source="t")
        with Llvmpipe(plane) as lp:
            assert lp.closed_count == 0
            assert (lp.ids() != NONE).mean() > 0.3
