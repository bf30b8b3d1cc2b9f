"""Stage 1: setup per imaging event (pairs with the View/FrameView structs of cl/tb_types.h).

Packs the camera, the imaging event (x_from, t_from) as seen in every frame, and the lights
into flat float32 rows of 16 bytes, the layout of the OpenCL structs.
"""
from __future__ import annotations

import numpy as np

from ..camera import CameraBasis
from ..relativity import boost_matrix, gamma_of, object_from_camera
from ..scene import Scene

VIEW_ROWS = 12        # float4/int4 members of View
FRAME_ROWS = 9        # ... of FrameView
LIGHT_ROWS = 3        # ... of LightData
TILE_W = 16           # tile width: raster.cl works on float16 rows


def tiles(pixels: int, tile: int) -> int:
    return (pixels + tile - 1) // tile


def pack_view(basis: CameraBasis, t_from: float, triangles: int, tile_height: int,
              c: float = 1.0, ambient: float = 0.0, background=(0.0, 0.0, 0.0), lights: int = 0,
              frames: int = 1, lambert: bool = True) -> np.ndarray:
    """View struct for one imaging event, as (VIEW_ROWS * 4,) float32 (int rows bit-cast)."""
    rows = np.zeros((VIEW_ROWS, 4), np.float32)
    rows[0, :3], rows[1, :3], rows[2, :3] = basis.p00, basis.px, basis.py
    rows[3, :3], rows[4, :3], rows[5, :3] = basis.forward, basis.right, basis.up
    rows[6] = [*basis.position, t_from]
    rows[11] = np.array([*basis.position, t_from]) - rows[6].astype(np.float64)
    rows[7] = [basis.tan_half_fov * basis.aspect, basis.tan_half_fov, c, ambient]
    rows[8, :3] = background
    ints = rows.view(np.int32)
    ints[9] = [basis.width, basis.height, tiles(basis.width, TILE_W), tiles(basis.height, tile_height)]
    ints[10] = [lights, frames, 1 if lambert else 0, triangles]
    return rows.ravel()


def pack_scene_view(basis: CameraBasis, scene: Scene, triangles: int, t_from: float,
                    tile_height: int) -> np.ndarray:
    return pack_view(basis, t_from, triangles, tile_height, scene.c, scene.render.ambient,
                     scene.render.background, len(scene.lights), len(scene.frames),
                     scene.render.shading == "lambert")


def pack_frames(betas, x_from, t_from: float, c: float = 1.0, enabled=None) -> np.ndarray:
    """FrameView per frame (velocities `betas` (F, 3) relative to the rendering frame): the
    imaging event (x_from, t_from) in that frame and its boost. Frames with enabled[f] False
    are left out of the render. Returns (F * 24,) float32."""
    out = np.zeros((len(betas), FRAME_ROWS, 4), np.float32)
    for i, beta in enumerate(np.asarray(betas, np.float64)):
        x_from_object, t_from_object = object_from_camera(x_from, t_from, beta, c)
        speed = float(np.linalg.norm(beta))
        g = gamma_of(beta)
        out[i, 0] = [*x_from_object, t_from_object]
        out[i, 6] = np.array([*x_from_object, t_from_object]) - out[i, 0].astype(np.float64)
        out[i, 7, :3] = beta
        out[i, 8, :3] = beta - out[i, 7, :3].astype(np.float64)
        out[i, 1:4, :3] = boost_matrix(beta)
        out[i, 4] = [*(g * beta), g]
        out[i, 5] = [*(beta / speed if speed > 0 else np.zeros(3)), speed]
        if enabled is not None and not enabled[i]:
            out[i, 5, 3] = -1.0
    return out.ravel()


def pack_scene_frames(scene: Scene, basis: CameraBasis, t_from: float) -> np.ndarray:
    return pack_frames([f.beta for f in scene.frames], basis.position, t_from, scene.c)


def pack_lights(scene: Scene, light_rgb, spectral_rows=None) -> np.ndarray:
    """LightData per light (at least one row so the buffer is never empty).

    spectral_rows (L, 2): (scale k, spectrum index) per light for Doppler shading
    (DopplerTables.light_rows); zeros without."""
    out = np.zeros((max(len(scene.lights), 1), LIGHT_ROWS, 4), np.float32)
    for i, light in enumerate(scene.lights):
        out[i, 0] = [*light.position, scene.frame_index(light.frame)]
        out[i, 1, :3] = light_rgb(light)
        if spectral_rows is not None:
            out[i, 2, :2] = spectral_rows[i]
    return out.ravel()
