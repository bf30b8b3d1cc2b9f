"""Camera samples: imaging times over the shutter and sub-pixel positions.

Imaging times come from tbuffer.camera.exposure_times and the sub-pixel positions of an
imaging time from tbuffer.camera.subpixel_offsets (prepared.subpixel), as the T-Buffer's, so both
renderers expose at the same instants through the same points. With spp = 1 every ray goes
through the pixel centre (as the T-Buffer's). With spp > 1 the positions are a Hammersley
set of spp points in the unit square, shifted per imaging time by a random toroidal offset
(Cranley-Patterson rotation): stratified, and deterministic given camera.seed.
"""
from __future__ import annotations

import numpy as np


def pixel_positions(width: int, height: int, offset) -> tuple[np.ndarray, np.ndarray]:
    """Continuous pixel coordinates (x, y), each (H, W) float64, of one sample per pixel at
    `offset` (x, y) inside every pixel (one row of prepared.subpixel)."""
    y, x = np.mgrid[0:height, 0:width].astype(np.float64)
    ox, oy = offset
    return x + ox, y + oy
