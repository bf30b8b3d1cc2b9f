"""Stage 1: setup per imaging event (pairs with the View/FrameView structs of cl/tb_types.h).

Packs the camera, the imaging event (x_from, t_from) as seen in every frame, and the lights
into records of the structs' numpy dtypes (tbuffer/pipeline/layouts.py), filled by name,
from the fields of the prepared scene (tbuffer/prepared.py).
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np

from ..camera import CameraBasis
from ..relativity import (FrameMotions, boost_matrix, event_offset, frame_motions, gamma_of,
                          object_from_camera)
from ..scene import Scene
from .constants import TILE_W
from .opencl import BUILD_FLAGS   # (the device probe builds with them too)
from .layouts import FRAME_VIEW, LIGHT_DATA, VIEW, records

# The per-frame stages' kernels, built as one program: one PoCL cache load instead of four
# at Renderer() (one-shot renders pay it). Their files stay one stage each.
PIPELINE = ("clusters.cl", "triangles.cl", "binning.cl", "raster.cl")


def pipeline_kernel(programs, name: str, tile_height: int):
    """Kernel `name` of the per-frame stages' program for tiles of TILE_W x tile_height."""
    # correctly rounded division: the one-pixel path (scalar) and raster (float16) must
    # compute the same key for the same pixel on any device
    # (TILE_W and CHUNK are cl/tb_types.h's; the tile height is the Renderer's)
    return programs.kernel(PIPELINE, name, flags=BUILD_FLAGS, TILE_H=tile_height)


def tiles(pixels: int, tile: int) -> int:
    return (pixels + tile - 1) // tile


def pack_view(basis: CameraBasis, t_from: float, triangles: int, tile_height: int,
              c: float = 1.0, ambient: float = 0.0, background=(0.0, 0.0, 0.0), lights: int = 0,
              frames: int = 1, lambert: bool = True, pixel_offset=(0.5, 0.5)) -> np.ndarray:
    """View struct for one imaging event: one record of layouts.VIEW. pixel_offset: where in
    each pixel the sample lies ((0, 0) its top-left corner; the centre by default): the pixel
    grid p(x, y) = p00 + x px + y py is shifted by it (tbuffer.camera.subpixel_offsets)."""
    return view_at(view_template(basis, triangles, tile_height, c, ambient, background, lights,
                                 frames, lambert, pixel_offset), basis, t_from)


def view_template(basis: CameraBasis, triangles: int, tile_height: int, c: float = 1.0,
                  ambient: float = 0.0, background=(0.0, 0.0, 0.0), lights: int = 0,
                  frames: int = 1, lambert: bool = True, pixel_offset=(0.5, 0.5)) -> np.ndarray:
    """pack_view's record without the imaging event (view_at fills it): the members that
    do not change between the frames of an animation, packed once per prepared scene."""
    out = records(VIEW)
    v = out[0]
    ox, oy = pixel_offset[0] - 0.5, pixel_offset[1] - 0.5
    p00 = basis.p00 + ox * basis.px + oy * basis.py if ox or oy else basis.p00
    v["p00"][:3], v["px"][:3], v["py"][:3] = p00, basis.px, basis.py
    v["sample"][:2] = pixel_offset
    v["forward"][:3], v["right"][:3], v["up"][:3] = basis.forward, basis.right, basis.up
    v["tan_half_fov_x"] = basis.tan_half_fov * basis.aspect
    v["tan_half_fov_y"] = basis.tan_half_fov
    v["c"], v["ambient"] = c, ambient
    v["background"][:3] = background
    v["width"], v["height"] = basis.width, basis.height
    v["tiles_x"], v["tiles_y"] = tiles(basis.width, TILE_W), tiles(basis.height, tile_height)
    v["lights"], v["frames"] = lights, frames
    v["shading"] = 1 if lambert else 0
    v["triangles"] = triangles
    return out


def view_at(template: np.ndarray, basis: CameraBasis, t_from: float) -> np.ndarray:
    """A copy of view_template's record with the imaging event (the camera's position,
    t_from) as float32 and the float32 residual."""
    out = copy_records(template)
    event = np.empty((1, 4))
    event[0, :3], event[0, 3] = basis.position, t_from
    _put_events(out, event)
    return out


def copy_records(records_: np.ndarray) -> np.ndarray:
    """A writable copy of 1-D records, byte for byte (numpy copies a structured array
    field by field: ~35 us for a View record, against ~2 us for its bytes)."""
    return np.frombuffer(bytearray(records_.tobytes()), records_.dtype)


def _put_events(out: np.ndarray, event: np.ndarray) -> None:
    """Records `out`'s x_from, the events (len(out), 4) float64 as float32, and x_from_lo,
    the float32 residuals, written as the records' float32 words (x_from_lo follows x_from
    in cl/tb_types.h: one slice each; a record's fields by name cost several numpy calls)."""
    words = out.view(np.float32).reshape(len(out), -1)
    at = _EVENT_WORD[out.dtype]
    hi = event.astype(np.float32)
    words[:, at:at + 4] = hi
    words[:, at + 4:at + 8] = event - hi.astype(np.float64)


def _event_word(dtype: np.dtype) -> int:
    """The float32 word of a View or FrameView record where x_from starts."""
    at, after = dtype.fields["x_from"][1], dtype.fields["x_from_lo"][1]
    assert after == at + 16 and at % 4 == 0 and dtype.itemsize % 4 == 0, dtype
    return at // 4


_EVENT_WORD = {VIEW: _event_word(VIEW), FRAME_VIEW: _event_word(FRAME_VIEW)}


def frame_events(betas, x_from, t_from: float, c: float = 1.0, origins=None,
                 terms=None) -> np.ndarray:
    """(F, 4) float64: the imaging event (x_from, t_from) in each frame's rest coordinates
    (velocities `betas` (F, 3), origins as pack_frames'; or betas a FrameMotions). A frame's
    renderer computes them once and gives them to pack_frames and to the range check
    (checks.check_frame_range's camera_extents). terms: relativity.boost_terms of x_from,
    the frames' velocities, c and origins (PreparedScene.camera_boost), from a renderer
    whose camera renders many imaging times: only the time's part is computed then."""
    m = betas if isinstance(betas, FrameMotions) else frame_motions(betas, origins)
    event = np.empty((len(m.betas), 4))
    # every frame in one call (the numbers of a call per frame: relativity's row form)
    event[:, :3], event[:, 3] = object_from_camera(x_from, t_from, m.betas, c, m.origins,
                                                   m.origin_times, terms=terms)
    return event


def pack_frames(betas, x_from, t_from: float, c: float = 1.0, enabled=None,
                origins=None, template=None, events=None) -> np.ndarray:
    """FrameView per frame (velocities `betas` (F, 3) relative to the rendering frame): the
    imaging event (x_from, t_from) in that frame's rest coordinates and its boost. origins:
    None (every frame coincides with the rendering frame at 0, 0) or one (origin (3,),
    origin_time) per frame, the frame's origin event (docs/scenes.md). Frames with enabled[f]
    False are left out of the render. template: frames_template(betas, c, origins), kept
    by a caller that packs the same frames at many imaging times (an animation). events:
    frame_events of these arguments, where the caller has them. Returns F records of
    layouts.FRAME_VIEW."""
    betas = np.asarray(betas, np.float64)
    if origins is None:
        origins = [(None, 0.0)] * len(betas)
    out = copy_records(frames_template(betas, c, origins) if template is None else template)
    event = frame_events(betas, x_from, t_from, c, origins) if events is None else events
    _put_events(out, event)
    if enabled is not None:
        out["bhat"][~np.asarray(enabled, bool), 3] = -1.0
    return out


def frames_template(betas, c: float = 1.0, origins=None) -> np.ndarray:
    """pack_frames' records with the members that depend on the frames alone filled, not
    on the imaging event (_frame_boost per frame)."""
    betas = np.asarray(betas, np.float64)
    out = records(FRAME_VIEW, len(betas))
    for i, (beta, (origin, origin_time)) in enumerate(
            zip(betas, origins or [(None, 0.0)] * len(betas))):
        out[i] = _frame_boost(tuple(beta.tolist()), float(c),
                              None if origin is None else tuple(np.ravel(origin).tolist()),
                              float(origin_time))
    return out


@lru_cache(maxsize=256)
def _frame_boost(beta: tuple, c: float, origin, origin_time: float) -> np.void:
    """A FrameView with the members that depend on the frame alone, not on the imaging
    event, filled (offset, beta_hi/lo, a0-a2, gbeta, bhat; kept: a frame's velocity rarely
    changes between frames)."""
    rec = records(FRAME_VIEW)[0]
    b = np.asarray(beta, np.float64)
    rec["offset"] = event_offset(b, c, None if origin is None else np.asarray(origin), origin_time)
    speed = float(np.linalg.norm(b))
    g = gamma_of(b)
    rec["beta_hi"][:3] = b
    rec["beta_lo"][:3] = b - rec["beta_hi"][:3].astype(np.float64)
    rec["a0"][:3], rec["a1"][:3], rec["a2"][:3] = boost_matrix(b)
    rec["gbeta"] = [*(g * b), g]
    rec["bhat"] = [*(b / speed if speed > 0 else np.zeros(3)), speed]
    return rec


def pack_scene_frames(scene: Scene, basis: CameraBasis, t_from: float) -> np.ndarray:
    return pack_frames([f.beta for f in scene.frames], basis.position, t_from, scene.c,
                       origins=[(f.origin, f.origin_time) for f in scene.frames])


def pack_lights(position, frame, rgb, spectral_rows=None) -> np.ndarray:
    """LightData records, one per light (at least one so the buffer is never empty): position
    (L, 3) in the light's frame, frame (L,) its index, rgb (L, 3) its intensity
    (tbuffer.prepared.PreparedLights).

    spectral_rows (L, 2): (scale k, spectrum index) per light for Doppler shading
    (DopplerTables.light_rows); zeros without."""
    n = len(frame)
    out = records(LIGHT_DATA, max(n, 1))
    out["position"][:n, :3] = position
    out["position"][:n, 3] = frame
    out["intensity"][:n, :3] = rgb
    if spectral_rows is not None and n:
        out["spectrum_scale"][:n] = np.asarray(spectral_rows)[:, 0]
        out["spectrum_index"][:n] = np.asarray(spectral_rows)[:, 1]
    return out
