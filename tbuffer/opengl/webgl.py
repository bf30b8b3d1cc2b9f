"""What a WebGL2 page needs to render one frame of a scene with the OpenGL back end's
shaders (issue 28, part 2; docs/opengl.md): the programs (shaders.webgl_programs), the row
textures and the uniforms, as JSON-ready data, for tbuffer/opengl/tbuffer_webgl.js.

The viewer is to send the geometry once and set up each frame in the page; for now the
per-frame rows (FrameView, the view) come from the host too, which is enough to check that
the browser renders the back end's image (tests/test_opengl.py).
"""
from __future__ import annotations

import base64
from importlib import resources

import numpy as np

from ..camera import imaging_times
from ..pipeline.frame_setup import pack_scene_frames
from ..pipeline.renderer import texture_buffers, triangle_flags
from ..prepared import SceneCache, prepare_lights
from ..scene import Scene
from .renderer import (FRAME_MEMBERS, POINT_MAX, check_supported, frame_rows,
                       geometry_features, light_uniform_values, resolve_features,
                       row_texture_data, shading_rows, triangle_rows, view_uniform_values)
from .shaders import PAGE_TILE, webgl_programs

TEX_WIDTH = 2048          # WebGL2 guarantees textures of 2048


def engine_source() -> str:
    """tbuffer_webgl.js: the page's T-Buffer (class TBufferGL)."""
    return resources.files("tbuffer.opengl").joinpath("tbuffer_webgl.js").read_text()


def _texture(data: np.ndarray, size, kind: str = "f32x4") -> dict:
    return {"width": int(size[0]), "height": int(size[1]), "kind": kind,
            "data": base64.b64encode(np.ascontiguousarray(data).tobytes()).decode()}


def _rows(rows) -> dict:
    data, size = row_texture_data(rows, TEX_WIDTH)
    return _texture(data, size)


def view_of(scene: Scene) -> dict:
    """What the page's own per-frame setup (tbuffer_webgl.js tbufferFrameSetup) reads:
    c, the camera and each frame's velocity and origin event, as plain lists."""
    cam = scene.camera
    listed = lambda v: [float(x) for x in np.ravel(v)]          # noqa: E731
    return {"c": float(scene.c),
            "camera": {"position": listed(cam.position), "look_at": listed(cam.look_at),
                       "up": listed(cam.up), "fov": float(cam.fov), "width": int(cam.width),
                       "height": int(cam.height), "time": float(cam.time)},
            "frames": [{"beta": listed(f.beta), "origin": listed(f.origin),
                        "origin_time": float(f.origin_time)} for f in scene.frames]}


def frame_payload(scene: Scene) -> dict:
    """One frame of `scene` at camera.time, pixel centres (no spp, no shutter), RGB or
    spectral Doppler shading: {"programs", "textures", "uniforms", "width", "height",
    "triangles", "doppler"}.
    tile: the side of the page's resolve tiles (tbuffer_webgl.js).
    Uniform values are [type, values]: "f", "i", "2f", "3f", "4f", "3fv", "4fv", "2fv",
    "4iv" (arrays flattened)."""
    from ..errors import SceneError
    check_supported(scene)
    if scene.render.spp > 1 or scene.camera.shutter > 0:
        raise SceneError(f"{scene.source}: the page's T-Buffer has no spp or motion blur yet")
    geometry = SceneCache().geometry_of(scene)[0]      # (a renderer's, where one holds it)
    check_supported(scene, geometry)
    cam = scene.camera
    basis = cam.basis()
    t_from = float(imaging_times(cam)[-1])
    n = geometry.triangle_count
    textures = {"records": _rows(triangle_rows(geometry, triangle_flags(geometry)))}
    _, (w, h) = row_texture_data(np.zeros((n, 4)), TEX_WIDTH)
    ids = np.zeros(w * h, np.uint32)
    ids[:n] = geometry.prim_id
    textures["prim_ids"] = _texture(ids, (w, h), "u32x1")
    colours = np.zeros((len(geometry.color), 4), np.float32)
    colours[:, :3] = geometry.color
    textures["colors"] = _rows(colours)
    textures["shading"] = _rows(shading_rows(geometry))
    texels, infos = texture_buffers(geometry)
    textures["texels"] = _rows(texels)
    frames = pack_scene_frames(scene, basis, t_from)
    textures["frames"] = _texture(frame_rows(frames), (len(FRAME_MEMBERS), len(frames)))
    info = np.stack([infos["first"], infos["width"], infos["height"],
                     np.zeros(len(infos), np.int32)], axis=1).astype(np.int32)
    uniforms = {k: ["2f" if len(v) == 2 else "3f", list(v)]
                for k, v in view_uniform_values(basis, (0.5, 0.5)).items()}
    prepared_lights = prepare_lights(scene)
    lights = light_uniform_values(prepared_lights)
    t_hi = np.float32(t_from)
    uniforms.update({
        "u_triangles": ["i", [n]], "u_cull_back": ["i", [1]],
        "u_point_max": ["f", [float(POINT_MAX)]],
        "u_light_position": ["4fv", lights["u_light_position"].ravel().tolist()],
        "u_light_intensity": ["3fv", lights["u_light_intensity"].ravel().tolist()],
        "u_texture_info": ["4iv", info.ravel().tolist()],
        "u_lights": ["i", [len(scene.lights)]],
        "u_x_from": ["4f", [float(v) for v in np.float32([*basis.position, t_from])]],
        "u_t_from": ["2f", [float(t_hi), float(np.float32(t_from - float(t_hi)))]],
        "u_c": ["f", [float(scene.c)]], "u_ambient": ["f", [float(scene.render.ambient)]],
        "u_lambert": ["i", [int(scene.render.shading == "lambert")]],
        "u_background": ["3f", [float(v) for v in scene.render.background]],
    })
    doppler = bool(scene.render.doppler)
    if doppler:
        textures.update(_doppler(scene, uniforms))
    # resolve.frag's scene defines, as GLRenderer's (none changes with the page's controls;
    # Doppler has programs of its own)
    features = resolve_features(geometry_features(geometry), scene.render.shading == "lambert",
                                prepared_lights.frame)
    programs = webgl_programs(TEX_WIDTH, max(len(info), 1), max(len(scene.lights), 1), features)
    return {"programs": programs, "textures": textures, "uniforms": uniforms,
            "width": basis.width, "height": basis.height, "triangles": n, "doppler": doppler,
            "tile": PAGE_TILE}


def _doppler(scene: Scene, uniforms: dict) -> dict:
    """The spectral tables (tbuffer/spectral.py) as row textures, and the DopplerView's
    uniforms added to `uniforms` (as GLRenderer._doppler_uniforms)."""
    from ..spectral import cached_doppler_tables
    from .renderer import doppler_view
    tables = cached_doppler_tables(scene)
    dv = doppler_view(tables, scene.render.searchlight)
    material = np.zeros((len(tables.material_of_object), 4), np.float32)
    material[:, 0] = tables.material_of_object
    spectrum = np.zeros((max(len(scene.lights), 1), 2), np.float32)
    if len(scene.lights):
        spectrum[:len(scene.lights)] = np.asarray(tables.light_rows)[:, :2]
    uniforms.update({
        "u_xyz_to_rgb": ["3fv", dv["xyz_to_rgb"][:, :3].astype(np.float32).ravel().tolist()],
        "u_grid1": ["4f", [float(v) for v in dv["grid1"]]],
        "u_grid2": ["4f", [float(v) for v in dv["grid2"]]],
        "u_light_spectrum": ["2fv", spectrum.ravel().tolist()],
        **{"u_" + k: ["i", [int(dv[k])]] for k in ("n1", "n2", "searchlight", "light_table_row")},
        "u_spectra": ["i", [int(dv["spectra"])]],
    })
    return {"table1d": _rows(tables.table1d), "table2d": _rows(tables.table2d),
            "material": _rows(material)}


def page_scene(scene: Scene) -> dict:
    """What the viewer's in-browser mode (`tbuffer view`, ?engine=webgl) fetches once (GET
    /webgl): {"payload": frame_payload, "view": view_of, "searchlight_uniforms": the
    DopplerView's uniforms with the searchlight on, "refuses": {toggle: why}} for the
    scene's toggles the page cannot render (shadows; Doppler of textured objects), or
    {"unsupported": why} where it can render none of the scene (translucency, spp, motion
    blur). The payload is built with shadows off and, where the scene allows it, Doppler
    on, so the page can turn those toggles as the streamed page does."""
    from ..errors import SceneError
    from .renderer import unsupported_features
    plain = scene.copy()
    plain.render.shadows = plain.render.doppler = plain.render.searchlight = False
    missing = unsupported_features(plain)
    if plain.render.spp > 1:
        missing.append(f"sub-pixel samples (render.spp = {plain.render.spp})")
    if plain.camera.shutter > 0:
        missing.append("motion blur (camera.shutter)")
    if missing:
        return {"unsupported": f"the in-browser T-Buffer does not support {', '.join(missing)} "
                               "yet"}
    refuses = {"shadows": "the in-browser T-Buffer does not support shadows "
                          "(render.shadows) yet"}
    doppler = plain.copy()
    doppler.render.doppler = True
    try:
        payload = frame_payload(doppler)
        lit = doppler.copy()
        lit.render.searchlight = True
        searchlight: dict = {}
        _doppler(lit, searchlight)
    except SceneError as e:
        payload, searchlight = frame_payload(plain), {}
        refuses["doppler"] = ("the in-browser T-Buffer does not support "
                              + str(e).split("does not support ", 1)[-1].split(" yet;")[0]
                              + " yet")
    return {"payload": payload, "view": view_of(scene), "searchlight_uniforms": searchlight,
            "refuses": refuses}
