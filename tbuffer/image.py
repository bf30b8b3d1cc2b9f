"""Rendered images: the channels of docs/conventions.md ("Outputs: EXR channels"), EXR through OpenEXR, PNG previews.

Every file is written to a temporary name in the target folder and renamed, so no partial
file ever carries the final name.
"""
from __future__ import annotations

import functools
import json
import os
import secrets
import struct
import zlib
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import TBufferError

BACKGROUND_ID = np.uint32(2**32 - 1)
CORE_CHANNELS = ("R", "G", "B", "T", "Z", "ID", "OBJ")
OUTPUT_TYPES = (".exr", ".png")
# OpenEXR's lossless compressions (PXR24, B44 and DWA round float32 data: never used here).
# zstd at level 1 in strips is the cheapest to write, cheaper than none (the measurements:
# bench/README.md); it needs OpenEXR 3.5 or later to read, so single images keep zip, which
# every reader knows.
EXR_COMPRESSIONS = ("none", "rle", "zips", "zip", "piz", "zstd")
EXR_COMPRESSION = "zip"
EXR_ZSTD_LEVEL = 1               # libzstd level of every zstd EXR tbuffer writes (1 .. 22)
# zstd EXRs are stored as strips: tiles as wide as the image, EXR_ZSTD_STRIP rows high.
# The scan-line layout compresses each row by itself; 8-row strips cost less CPU and fewer
# bytes, their codec buffers staying within a core's L2, and read the same. Narrower ones
# cost more (per-strip overheads): the height is fixed.
EXR_ZSTD_STRIP = 8
PNG_COMPRESSION = 6              # zlib level of single PNGs (batch: 1); 0 none .. 9 smallest


@dataclass
class Image:
    """A rendered frame. H x W pixels, row 0 at the top.

    rgb (H, W, 3) float32 linear Rec.709; t (H, W) float32 S emission time (-inf: nothing);
    z (H, W) float32 S-distance s (+inf: nothing); prim_id, obj_id (H, W) uint32
    (2^32-1: background). extra: further float32 (H, W) channels by name (e.g. 'D').
    timings: seconds per stage; info: anything else worth saving (device, counts).
    """
    rgb: np.ndarray
    t: np.ndarray
    z: np.ndarray
    prim_id: np.ndarray
    obj_id: np.ndarray
    timings: dict = field(default_factory=dict)
    info: dict = field(default_factory=dict)
    extra: dict = field(default_factory=dict)
    # 8-bit previews the renderer made with the frame (Renderer.render(preview=...)), by
    # preview_key: what preview() and save() of a .png then use
    previews: dict = field(default_factory=dict)

    @property
    def height(self) -> int:
        return self.rgb.shape[0]

    @property
    def width(self) -> int:
        return self.rgb.shape[1]

    @property
    def covered(self) -> np.ndarray:
        """(H, W) bool: pixels where something is visible."""
        return self.prim_id != BACKGROUND_ID

    def channels(self) -> dict[str, np.ndarray]:
        ch = {"R": self.rgb[..., 0], "G": self.rgb[..., 1], "B": self.rgb[..., 2],
              "T": self.t, "Z": self.z, "ID": self.prim_id, "OBJ": self.obj_id}
        ch.update(self.extra)
        return {k: np.ascontiguousarray(v) for k, v in ch.items()}

    def exr_planes(self) -> dict[str, np.ndarray]:
        """channels() for write_exr without copying R, G and B out of rgb: OpenEXR writes an
        (H, W, 3) array named "RGB" as the channels R, G and B (the same file, byte for
        byte, ~1 ms less per 512x512 frame)."""
        planes = {"RGB": self.rgb, "T": self.t, "Z": self.z, "ID": self.prim_id,
                  "OBJ": self.obj_id, **self.extra}
        return {k: np.ascontiguousarray(v) for k, v in planes.items()}

    def preview_settings(self) -> tuple:
        """(exposure, tonemap) of the PNG that `tbuffer render|raytrace -o x.png` writes for
        this image: auto exposure and Reinhard where the searchlight effect is on (both
        renderers record it in info["doppler"]), else exposure 0 and clipping."""
        searchlight = bool((self.info.get("doppler") or {}).get("searchlight"))
        return ("auto", "reinhard") if searchlight else (0.0, "clip")

    def png(self, exposure: float | str | None = None, tonemap: str | None = None) -> bytes:
        """The PNG preview as bytes (preview_settings unless given)."""
        e, t = self.preview_settings()
        return png_bytes(preview_rgb8(self.rgb, e if exposure is None else exposure,
                                      tonemap or t))

    def _repr_png_(self) -> bytes:
        """Jupyter's rich display: the pixels of `tbuffer render SCENE -o x.png`."""
        return self.png()

    def show(self, *channels: str, **options):
        """The named channels side by side, each with its scale ("rgb", "R", "T", "Z", "ID",
        "OBJ", "D", ...; default rgb, T, Z, OBJ): a notebook display (channel_panels,
        which takes the options)."""
        return channel_panels(self, *channels, **options)

    def preview(self, exposure: float | str = 0.0, tonemap: str = "clip") -> np.ndarray:
        """The 8-bit preview (H, W, 3) of rgb: preview_rgb8's pixels, the renderer's own
        where it made them with the frame (previews), else made now."""
        made = self.previews.get(preview_key(exposure, tonemap))
        return made if made is not None else preview_rgb8_fast(self.rgb, exposure, tonemap)

    def save(self, path, exposure: float = 0.0, tonemap: str = "clip",
             exr_compression: str = EXR_COMPRESSION, png_compression: int = PNG_COMPRESSION
             ) -> Path:
        """Write .exr (all channels, linear; exr_compression one of EXR_COMPRESSIONS) or
        .png (tone-mapped preview; png_compression a zlib level 0-9) atomically."""
        path = Path(path)
        suffix = path.suffix.lower()
        if suffix == ".exr":
            write_exr(path, self.exr_planes(), self.info, exr_compression)
        elif suffix == ".png":
            write_png(path, self.preview(exposure, tonemap), png_compression)
        else:
            check_writable(path, OUTPUT_TYPES)
        return path


@contextmanager
def atomic_output(path: Path):
    """Yield a temporary path beside `path`; rename it onto `path` only on success."""
    path = Path(path)
    check_writable(path)
    # created here with mode 0666, which the kernel narrows by the umask as for any new
    # file: mkstemp's 0600 would need a chmod and the umask read (~0.05 ms a file more)
    for _ in range(100):
        tmp = path.parent / f".{path.name}.{secrets.token_hex(4)}{TEMPORARY_PART}{path.suffix}"
        try:
            os.close(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))
            break
        except FileExistsError:
            continue
        except OSError as e:
            raise TBufferError(f"{path}: cannot write there ({e.strerror})") from None
    else:
        raise TBufferError(f"{path}: cannot write there (no free temporary name)")
    try:
        yield tmp
        try:
            os.replace(tmp, path)
        except OSError as e:
            raise TBufferError(f"{path}: cannot write there ({e.strerror})") from None
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


TEMPORARY_PART = ".part"      # atomic_output's temporary: .NAME.XXXXXXXX.partSUFFIX


def temporary_of(name: str) -> str | None:
    """The output name whose atomic_output temporary file `name` is (.NAME.XXXXXXXX.partSUFFIX:
    8 random characters, no dot among them), else None: what a killed run left."""
    head, dot, suffix = name.rpartition(".")
    stem = head.removesuffix(TEMPORARY_PART)
    if not name.startswith(".") or not dot or stem == head:
        return None
    output, dot, random = stem[1:].rpartition(".")
    if not dot or not random or not output.endswith("." + suffix):
        return None
    return output


def check_writable(path, suffixes=None) -> Path:
    """Raise TBufferError, before any work, when `path` cannot be an output file."""
    path = Path(path)
    if suffixes is not None and path.suffix.lower() not in suffixes:
        raise TBufferError(f"{path}: unknown output type {path.suffix!r} "
                           f"(use {' or '.join(suffixes)})")
    if not path.parent.is_dir():
        what = "is not a folder" if path.parent.exists() else "does not exist"
        raise TBufferError(f"{path}: folder {path.parent} {what}")
    if path.is_dir():
        raise TBufferError(f"{path}: is a folder")
    if not os.access(path.parent, os.W_OK):
        raise TBufferError(f"{path}: folder {path.parent} is not writable")
    return path


def exr_compression(name: str):
    """OpenEXR's constant for one of EXR_COMPRESSIONS; TBufferError for another name, or
    for zstd where the installed OpenEXR predates it."""
    import OpenEXR
    if name not in EXR_COMPRESSIONS:
        raise TBufferError(f"unknown EXR compression {name!r} (use one of "
                           f"{', '.join(EXR_COMPRESSIONS)})")
    value = getattr(OpenEXR, f"{'NO' if name == 'none' else name.upper()}_COMPRESSION", None)
    if value is None:
        raise TBufferError(f"EXR compression {name!r} needs OpenEXR 3.5 or later (installed: "
                           f"{getattr(OpenEXR, '__version__', 'unknown')}); use zip")
    return value


def check_png_compression(level, what: str = "PNG compression") -> int:
    """A zlib level 0-9 for PNG output, else TBufferError."""
    if isinstance(level, bool) or not isinstance(level, int) or not 0 <= level <= 9:
        raise TBufferError(f"{what} must be a zlib level 0-9, got {level!r}")
    return level


@functools.lru_cache(maxsize=None)
def exr_zstd_level() -> int | None:
    """Sets OpenEXR's zstd level to EXR_ZSTD_LEVEL, once a process; returns the level now in
    use, None where the library has no such setting. The Python module has no per-file
    level, so this calls the library's own C function (openexr_base.h), which sets the
    process-wide default that every later zstd write takes. Level 1 halves the CPU time of
    a 512x512 frame against the default 5 (9 ms against 19) for 7% more bytes."""
    import ctypes
    import OpenEXR
    try:
        lib = ctypes.CDLL(OpenEXR.__file__)
        set_level = lib.exr_set_default_zstd_compression_level
        get_level = lib.exr_get_default_zstd_compression_level
    except (OSError, AttributeError):
        return None
    set_level.restype = get_level.restype = None          # both return void
    set_level(ctypes.c_int(EXR_ZSTD_LEVEL))
    level = ctypes.c_int(0)
    get_level(ctypes.byref(level))
    return level.value


def write_exr(path: Path, channels: dict, info: dict | None = None,
              compression: str = EXR_COMPRESSION) -> None:
    """`channels`: name -> (H, W) float32 or uint32 array; "RGB" -> (H, W, 3) is written
    as R, G and B."""
    import OpenEXR
    header = {"compression": exr_compression(compression), "type": OpenEXR.scanlineimage}
    if compression == "zstd":
        exr_zstd_level()
        strip = OpenEXR.TileDescription()
        strip.xSize, strip.ySize = next(iter(channels.values())).shape[1], EXR_ZSTD_STRIP
        header |= {"type": OpenEXR.tiledimage, "tiles": strip}
    if info:
        header["tbuffer_info"] = json.dumps(info, default=str)
    with atomic_output(path) as tmp:
        with OpenEXR.File(header, channels) as f:
            f.write(str(tmp))


@contextmanager
def _quiet_native_output():
    """Silence what the OpenEXR library prints (on fd 1 and 2) while it reads a bad file:
    the user gets our one-line message instead."""
    import sys
    saved = []
    try:
        for stream in (sys.stdout, sys.stderr):
            if stream is not None:
                stream.flush()
        null = os.open(os.devnull, os.O_WRONLY)
        try:
            for fd in (1, 2):
                saved.append((fd, os.dup(fd)))
                os.dup2(null, fd)
        finally:
            os.close(null)
    except (OSError, ValueError):
        pass   # no usable fds (embedded interpreter): let the library print
    try:
        yield
    finally:
        for stream in (sys.stdout, sys.stderr):
            try:
                if stream is not None:
                    stream.flush()
            except (OSError, ValueError):
                pass
        for fd, copy in saved:
            os.dup2(copy, fd)
            os.close(copy)


def read_exr(path) -> Image:
    """Read an EXR written by either renderer (or any EXR with at least R, G, B).

    Channels absent from the file get their "nothing visible" values (T -inf, Z +inf,
    ID/OBJ background); `info["channels"]` lists the channels the file really has, for
    callers (such as `tbuffer diff`) that need one. Bad files raise TBufferError with one
    line: missing, a folder, not an EXR, truncated or corrupt, missing R/G/B, channels of
    different sizes.
    """
    import OpenEXR
    path = Path(path)
    if path.is_dir():
        raise TBufferError(f"{path}: is a folder, not an EXR file")
    if not path.is_file():
        raise TBufferError(f"{path}: no such file")
    try:
        with open(path, "rb") as fh:
            magic = fh.read(4)
    except OSError as e:
        raise TBufferError(f"{path}: cannot read ({e.strerror or e})") from None
    if magic != b"\x76\x2f\x31\x01":
        what = "an empty file" if not magic else "not an OpenEXR file"
        raise TBufferError(f"{path}: {what} (no OpenEXR magic number)")
    try:
        with _quiet_native_output(), OpenEXR.File(str(path), separate_channels=True) as f:
            ch = {k: np.array(v.pixels) for k, v in f.channels().items()}
            # read inside: OpenEXR 3.5 empties the header's attributes when the file closes
            info_text = f.header().get("tbuffer_info")
    except Exception as e:
        raise TBufferError(f"{path}: truncated or corrupt OpenEXR file (OpenEXR: {e})") from None
    missing = [c for c in ("R", "G", "B") if c not in ch]
    if missing:
        raise TBufferError(f"{path}: missing channel(s) {', '.join(missing)}")
    shape = ch["R"].shape
    odd = sorted(k for k, v in ch.items() if v.shape != shape)
    if odd:
        raise TBufferError(f"{path}: channel(s) {', '.join(odd)} differ in size from R "
                           f"({shape[1]}x{shape[0]}); subsampled channels are not supported")
    info = {}
    if info_text is not None:
        try:
            info = json.loads(info_text)
        except (TypeError, ValueError):
            info = {}
    bg = np.full(shape, BACKGROUND_ID, np.uint32)
    return Image(
        rgb=np.stack([ch["R"], ch["G"], ch["B"]], axis=-1).astype(np.float32),
        t=ch.get("T", np.full(shape, -np.inf, np.float32)).astype(np.float32),
        z=ch.get("Z", np.full(shape, np.inf, np.float32)).astype(np.float32),
        prim_id=ch.get("ID", bg).astype(np.uint32),
        obj_id=ch.get("OBJ", bg).astype(np.uint32),
        info=info | {"channels": sorted(ch)},
        extra={k: v for k, v in ch.items() if k not in CORE_CHANNELS})


def srgb_encode(linear: np.ndarray) -> np.ndarray:
    """IEC 61966-2-1 transfer function, input clipped to [0, 1]."""
    x = np.clip(linear, 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


def exposure_stops(rgb: np.ndarray, exposure="auto") -> float:
    """The preview exposure in stops: `exposure` itself when it is a number, or for "auto"
    the one that puts the log-average luminance of the lit pixels (Reinhard et al. 2002's
    key; robust over the many decades of the searchlight effect) at middle grey 0.18.
    Pixels darker than 1e-9 of the brightest are left out of the average (exp underflow
    of far-shifted spectra must not drag it down)."""
    if exposure != "auto":
        return float(exposure)
    rgb = np.nan_to_num(np.asarray(rgb, np.float64), nan=0.0, posinf=0.0, neginf=0.0)
    lum = rgb @ LUMINANCE
    lit = lum[lum > 0]
    if lit.size:
        lit = lit[lit >= 1e-9 * lit.max()]
    key = float(np.exp(np.mean(np.log(lit)))) if lit.size else 1.0
    return float(np.log2(0.18 / key))


LUMINANCE = np.array([0.2126, 0.7152, 0.0722])      # Rec.709 Y from linear RGB


def preview_rgb8(rgb: np.ndarray, exposure: float | str = 0.0, tonemap: str = "clip") -> np.ndarray:
    """Linear RGB (H, W, 3) -> sRGB uint8 for viewing.

    exposure: stops (a factor 2^exposure), or "auto" (see exposure_stops). tonemap: "clip"
    (plain clipping) or "reinhard" (L/(1+L) on luminance, for the many decades the
    searchlight effect spans). EXR output is never scaled."""
    if tonemap not in ("clip", "reinhard"):
        raise TBufferError(f"unknown tone map {tonemap!r} (clip or reinhard)")
    scale = 2.0 ** exposure_stops(rgb, exposure)
    rgb = np.nan_to_num(np.asarray(rgb, np.float64), nan=0.0, posinf=0.0, neginf=0.0)
    rgb = rgb * scale
    if tonemap == "reinhard":
        lum = rgb @ LUMINANCE
        with np.errstate(invalid="ignore", divide="ignore"):
            factor = np.where(lum > 0, 1.0 / (1.0 + lum), 1.0)
        rgb = rgb * factor[..., None]
    return np.round(srgb_encode(rgb) * 255.0).astype(np.uint8)


def preview_rgb8_fast(rgb: np.ndarray, exposure: float | str = 0.0,
                      tonemap: str = "clip", jit: bool = False) -> np.ndarray:
    """preview_rgb8, bit for bit, in a few ms at 512 x 512 instead of ~20 (the viewer's frames).

    With the clip tone map each channel's 8-bit value is a non-decreasing function of its
    float32 value alone, so one table over the top 16 bits of the float (sign, exponent and 7
    mantissa bits) gives the value at the start of each bucket of floats and the one float of
    the bucket, if any, where the value steps up by one (a bucket spans less than one step).
    Other tone maps and other dtypes, and exposures where a bucket spans more, take
    preview_rgb8 itself. jit: look the table up in one numba loop (~1 ms instead of ~6 at
    512 x 512; for a long-lived process such as the viewer: the first call imports numba)."""
    rgb = np.ascontiguousarray(rgb)
    if tonemap != "clip" or rgb.dtype != np.float32:
        return preview_rgb8(rgb, exposure, tonemap)
    table = _preview_table(exposure_stops(rgb, exposure))
    if table is None:
        return preview_rgb8(rgb, exposure, tonemap)
    start, step = table
    if jit:
        out = np.empty(rgb.shape, np.uint8)
        _preview_lookup_jit()(rgb.reshape(-1), start, step, out.reshape(-1))
        return out
    flat = rgb.reshape(-1)
    out = np.empty(flat.shape, np.uint8)
    # in slices of PREVIEW_SLICE values through small buffers: whole-image temporaries (the
    # buckets as intp, 6 MB at 512x512) cost a page fault per 4 kB whenever the allocator
    # has handed their memory back: 9-13 ms a frame against 3 when it had not (alternating
    # runs); the slices take 3-4.6 ms either way
    n = max(1, min(PREVIEW_SLICE, flat.size))
    bucket, threshold, up = np.empty(n, np.intp), np.empty(n, np.float32), np.empty(n, bool)
    for a in range(0, flat.size, n):
        b = min(a + n, flat.size)
        m = b - a
        np.right_shift(flat[a:b].view(np.uint32), 16, out=bucket[:m], casting="unsafe")
        # take() is fastest with intp, and with mode "clip" (no bounds check: every bucket
        # is a top-16-bit value, within the 2^16 entries; 2.4 against 3-4 ms at 512x512)
        start.take(bucket[:m], out=out[a:b], mode="clip")
        step.take(bucket[:m], out=threshold[:m], mode="clip")
        np.greater_equal(flat[a:b], threshold[:m], out=up[:m])
        out[a:b] += up[:m]
    return out.reshape(rgb.shape)


PREVIEW_SLICE = 16384            # preview_rgb8_fast's slice: its buffers ~0.2 MB, in L2


def preview_key(exposure: float | str, tonemap: str) -> tuple | None:
    """What names a preview whose tables hold for any image (Image.previews): a numeric
    exposure with clipping; None for other settings ("auto" depends on the image)."""
    if tonemap != "clip" or isinstance(exposure, str):
        return None
    return float(exposure), tonemap


def preview_table(exposure: float | str, tonemap: str = "clip"
                  ) -> tuple[np.ndarray, np.ndarray] | None:
    """preview_rgb8_fast's (start, step) tables for these settings where they hold for any
    float32 image (preview_key), for a device to look the preview up (cl/tb_preview.h); else
    None."""
    key = preview_key(exposure, tonemap)
    return None if key is None else _preview_table(key[0])


@functools.cache
def _preview_lookup_jit():
    """preview_rgb8_fast's two table lookups, one pass over the floats (numba, compiled once
    and cached on disk)."""
    import numba

    @numba.njit(cache=True, nogil=True)
    def lookup(flat, start, step, out):
        bits = flat.view(np.uint32)
        for i in range(flat.size):
            bucket = bits[i] >> 16
            out[i] = start[bucket] + (flat[i] >= step[bucket])
    return lookup


@functools.lru_cache(maxsize=16)
def _preview_table(stops: float) -> tuple[np.ndarray, np.ndarray] | None:
    """(start uint8, step float32) per top-16-bit bucket of a float32 for preview_rgb8 at
    `stops`; step is NaN (never reached) where the value is constant over the bucket.
    Negative floats, infinities and NaN are buckets of 0, as in preview_rgb8. None where a
    bucket spans more than one 8-bit step (from ~122 stops up, the subnormals' buckets,
    which are evenly spaced, not relative to their value, span several)."""
    def value(bits):
        x = np.asarray(bits, np.uint32).view(np.float32).reshape(-1, 1, 1)
        return preview_rgb8(x, stops, "clip").ravel().astype(np.int64)
    finite = np.arange(0x7F80, dtype=np.uint32)          # the positive finite buckets
    lo_bits, hi_bits = finite << 16, (finite << 16) | 0xFFFF
    first, last = value(lo_bits), value(hi_bits)
    if np.any(last - first > 1):
        return None
    rising = np.nonzero(last > first)[0]
    lo, hi = lo_bits[rising], hi_bits[rising]            # value(lo) = first, value(hi) = first + 1
    while np.any(hi - lo > 1):                           # bisect to the first float that steps up
        mid = lo + (hi - lo) // 2
        up = value(mid) > first[rising]
        hi, lo = np.where(up, mid, hi), np.where(up, lo, mid)
    start = np.zeros(1 << 16, np.uint8)
    start[:len(finite)] = first
    step = np.full(1 << 16, np.nan, np.float32)
    step[rising] = hi.view(np.float32)
    return start, step


def png_bytes(rgb8: np.ndarray, compression: int = PNG_COMPRESSION) -> bytes:
    """uint8 (H, W, 3) -> the contents of an RGB8 PNG: every row with PNG's Up filter (the
    row above subtracted; an encoder that tries every filter on every row costs 2-5x the
    CPU for ~10% fewer bytes), deflated at zlib level `compression` (0-9) by zlib-ng where
    imagecodecs has it (a third to a half of libpng's CPU at levels 1-6, bench/README.md),
    else by zlib. Any PNG reader decodes the same pixels."""
    level = check_png_compression(compression)
    rgb8 = np.asarray(rgb8)
    if rgb8.dtype != np.uint8 or rgb8.ndim != 3 or rgb8.shape[2] != 3:
        raise TBufferError(f"a PNG preview is uint8 (H, W, 3), got {rgb8.dtype} {rgb8.shape}")
    height, width = rgb8.shape[:2]
    rows = rgb8.reshape(height, 3 * width)
    filtered = np.empty((height, 1 + 3 * width), np.uint8)
    filtered[:, 0] = 2                                        # filter type 2: Up
    filtered[:1, 1:] = rows[:1]                               # the row above row 0 is zeros
    np.subtract(rows[1:], rows[:-1], out=filtered[1:, 1:])    # modulo 256, as PNG's
    header = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)   # 8 bits, RGB
    return b"".join((b"\x89PNG\r\n\x1a\n", _png_chunk(b"IHDR", header),
                     _png_chunk(b"IDAT", png_deflate()[1](filtered, level)),
                     _png_chunk(b"IEND", b"")))


def _png_chunk(kind: bytes, body: bytes) -> bytes:
    return b"".join((struct.pack(">I", len(body)), kind, body,
                     struct.pack(">I", zlib.crc32(body, zlib.crc32(kind)))))


@functools.cache
def png_deflate() -> tuple:
    """(name, compress) of PNG's deflate, compress(data, level) giving a zlib stream:
    zlib-ng through imagecodecs, else Python's zlib."""
    try:
        import imagecodecs
        if imagecodecs.ZLIBNG.available:
            return "zlib-ng", lambda data, level: imagecodecs.zlibng_encode(data, level=level)
    except (ImportError, AttributeError):
        pass
    return "zlib", zlib.compress


def write_png(path: Path, rgb8: np.ndarray, compression: int = PNG_COMPRESSION) -> None:
    data = png_bytes(rgb8, compression)
    with atomic_output(path) as tmp:
        tmp.write_bytes(data)


# ----------------------------------------------------------------------------- panels

DEFAULT_CHANNELS = ("rgb", "T", "Z", "OBJ")


class PNG:
    """PNG bytes that a notebook shows (`_repr_png_`); `save(path)` writes them."""

    def __init__(self, data: bytes):
        self.data = data

    def _repr_png_(self) -> bytes:
        return self.data

    def save(self, path) -> Path:
        path = Path(path)
        with atomic_output(path) as tmp:
            tmp.write_bytes(self.data)
        return path


def _id_colours(ids: np.ndarray) -> np.ndarray:
    """uint32 IDs -> distinct RGB in [0, 1] (a multiplicative hash); background black."""
    h = ((ids.astype(np.uint64) + np.uint64(1)) * np.uint64(2654435761)) & np.uint64(0xFFFFFF)
    rgb = np.stack([(h >> np.uint64(s)) & np.uint64(255) for s in (16, 8, 0)], -1) / 255.0
    rgb = 0.25 + 0.75 * rgb                               # no near-black object colours
    rgb[ids == np.uint32(2**32 - 1)] = 0.0
    return rgb


def channel_panels(img: "Image", *names: str, exposure=None, tonemap=None, columns: int = 4,
             size: float = 3.2) -> PNG:
    """The named channels of `img` side by side, as one PNG a notebook shows: "rgb" (the
    preview, exposure and tone map as img.png()), "R" "G" "B" "T" "Z" "D" (a colour scale
    over the finite values, with its bar; black where nothing is visible), "ID" "OBJ"
    (a colour per index; background black), and any other channel in img.extra."""
    from matplotlib import colormaps
    from matplotlib.figure import Figure
    import io
    names = names or DEFAULT_CHANNELS
    known = ["rgb", "R", "G", "B", "T", "Z", "ID", "OBJ", *img.extra]
    unknown = [n for n in names if n not in known]
    if unknown:
        raise TBufferError(f"unknown channel {unknown[0]!r} (this image has: "
                           f"{', '.join(known)})")
    cols = min(columns, len(names))
    rows = -(-len(names) // cols)
    aspect = img.height / img.width
    fig = Figure(figsize=(size * cols, size * aspect * rows + 0.5 * rows), layout="constrained")
    planes = img.channels()
    for i, name in enumerate(names):
        ax = fig.add_subplot(rows, cols, i + 1)
        ax.set_axis_off()
        ax.set_title(name)
        if name == "rgb":
            e, t = img.preview_settings()
            ax.imshow(preview_rgb8(img.rgb, e if exposure is None else exposure, tonemap or t))
        elif name in ("ID", "OBJ"):
            ax.imshow(_id_colours(planes[name]))
        else:
            values = np.asarray(planes[name], np.float64)
            finite = np.isfinite(values)
            if name == "D":
                finite &= values > 0                      # 0: nothing visible
            cmap = colormaps["viridis"].with_extremes(bad="black")
            shown = np.ma.masked_array(values, ~finite)
            lo, hi = (values[finite].min(), values[finite].max()) if finite.any() else (0, 1)
            im = ax.imshow(shown, cmap=cmap, vmin=lo, vmax=hi if hi > lo else lo + 1e-12)
            fig.colorbar(im, ax=ax, shrink=0.8)
    out = io.BytesIO()
    fig.savefig(out, format="png", dpi=80)
    return PNG(out.getvalue())
