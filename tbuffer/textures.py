"""Colour textures of objects (`texture = "FILE"`, docs/scenes.md): files -> linear RGB.

PNG and JPEG hold sRGB-encoded 8-bit (or 16-bit PNG) values: decoded to linear with the
sRGB transfer function of IEC 61966-2-1, c <= 0.04045 ? c / 12.92 : ((c + 0.055) / 1.055)^2.4
(`srgb_to_linear`). EXR holds linear values already (its R, G, B channels). A texel is a
reflectance that multiplies the object's `color`, so each must lie in [0, 1]. Alpha is
ignored; a grey image is used on all three channels.

Texture coordinates (u, v) follow OBJ: u = 0 at the image's left column, v = 0 at its
bottom row, one copy of the image per unit square (wrap mode repeat). Each renderer samples
bilinearly between texel centres (its own code; the formula is in docs/scenes.md).
"""
from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np

from .errors import SceneError, TBufferError

MAX_TEXELS = 1 << 26        # 64 Mi texels (1 GiB as float4): beyond that, an error


def srgb_to_linear(c: np.ndarray) -> np.ndarray:
    """sRGB-encoded values in [0, 1] -> linear (IEC 61966-2-1), float64."""
    c = np.asarray(c, np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def load_texture(path) -> np.ndarray:
    """The texture file `path` as (H, W, 3) float32 linear RGB, row 0 the image's top row.
    Bad files raise SceneError with one line (missing, unreadable, empty, not finite or
    outside [0, 1]). The array is read-only: files are cached while unchanged."""
    path = Path(path)
    if not path.is_file():
        raise SceneError(f"texture file not found: {path}")
    stat = path.stat()
    return _load(str(path.resolve()), stat.st_mtime_ns, stat.st_size)


@lru_cache(maxsize=16)
def _load(path: str, mtime_ns: int, size: int) -> np.ndarray:
    if path.lower().endswith(".exr"):
        from .image import read_exr
        try:
            rgb = read_exr(path).rgb.astype(np.float64)
        except TBufferError as e:
            raise SceneError(f"cannot read texture {e}") from None
    else:
        import warnings
        from PIL import Image, UnidentifiedImageError
        try:
            with warnings.catch_warnings():      # over PIL's pixel limit: an error here
                warnings.simplefilter("error", Image.DecompressionBombWarning)
                im = Image.open(path)
            with im:
                if im.size[0] * im.size[1] > MAX_TEXELS:       # before decoding it
                    raise SceneError(f"texture {path} is {im.size[0]}x{im.size[1]}: more "
                                     f"than {MAX_TEXELS} texels")
                im.load()
                if im.format not in ("PNG", "JPEG"):
                    raise SceneError(f"texture {path}: {im.format} image; textures are PNG, "
                                     "JPEG or EXR")
                if im.mode in ("I;16", "I;16B", "I;16L", "I"):     # 16-bit grey PNG
                    grey = np.asarray(im, np.float64) / 65535.0
                    encoded = np.repeat(grey[..., None], 3, axis=2)
                else:
                    encoded = np.asarray(im.convert("RGB"), np.float64) / 255.0
        except SceneError:
            raise
        except (UnidentifiedImageError, OSError, ValueError, Image.DecompressionBombError,
                Image.DecompressionBombWarning) as e:
            raise SceneError(f"cannot read texture {path}: {e}") from None
        rgb = srgb_to_linear(encoded)
    return _checked(rgb, path)


def texture_from_image(image, what: str) -> np.ndarray:
    """A decoded PIL image holding sRGB-encoded colours (a glTF baseColorTexture) -> (H, W, 3)
    float32 linear RGB, checked as load_texture's."""
    encoded = np.asarray(image.convert("RGB"), np.float64) / 255.0
    return _checked(srgb_to_linear(encoded), what)


def _checked(rgb: np.ndarray, path) -> np.ndarray:
    if rgb.ndim != 3 or rgb.shape[0] == 0 or rgb.shape[1] == 0:
        raise SceneError(f"texture {path} has no texels")
    if rgb.shape[0] * rgb.shape[1] > MAX_TEXELS:
        raise SceneError(f"texture {path} is {rgb.shape[1]}x{rgb.shape[0]}: more than "
                         f"{MAX_TEXELS} texels")
    if not np.all(np.isfinite(rgb)):
        raise SceneError(f"texture {path} has NaN or infinite texels")
    if rgb.min() < 0.0 or rgb.max() > 1.0:
        raise SceneError(f"texture {path}: texels are reflectances and must lie in [0, 1] "
                         f"(found {rgb.min():.4g} .. {rgb.max():.4g})")
    out = rgb.astype(np.float32)
    out.setflags(write=False)
    return out
