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
        except (UnidentifiedImageError, OSError, ValueError, SyntaxError,   # (PIL: bad chunk)
                Image.DecompressionBombError, Image.DecompressionBombWarning) as e:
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


# ----------------------------------------------------------------------------- Doppler palettes

DOPPLER_PALETTE_SIZE = 16   # colours per textured object and texture under render.doppler
KMEANS_ITERATIONS = 8       # Lloyd iterations after the median cut


def quantise(colors: np.ndarray, size: int = DOPPLER_PALETTE_SIZE):
    """Colours (..., 3) float64 -> (palette (k, 3) float64, k <= size; index (...) int32).

    A texture with at most `size` distinct colours keeps them exactly (the palette is its
    distinct colours, in a fixed order). Otherwise: a median cut over the distinct colours weighted
    by their texel counts (split the box with the largest count x widest channel range at
    its weighted median, until `size` boxes), then KMEANS_ITERATIONS Lloyd iterations in
    linear RGB; every texel takes its nearest palette colour. Deterministic: no random
    start, ties resolved by index. Palette colours are means of texel colours, so they lie
    in the texels' range."""
    flat = np.ascontiguousarray(np.asarray(colors, np.float64).reshape(-1, 3))
    shape = np.shape(colors)[:-1]
    # distinct colours by their bytes (3x faster than np.unique(axis=0); a fixed order)
    keys, inverse, counts = np.unique(flat.view(np.dtype((np.void, 24))).ravel(),
                                      return_inverse=True, return_counts=True)
    uniq = keys.view(np.float64).reshape(-1, 3)
    inverse = np.asarray(inverse).ravel()
    if len(uniq) <= size:
        return uniq, inverse.astype(np.int32).reshape(shape)
    weights = counts.astype(np.float64)
    boxes = [np.arange(len(uniq))]
    while len(boxes) < size:
        score = [weights[b].sum() * np.ptp(uniq[b], axis=0).max() if len(b) > 1 else -1.0
                 for b in boxes]
        k = int(np.argmax(score))
        if score[k] <= 0.0:
            break
        box = boxes.pop(k)
        channel = int(np.argmax(np.ptp(uniq[box], axis=0)))
        order = box[np.argsort(uniq[box, channel], kind="stable")]
        cum = np.cumsum(weights[order])
        cut = int(np.clip(np.searchsorted(cum, 0.5 * cum[-1]) + 1, 1, len(order) - 1))
        boxes[k:k] = [order[:cut], order[cut:]]
    palette = np.array([np.average(uniq[b], axis=0, weights=weights[b]) for b in boxes])

    def nearest(p, fast=False):                   # in blocks: memory stays small
        out = np.empty(len(uniq), np.int64)
        for s in range(0, len(uniq), 1 << 15):
            u = uniq[s:s + (1 << 15)]
            if fast:                              # |p|^2 - 2 u.p: the Lloyd iterations
                d = (p * p).sum(1)[None, :] - 2.0 * (u @ p.T)
            else:                                 # exact squared distances: the answer
                d = ((u[:, None, :] - p[None]) ** 2).sum(-1)
            out[s:s + len(u)] = np.argmin(d, axis=1)
        return out

    for _ in range(KMEANS_ITERATIONS):
        label = nearest(palette, fast=True)
        sums = np.zeros_like(palette)
        np.add.at(sums, label, uniq * weights[:, None])
        total = np.bincount(label, weights, minlength=len(palette))
        keep = total > 0
        palette = sums[keep] / total[keep, None]
    label = nearest(palette)
    used = np.unique(label)                       # drop colours no texel takes
    remap = np.full(len(palette), -1, np.int64)
    remap[used] = np.arange(len(used))
    palette = np.clip(palette[used], 0.0, 1.0)
    return palette, remap[label][inverse].astype(np.int32).reshape(shape)


class DopplerPalettes:
    """Quantised reflectances of the textured and base-coloured triangles for Doppler shading
    (docs/doppler.md, "Textures"): both renderers read these same palette colours.

    colors (P, 3) float64: every palette colour (color x factor x texel, quantised), in the
    order of the maps; row_map (K,) int32: per TriShading row the index of its map, -1 where
    the row has neither texture nor factor (the object's own colour); maps: per distinct
    (object colour, factor, texture) one (H, W) int32 array of indices into colors, row 0
    the image's top (a 1 x 1 map for a factor without texture)."""

    def __init__(self, colors, row_map, maps):
        self.colors, self.row_map, self.maps = colors, row_map, maps

    def __len__(self) -> int:
        return len(self.maps)

    def key(self) -> bytes:
        return self.colors.tobytes()


def doppler_palettes(scene, geometry, size: int = DOPPLER_PALETTE_SIZE) -> DopplerPalettes:
    """The DopplerPalettes of a scene's geometry (cached on it per object colours)."""
    colors = tuple(tuple(float(v) for v in o.material.color) for o in scene.objects)
    cache = geometry.__dict__.setdefault("_doppler_palettes", {})
    hit = cache.get((colors, size))
    if hit is not None:
        return hit
    k = len(geometry.texture)
    row_obj = np.zeros(k, np.int64)
    rows = geometry.shading_index
    mask = rows >= 0
    row_obj[rows[mask]] = geometry.obj_index[mask]
    row_map = np.full(k, -1, np.int32)
    active = (geometry.texture >= 0) | np.any(geometry.factor != 1.0, axis=1)
    palette_parts, maps, count = [], [], 0
    act = np.nonzero(active)[0]
    if len(act):
        keys = np.concatenate([row_obj[act, None],
                               geometry.factor[act].view(np.int32).astype(np.int64),
                               geometry.texture[act, None].astype(np.int64)], axis=1)
        combos, which = np.unique(keys, axis=0, return_inverse=True)
        row_map[act] = np.asarray(which).ravel()
        for key in combos:
            factor = key[1:4].astype(np.int32).view(np.float32).astype(np.float64)
            base = np.asarray(colors[int(key[0])], np.float64) * factor
            if key[4] >= 0:
                texels = base * geometry.textures[int(key[4])].astype(np.float64)
            else:
                texels = base.reshape(1, 1, 3)
            palette, index = quantise(texels, size)
            maps.append((index + count).astype(np.int32))
            palette_parts.append(palette)
            count += len(palette)
    out = DopplerPalettes(np.concatenate(palette_parts) if palette_parts else np.zeros((0, 3)),
                          row_map, maps)
    cache[(colors, size)] = out
    return out
