"""Light colours: an RGB intensity, or a scalar times a blackbody's colour."""
from __future__ import annotations

from functools import lru_cache

import numpy as np

from .scene import Light


@lru_cache(maxsize=256)
def blackbody_rgb(kelvin: float) -> np.ndarray:
    """Linear Rec.709 colour of a Planck radiator at `kelvin`, scaled to luminance Y = 1
    (colour-science's, kept on disk by spectral.colour_data)."""
    from .spectral import colour_data

    def compute():
        import warnings
        import colour
        sd = colour.sd_blackbody(kelvin, colour.SpectralShape(360, 830, 1))
        with warnings.catch_warnings():     # colour's note that it trims 780-830 nm to the CMFs'
            warnings.simplefilter("ignore", colour.utilities.ColourRuntimeWarning)
            xyz = colour.sd_to_XYZ(sd, method="Integration")
        xyz = xyz / xyz[1]
        return colour.XYZ_to_RGB(xyz, "sRGB", apply_cctf_encoding=False)
    return colour_data(f"blackbody_rgb {float(kelvin).hex()}", compute)


def light_rgb(light: Light) -> np.ndarray:
    """(3,) linear RGB radiant intensity of a point light at rest in its frame."""
    if light.blackbody is None:
        return np.asarray(light.intensity, np.float64)
    return float(light.intensity[0]) * blackbody_rgb(float(light.blackbody))
