"""Embree's coherent-packet primary pass (issue 27): the floor of any ray tracer on this CPU.

Our own binding to Embree 4's C API, the library that ships inside embreex
(`embreex.libs/libembree4-*.so.4`), through ctypes; the rays are made and the packets
traced in numba-compiled code (ctypes function pointers are callable in nopython mode), on
`threads` Python threads that release the GIL, each over its own rows of pixel tiles.

- The same triangles as the scene (`tbuffer.geometry.build_geometry`: v0, v1, v2 in their
  rest frames, at rest), in one BVH of high build quality (RTC_BUILD_QUALITY_HIGH),
  built once and timed apart.
- The same camera and pixels: one ray per pixel centre from the camera position along
  `camera.basis()`'s pixel direction p00 + x px + y py (float32, unnormalised: the hits'
  t is scaled to a distance), made anew every frame inside the timed pass.
- Packets of the widest size Embree runs natively on this CPU (16 with AVX-512, else 8;
  4 x 4 or 4 x 2 pixel tiles), traced with rtcIntersect16 / rtcIntersect8 and the coherent
  flag (RTC_RAY_QUERY_FLAG_COHERENT: incoherent packets were 2-3x slower on a big mesh).
- Primary hits only: the hit distance t and the primID per pixel, no shading, no image.

Struct layouts (include/embree4/rtcore_ray.h, rtcore_scene.h of Embree 4): RTCRayHitN is
the ray's 12 fields (org_x, org_y, org_z, tnear, dir_x, dir_y, dir_z, time, tfar, mask, id,
flags) then the hit's (Ng_x, Ng_y, Ng_z, u, v, primID, geomID, instID[levels]), each an
array of N 4-byte values, the whole aligned to 4N bytes; RTCIntersectArguments is
{int flags; int feature_mask; void* context; void* filter; void* intersect; ...}.

API: `EmbreePackets(scene, threads=2)` then `.frame() -> (seconds, hits)` and `.hits()
-> (t (H, W) float32, inf where nothing is hit; prim (H, W) uint32, triangle index or
0xFFFFFFFF)`; `measure_packets(scene, ...) -> dict` (a bench anchor record);
`packets_available() -> (bool, reason)`.
"""
from __future__ import annotations

import ctypes
import glob
import os
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from ...errors import TBufferError

# Embree 4 enums (rtcore_common.h, rtcore_buffer.h, rtcore_geometry.h, rtcore_device.h).
RTC_BUILD_QUALITY_HIGH = 2
RTC_GEOMETRY_TYPE_TRIANGLE = 0
RTC_BUFFER_TYPE_INDEX = 0
RTC_BUFFER_TYPE_VERTEX = 1
RTC_FORMAT_UINT3 = 0x5003
RTC_FORMAT_FLOAT3 = 0x9003
RTC_RAY_QUERY_FLAG_COHERENT = 1
RTC_FEATURE_FLAG_ALL = 0xFFFFFFFF
RTC_DEVICE_PROPERTY_VERSION = 0
RTC_DEVICE_PROPERTY_NATIVE_RAY8_SUPPORTED = 33
RTC_DEVICE_PROPERTY_NATIVE_RAY16_SUPPORTED = 34
INVALID_ID = 0xFFFFFFFF
# Words of one lane in RTCRayHitN: 12 ray fields + 7 hit fields + instID; room for 8 levels.
RAY_FIELDS, HIT_FIELDS, LANE_WORDS = 12, 7, 12 + 7 + 8
TILE_WIDTH = 4               # packets are 4 x N/4 pixel tiles (coherent: neighbouring rays)
CHUNKS_PER_THREAD = 4        # a few chunks a thread, so that sky and dense rows even out


# ----------------------------------------------------------------------------- the library

def _library_path() -> str | None:
    try:
        import embreex
    except ImportError:
        return None
    libs = os.path.join(os.path.dirname(os.path.dirname(embreex.__file__)), "embreex.libs")
    found = sorted(glob.glob(os.path.join(libs, "libembree4*.so*"))
                   + glob.glob(os.path.join(os.path.dirname(embreex.__file__), "libembree4*.so*")))
    return found[0] if found else None


_LIB = None


def _load():
    """The Embree 4 library with the prototypes we call (ctypes), loaded once."""
    global _LIB
    if _LIB is not None:
        return _LIB
    path = _library_path()
    if path is None:
        raise TBufferError("Embree packets: no libembree4 inside embreex (embreex.libs) found")
    lib = ctypes.CDLL(path)
    vp, u32, i32, sz = ctypes.c_void_p, ctypes.c_uint32, ctypes.c_int, ctypes.c_size_t
    for name, res, args in [
            ("rtcNewDevice", vp, [ctypes.c_char_p]), ("rtcReleaseDevice", None, [vp]),
            ("rtcGetDeviceError", i32, [vp]), ("rtcGetDeviceProperty", ctypes.c_ssize_t, [vp, i32]),
            ("rtcNewScene", vp, [vp]), ("rtcReleaseScene", None, [vp]),
            ("rtcSetSceneBuildQuality", None, [vp, i32]), ("rtcCommitScene", None, [vp]),
            ("rtcNewGeometry", vp, [vp, i32]), ("rtcReleaseGeometry", None, [vp]),
            ("rtcSetGeometryBuildQuality", None, [vp, i32]),
            ("rtcSetNewGeometryBuffer", vp, [vp, i32, u32, i32, sz, sz]),
            ("rtcCommitGeometry", None, [vp]), ("rtcAttachGeometry", u32, [vp, vp]),
            ("rtcIntersect8", None, [vp, vp, vp, vp]), ("rtcIntersect16", None, [vp, vp, vp, vp])]:
        f = getattr(lib, name)
        f.restype, f.argtypes = res, args
    _LIB = lib
    return lib


def packets_available() -> tuple[bool, str]:
    """(True, '') where Embree's library and numba load; else (False, the reason)."""
    try:
        import numba  # noqa: F401
    except ImportError as e:
        return False, f"numba not importable ({e})"
    try:
        _load()
    except (TBufferError, OSError) as e:
        return False, str(e)
    return True, ""


# ----------------------------------------------------------------------------- the kernel

_KERNELS = {}


def _kernel(width_n: int):
    """The numba function tracing tiles [tile0, tile1) with rtcIntersect<width_n> (its first
    argument). Compiled once and kept in numba's disk cache: the ctypes function comes in as
    an argument, since a compiled-in one (an address of this process) cannot be cached, and
    numba's cache keys a closure by its constants, so each width has its own entry."""
    if width_n in _KERNELS:
        return _KERNELS[width_n]
    import numba
    N, TW = width_n, TILE_WIDTH
    TH = N // TW
    HIT = RAY_FIELDS * N

    @numba.njit(nogil=True, cache=True)
    def trace_tiles(intersect, scene, args, tile0, tile1, tiles_x, width, height, origin, p00,
                    px, py, t_out, prim_out):
        raw = np.empty(LANE_WORDS * N + N + 16 * N, np.float32)
        shift = ((-raw.ctypes.data) % (4 * N)) // 4           # align to 4N bytes
        f = raw[shift:shift + LANE_WORDS * N + N]
        u = f.view(np.uint32)
        valid = f[LANE_WORDS * N:].view(np.int32)
        # Embree writes only tfar and the hit: the other ray fields are set once
        for i in range(N):
            f[0 * N + i] = origin[0]
            f[1 * N + i] = origin[1]
            f[2 * N + i] = origin[2]
            f[3 * N + i] = 0.0                                   # tnear
            f[7 * N + i] = 0.0                                   # time
            u[9 * N + i] = 0xFFFFFFFF                            # mask
            u[10 * N + i] = i                                    # id
            u[11 * N + i] = 0                                    # flags
            u[HIT + 7 * N + i] = 0xFFFFFFFF                      # instID[0]
        hits = 0
        for tile in range(tile0, tile1):
            x0 = (tile % tiles_x) * TW
            y0 = (tile // tiles_x) * TH
            # the unnormalised direction p00 + x px + y py (Embree needs no unit vector;
            # t is scaled to a distance for the hits alone)
            for ty in range(TH):
                y = y0 + ty
                for tx in range(TW):
                    x = x0 + tx
                    i = ty * TW + tx
                    valid[i] = -1 if (x < width and y < height) else 0
                    f[4 * N + i] = p00[0] + x * px[0] + y * py[0]
                    f[5 * N + i] = p00[1] + x * px[1] + y * py[1]
                    f[6 * N + i] = p00[2] + x * px[2] + y * py[2]
                    f[8 * N + i] = np.inf                        # tfar
                    u[HIT + 6 * N + i] = 0xFFFFFFFF              # geomID: no hit yet
            intersect(valid.ctypes.data, scene, f.ctypes.data, args)
            for ty in range(TH):
                y = y0 + ty
                for tx in range(TW):
                    x = x0 + tx
                    i = ty * TW + tx
                    if x >= width or y >= height:
                        continue
                    if u[HIT + 6 * N + i] != 0xFFFFFFFF:
                        dx, dy, dz = f[4 * N + i], f[5 * N + i], f[6 * N + i]
                        t_out[y, x] = f[8 * N + i] * np.sqrt(dx * dx + dy * dy + dz * dz)
                        prim_out[y, x] = u[HIT + 5 * N + i]
                        hits += 1
                    else:
                        t_out[y, x] = np.inf
                        prim_out[y, x] = 0xFFFFFFFF
        return hits

    _KERNELS[width_n] = trace_tiles
    return trace_tiles


# ----------------------------------------------------------------------------- the pass

class EmbreePackets:
    """One high-quality Embree BVH of the scene's rest-frame triangles and its camera."""

    def __init__(self, scene, threads: int | None = 2, packet: int | None = None):
        from ...geometry import build_geometry
        if packet not in (None, 8, 16):
            raise TBufferError(f"Embree packets: packet size must be 8 or 16, got {packet}")
        lib = _load()
        self.lib = lib
        self.device = self.scene = self._pool = None
        self.threads = max(int(threads or os.cpu_count() or 1), 1)
        g = build_geometry(scene)
        self.triangles = int(len(g.v0))
        if self.triangles == 0:
            raise TBufferError("Embree packets: the scene has no triangles")
        try:
            self._build(lib, g, scene.camera, packet)
        except BaseException:
            self.close()
            raise

    def _build(self, lib, g, cam, packet):
        self.device = lib.rtcNewDevice(f"threads={self.threads}".encode())
        if not self.device:
            raise TBufferError("Embree packets: rtcNewDevice failed")
        self.version = int(lib.rtcGetDeviceProperty(self.device, RTC_DEVICE_PROPERTY_VERSION))
        if packet is None:
            packet = 16 if lib.rtcGetDeviceProperty(
                self.device, RTC_DEVICE_PROPERTY_NATIVE_RAY16_SUPPORTED) else 8
        self.packet = packet
        t0 = time.perf_counter()
        self.scene = lib.rtcNewScene(self.device)
        lib.rtcSetSceneBuildQuality(self.scene, RTC_BUILD_QUALITY_HIGH)
        geom = lib.rtcNewGeometry(self.device, RTC_GEOMETRY_TYPE_TRIANGLE)
        lib.rtcSetGeometryBuildQuality(geom, RTC_BUILD_QUALITY_HIGH)
        n = self.triangles
        vptr = lib.rtcSetNewGeometryBuffer(geom, RTC_BUFFER_TYPE_VERTEX, 0, RTC_FORMAT_FLOAT3,
                                           12, 3 * n)
        iptr = lib.rtcSetNewGeometryBuffer(geom, RTC_BUFFER_TYPE_INDEX, 0, RTC_FORMAT_UINT3,
                                           12, n)
        if not vptr or not iptr:
            raise TBufferError(f"Embree packets: no buffer for {n:,} triangles "
                               f"(Embree error {lib.rtcGetDeviceError(self.device)})")
        verts = np.ctypeslib.as_array((ctypes.c_float * (9 * n)).from_address(vptr))
        verts[:] = np.stack([g.v0, g.v1, g.v2], axis=1).astype(np.float32).ravel()
        np.ctypeslib.as_array((ctypes.c_uint32 * (3 * n)).from_address(iptr))[:] = \
            np.arange(3 * n, dtype=np.uint32)
        lib.rtcCommitGeometry(geom)
        lib.rtcAttachGeometry(self.scene, geom)
        lib.rtcReleaseGeometry(geom)
        lib.rtcCommitScene(self.scene)
        err = lib.rtcGetDeviceError(self.device)
        if err:
            raise TBufferError(f"Embree packets: building the BVH failed (Embree error {err})")
        self.build_seconds = time.perf_counter() - t0
        # RTCIntersectArguments: flags, feature_mask, then null context/filter/intersect
        self._args = np.zeros(8, np.uint64)
        self._args.view(np.uint32)[:2] = (RTC_RAY_QUERY_FLAG_COHERENT, RTC_FEATURE_FLAG_ALL)
        basis = cam.basis()
        self.width, self.height = int(cam.width), int(cam.height)
        self._origin = np.asarray(cam.position, np.float32)
        self._p00, self._px, self._py = (np.asarray(v, np.float32)
                                         for v in (basis.p00, basis.px, basis.py))
        self._tiles_x = -(-self.width // TILE_WIDTH)
        tiles = self._tiles_x * -(-self.height // (packet // TILE_WIDTH))
        bounds = np.linspace(0, tiles, min(tiles, self.threads * CHUNKS_PER_THREAD) + 1)
        self._chunks = list(zip(bounds[:-1].astype(int), bounds[1:].astype(int)))
        self.t = np.empty((self.height, self.width), np.float32)
        self.prim = np.empty((self.height, self.width), np.uint32)
        self._trace = _kernel(packet)
        self._intersect = getattr(lib, f"rtcIntersect{packet}")
        self._pool = ThreadPoolExecutor(max_workers=self.threads)
        self._run(self._chunks[0])       # compiles (or loads) the kernel outside any frame

    @property
    def rays(self) -> int:
        return self.width * self.height

    def _run(self, chunk) -> int:
        return self._trace(self._intersect, self.scene, self._args.ctypes.data, chunk[0],
                           chunk[1], self._tiles_x, self.width, self.height, self._origin,
                           self._p00, self._px, self._py, self.t, self.prim)

    def frame(self) -> tuple[float, int]:
        """Every pixel's ray made and traced: (seconds, rays that hit a triangle)."""
        t0 = time.perf_counter()
        hits = sum(self._pool.map(self._run, self._chunks))
        return time.perf_counter() - t0, hits

    def hits(self) -> tuple[np.ndarray, np.ndarray]:
        """A frame's (t, prim): distance along the unit ray and triangle index per pixel."""
        self.frame()
        return self.t.copy(), self.prim.copy()

    def close(self):
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None
        if self.scene:
            self.lib.rtcReleaseScene(self.scene)
            self.scene = None
        if self.device:
            self.lib.rtcReleaseDevice(self.device)
            self.device = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
