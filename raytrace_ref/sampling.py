"""Camera samples: imaging times over the shutter and sub-pixel positions.

Imaging times come from tbuffer.camera.imaging_times and the sub-pixel positions of an
imaging time from tbuffer.camera.subpixel_offsets, the functions the T-Buffer uses, so both
renderers expose at the same instants through the same points. With spp = 1 every ray goes
through the pixel centre (as the T-Buffer's). With spp > 1 the positions are a Hammersley
set of spp points in the unit square, shifted per imaging time by a random toroidal offset
(Cranley-Patterson rotation): stratified, and deterministic given camera.seed.
"""
from __future__ import annotations

import numpy as np

from tbuffer.camera import subpixel_offsets


def pixel_positions(camera, spp: int, time_index: int, sample: int) -> tuple[np.ndarray, np.ndarray]:
    """Continuous pixel coordinates (x, y), each (H, W) float64, of one sample per pixel."""
    h, w = camera.height, camera.width
    y, x = np.mgrid[0:h, 0:w].astype(np.float64)
    ox, oy = subpixel_offsets(camera, spp, time_index)[sample]
    return x + ox, y + oy
