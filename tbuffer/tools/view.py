"""`tbuffer view SCENE`: an interactive viewer in the browser, fed by the renderers.

One aiohttp server, on loopback unless --host says otherwise, with six fixed routes:

    GET /        the page (tbuffer/view_page/index.html, shipped in the package)
    GET /scene   JSON: the scene's camera, frames and render toggles (the page's controls)
    GET /frame   image/png: the pixels of `tbuffer render|raytrace SCENE -o x.png` with the
                 query's overrides (FRAME_PARAMS; each optional); a bad query is a 400
    GET /ws      WebSocket: the page sends its settings as they change; the server answers
                 each with a JPEG frame and, once they rest for SETTLE_SECONDS, the same
                 frame as PNG; or, where the request asks for "encoding": "rgba8" (the page
                 on loopback), each with the frame's 8-bit RGBA rows (alpha 255: lossless,
                 nothing to encode or decode, what the page's canvas takes as it is)
    GET /webgl   JSON: the in-browser mode's scene, once (tbuffer.opengl.webgl.page_scene:
                 programs, geometry and records as row textures), or why the page cannot
                 render it; the page then renders each frame itself with WebGL2
    GET /tbuffer_webgl.js  the page's WebGL2 T-Buffer (tbuffer/opengl/tbuffer_webgl.js)

Frames render on one thread (the executor below) that owns the OpenCL renderer and the ray
tracer for the server's life, so kernels are built once and access is serialised; the
event loop stays free. Each WebSocket keeps only its latest request: requests that arrive
while a frame renders replace one another, so the image never lags behind the controls.

The server reads the scene file once, at start, and its packaged page; the meshes the scene
names are read when each renderer builds the geometry (the T-Buffer at start, the ray tracer
on its first frame; no request changes the objects). No request names a file, and nothing is
written. Requests whose Host header is not the server's address (DNS rebinding) and
requests from another origin's pages (Sec-Fetch-Site: cross-site or same-site, or an Origin
header that is not the server's) are refused, 403, except for the page itself.
"""
from __future__ import annotations

import asyncio
import contextlib
import gc
import io
import ipaddress
import json
import logging
import os
import signal
import struct
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import click
import numpy as np
from aiohttp import WSMsgType, web

from ..errors import TBufferError
from ..image import preview_rgb8_fast
from ..scene import VECTOR_LIMIT, Scene
from .cli import check_count_flag, load_cli_scene, parse_number, parse_vector, preview_defaults, scene_options
from .diff import compare, error_map, to_json

DEFAULT_PORT = 8716
MAX_SIDE = 4096                 # width or height beyond this is refused (400)
MAX_COMPARE_PIXELS = 2048 * 2048    # compare mode renders both and a FLIP map: at most this
MAX_COORDINATE = VECTOR_LIMIT   # |position|, |look_at| components (as the geometry's check)
SETTLE_SECONDS = 0.25           # controls at rest this long: the lossless frame follows
# a WebSocket request's "encoding": how its frames are sent (pack_frame)
ENCODINGS = ("jpeg", "rgba8")   # JPEG while moving, then PNG; or raw 8-bit RGBA rows
RGBA8_MIME = "application/x-tbuffer-rgba8"  # an image as height x width x 4 bytes (R G B 255),
                                            # rows top down: a canvas ImageData's layout
RENDERERS = ("tbuffer", "raytrace")
BOOLEAN = {"1": True, "true": True, "0": False, "false": False}
# /frame's query keys (and the WebSocket's settings); `beta.NAME` sets one frame's velocity.
FRAME_PARAMS = ("beta", "time", "width", "height", "renderer", "fov", "position", "look_at",
                "doppler", "searchlight", "shadows")


class QueryError(TBufferError):
    """A /frame query (or WebSocket request) the server refuses: a 400, and it goes on."""


class RendererUnavailable(TBufferError):
    """A renderer whose packages cannot be imported: a 503 for the frames that need it."""


@dataclass
class FrameRequest:
    scene: Scene
    renderer: str


# ----------------------------------------------------------------------------- queries

def _point(key: str, text: str) -> np.ndarray:
    v = parse_vector(text, key)
    if max(map(abs, v)) > MAX_COORDINATE:
        raise QueryError(f"{key} coordinates must be within +-{MAX_COORDINATE:g} (the renderers' "
                         f"float32 range), got {text!r}")
    return np.array(v)


def _time(text: str) -> float:
    v = parse_number(text, "time")
    if abs(v) > VECTOR_LIMIT:
        raise QueryError(f"time must be within +-{VECTOR_LIMIT:g} (docs/conventions.md, "
                         f"Numeric range), got {text!r}")
    return v


def _side(key: str, text: str) -> int:
    t = text.strip()
    # isdecimal() alone takes other scripts' digits; int() of 4300+ digits raises
    v = int(t) if t.isascii() and t.isdecimal() and len(t) <= 9 else 0
    if not 1 <= v <= MAX_SIDE:
        raise QueryError(f"{key} must be a whole number of pixels from 1 to {MAX_SIDE}, "
                         f"got {text!r}")
    return v


def parse_query(base: Scene, query) -> FrameRequest:
    """The scene and renderer a /frame query asks for: `base` with the query's overrides.

    query: a mapping of str to str (aiohttp's MultiDict: a key given twice is refused).
    beta, time, width and height act as the CLI's --beta --time --width --height
    (Scene.with_overrides), so the pixels are those of `tbuffer render` with them.
    Raises a TBufferError (QueryError, SceneError, e.g. |beta| >= 1) with a one-line message."""
    keys = [k for k, _ in query.items()]
    frame_names = [f.name for f in base.frames[1:]]
    for k in keys:
        if k not in FRAME_PARAMS and not (k.startswith("beta.") and k[5:] in frame_names):
            known = ", ".join(list(FRAME_PARAMS) + [f"beta.{n}" for n in frame_names])
            raise QueryError(f"unknown parameter {k!r} (known: {known})")
        if keys.count(k) > 1:
            raise QueryError(f"parameter {k!r} given more than once")
    q = dict(query)
    renderer = q.get("renderer", "tbuffer")
    if renderer not in RENDERERS:
        raise QueryError(f"renderer must be one of {', '.join(RENDERERS)}, got {renderer!r}")
    scene = base.with_overrides(
        width=_side("width", q["width"]) if "width" in q else None,
        height=_side("height", q["height"]) if "height" in q else None,
        beta=parse_vector(q["beta"], "beta") if "beta" in q else None,
        time=_time(q["time"]) if "time" in q else None,
        frame_beta={n: parse_vector(q[f"beta.{n}"], f"beta.{n}") for n in frame_names
                    if f"beta.{n}" in q})
    cam = scene.camera
    if "fov" in q:
        cam.fov = parse_number(q["fov"], "fov")
        if not 0 < cam.fov <= 179:
            raise QueryError(f"fov must be in (0, 179] degrees, got {q['fov']!r}")
    for key in ("position", "look_at"):
        if key in q:
            setattr(cam, key, _point(key, q[key]))
    forward = cam.look_at - cam.position
    if np.linalg.norm(np.cross(forward, cam.up)) <= 1e-9 * np.linalg.norm(forward) * np.linalg.norm(cam.up):
        raise QueryError("position and look_at must differ, and the view must not be "
                         "parallel to the camera's up")
    for key in ("doppler", "searchlight", "shadows"):
        if key in q:
            if q[key].lower() not in BOOLEAN:
                raise QueryError(f"{key} must be 0, 1, true or false, got {q[key]!r}")
            setattr(scene.render, key, BOOLEAN[q[key].lower()])
    if scene.render.searchlight and not scene.render.doppler:
        raise QueryError("searchlight needs doppler (the D^5 law acts on the shifted spectrum)")
    return FrameRequest(scene, renderer)


def scene_summary(scene: Scene) -> dict:
    """What the page's controls start from (GET /scene)."""
    cam = scene.camera
    return {"name": scene.name, "source": scene.source, "c": scene.c,
            "camera": {"position": cam.position.tolist(), "look_at": cam.look_at.tolist(),
                       "up": cam.up.tolist(), "fov": cam.fov, "width": cam.width,
                       "height": cam.height, "time": cam.time},
            "frames": [{"name": f.name, "beta": f.beta.tolist()} for f in scene.frames[1:]],
            "render": {k: getattr(scene.render, k) for k in ("doppler", "searchlight", "shadows")},
            "renderers": list(RENDERERS), "max_side": MAX_SIDE, "settle_seconds": SETTLE_SECONDS}


# ----------------------------------------------------------------------------- rendering

def encode(rgb8: np.ndarray, fmt: str) -> bytes:
    """uint8 (H, W, 3) -> PNG (lossless, fast zlib level) or JPEG bytes."""
    from PIL import Image as PILImage
    out = io.BytesIO()
    if fmt == "png":
        PILImage.fromarray(rgb8).save(out, format="PNG", compress_level=1)
    else:
        PILImage.fromarray(rgb8).save(out, format="JPEG", quality=85)
    return out.getvalue()


def rgba_bytes(rgb8: np.ndarray) -> bytes:
    """uint8 (H, W, 3) -> its rows as R G B 255 bytes (RGBA8_MIME)."""
    rgba = np.full(rgb8.shape[:2] + (4,), 255, np.uint8)
    rgba[..., :3] = rgb8
    return rgba.tobytes()


def heatmap_rgb8(ref, img) -> tuple[np.ndarray, float]:
    """The FLIP error of `img` against `ref` (tbuffer.diff.error_map) as magma uint8 RGB,
    and its mean."""
    from matplotlib import colormaps
    values, style = error_map(ref, img, "flip")
    rgba = colormaps[style["cmap"]](np.clip(np.nan_to_num(values), 0.0, 1.0))
    return np.round(rgba[..., :3] * 255).astype(np.uint8), float(np.mean(values))


class Viewer:
    """The scene, the renderers and the one thread they run on, for the server's life."""

    def __init__(self, scene: Scene, device=None, threads=None, renderers=None):
        self.scene = scene
        self.device, self.threads = device, threads
        self.executor = ThreadPoolExecutor(1, thread_name_prefix="tbuffer-view")
        self._renderers: dict = dict(renderers or {})     # name -> renderer made elsewhere
        self.busy = False                                 # the render thread is in a call
        self._page_scene: str | None = None

    def page_scene(self) -> str:
        """GET /webgl's JSON (call on the executor): made once, from the scene as loaded."""
        if self._page_scene is None:
            from ..opengl.webgl import page_scene
            try:
                scene = page_scene(self.scene)
            except TBufferError as e:
                scene = {"unsupported": one_line(e)}
            self._page_scene = json.dumps(scene)
        return self._page_scene

    def renderer(self, name: str):
        """The T-Buffer Renderer or RayTracer, made on first use (call on the executor).
        A renderer whose packages are missing raises RendererUnavailable."""
        if name not in self._renderers:
            what = "the T-Buffer renderer" if name == "tbuffer" else "the ray tracer"
            try:
                if name == "tbuffer":
                    from ..pipeline.renderer import Renderer
                    self._renderers[name] = Renderer(device=self.device)
                else:
                    from raytrace_ref import RayTracer
                    self._renderers[name] = RayTracer(threads=self.threads)
            except ImportError as e:
                raise RendererUnavailable(f"{what} is unavailable: {one_line(e)}") from None
        return self._renderers[name]

    def _call(self, fn, args):
        self.busy = True
        try:
            return fn(*args)
        finally:
            self.busy = False

    async def run(self, fn, *args):
        """fn(*args) on the render thread."""
        return await asyncio.get_running_loop().run_in_executor(self.executor, self._call, fn, args)

    def stop(self) -> bool:
        """Take no more work (what is queued is dropped) without waiting; True while a call
        is still running on the render thread."""
        self.executor.shutdown(wait=False, cancel_futures=True)
        return self.busy

    def preview(self, img, scene) -> np.ndarray:
        exposure, tonemap = preview_defaults(scene)
        return preview_rgb8_fast(img.rgb, exposure, tonemap, jit=True)

    def warm_up(self) -> None:
        """The T-Buffer renderer made and the preview's numba loop compiled (or loaded from
        numba's cache), before the first frame waits on them."""
        self.renderer("tbuffer")
        preview_rgb8_fast(np.zeros((1, 1, 3), np.float32), jit=True)

    def frame_png(self, req: FrameRequest) -> bytes:
        """GET /frame: the PNG `tbuffer render|raytrace` would write."""
        return encode(self.frame_views(req, False)["images"][req.renderer], "png")

    def frame_views(self, req: FrameRequest, both: bool) -> dict:
        """A WebSocket frame: {"images": {name: uint8 RGB}, "timings": ..., ...}; with
        both, both renderers and the FLIP heat map of the T-Buffer against the ray tracer."""
        t0 = time.perf_counter()
        names = RENDERERS if both else (req.renderer,)
        imgs = {n: self.renderer(n).render(req.scene) for n in names}
        out = {"images": {n: self.preview(img, req.scene) for n, img in imgs.items()},
               "timings": {n: {k: v * 1000 for k, v in img.timings.items()
                               if isinstance(v, (int, float))} for n, img in imgs.items()},
               "info": {n: {k: img.info[k] for k in ("triangles", "device") if k in img.info}
                        for n, img in imgs.items()}}
        if both:
            out["images"]["heatmap"], flip_mean = heatmap_rgb8(imgs["raytrace"], imgs["tbuffer"])
            metrics = compare(imgs["raytrace"], imgs["tbuffer"], colour=False)
            out["metrics"] = {"flip_mean": flip_mean} | {
                k: metrics[k] for k in ("prim_agreement", "obj_agreement", "t_max_abs")}
        out["server_ms"] = (time.perf_counter() - t0) * 1000
        return out


def pack_frame(header: dict, views: dict, fmt: str) -> bytes:
    """One binary WebSocket message: 4-byte big-endian header length, the JSON header
    (with each image's name, MIME type, byte count, width and height), then the images back
    to back. fmt "png" or "jpeg": encoded files; "rgba8": the uint8 RGB rows with alpha 255
    (RGBA8_MIME, width x height x 4 bytes; lossless)."""
    blobs = [(name, rgb8.shape, rgba_bytes(rgb8) if fmt == "rgba8" else encode(rgb8, fmt))
             for name, rgb8 in views["images"].items()]
    mime = RGBA8_MIME if fmt == "rgba8" else f"image/{fmt}"
    header = header | {k: v for k, v in views.items() if k != "images"} | {
        "format": fmt, "lossless": fmt != "jpeg",
        "images": [{"name": n, "mime": mime, "bytes": len(b), "width": shape[1],
                    "height": shape[0]} for n, shape, b in blobs]}
    head = to_json(header).encode()          # non-finite numbers as strings: JSON.parse-able
    return struct.pack(">I", len(head)) + head + b"".join(b for _, _, b in blobs)


def unpack_frame(message: bytes) -> tuple[dict, dict]:
    """pack_frame's message -> (its JSON header, {image name: its bytes}): what a client
    reads (the tests, bench/view_soak.py)."""
    n = struct.unpack(">I", message[:4])[0]
    head = json.loads(message[4:4 + n])
    images, at = {}, 4 + n
    for im in head["images"]:
        images[im["name"]] = message[at:at + im["bytes"]]
        at += im["bytes"]
    return head, images


# ----------------------------------------------------------------------------- the server

SIOCOUTQNSD = 0x894B                # Linux: bytes of a TCP socket not yet sent


def unsent_bytes(transport) -> int:
    """Bytes written to `transport` that have not gone out to the network: its own buffer
    and (Linux) the kernel's unsent queue; those the peer's window already took are sent."""
    n = transport.get_write_buffer_size()
    sock = transport.get_extra_info("socket")
    if sys.platform.startswith("linux") and sock is not None:
        import fcntl
        with contextlib.suppress(OSError):
            n += struct.unpack("i", fcntl.ioctl(sock.fileno(), SIOCOUTQNSD, b"\0" * 4))[0]
    return n


async def sent_out(transport, poll: float = 0.001) -> None:
    """Wait until what was written to `transport` has gone out (or it closes): a peer that
    reads slowly closes its TCP window, and this waits with it instead of queueing frames
    in the server's buffers (its newer requests replace each other meanwhile). Polls, from
    1 ms up to 50 ms while it stays blocked."""
    while transport is not None and not transport.is_closing() and unsent_bytes(transport):
        await asyncio.sleep(poll)
        poll = min(2 * poll, 0.05)

log = logging.getLogger(__name__)


def one_line(e: Exception) -> str:
    return " ".join(str(e).split())


def describe(e: Exception) -> str:
    """An unexpected exception (a bug, OpenCL failing) in one line."""
    return f"{type(e).__name__}: {one_line(e)}" if one_line(e) else type(e).__name__


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _is_ip(name: str) -> bool:
    try:
        ipaddress.ip_address(name)
        return True
    except ValueError:
        return False


def host_allowed(header: str, listen: str, port: int) -> bool:
    """Whether a request's Host header names this server: the loopback names, the address
    it listens on, or (on every address, 0.0.0.0 or ::) any IP address; never another DNS
    name, which is what a DNS-rebinding page sends (its own name, resolved to us)."""
    header = header.strip().lower()
    if header.startswith("["):
        name, _, rest = header[1:].partition("]")
        given = rest[1:] if rest.startswith(":") else rest
    else:
        name, _, given = header.partition(":")
    if (given or "80") != str(port):
        return False
    listen = listen.lower().strip("[]")
    if name in ("127.0.0.1", "localhost", "::1", listen):
        return True
    return listen in ("0.0.0.0", "::", "") and _is_ip(name)


def make_app(viewer: Viewer, listening: dict | None = None) -> web.Application:
    """The app; with `listening` ({"listen": host, "port": ...}, filled in once bound), requests
    whose Host header is not this server's (host_allowed) are refused (403)."""
    page = resources.files("tbuffer.view_page").joinpath("index.html").read_bytes()
    engine = resources.files("tbuffer.opengl").joinpath("tbuffer_webgl.js").read_bytes()
    sockets: set = set()

    @web.middleware
    async def guard(request, handler):
        # DNS rebinding: another site's page whose name now resolves to this address
        host = request.headers.get("Host")
        if listening and host is not None and not host_allowed(host, **listening):
            raise web.HTTPForbidden(text=f"Host {host!r} is not this viewer's address")
        # A page of another origin may link to the viewer but not use it (<img>, fetch,
        # forms, WebSocket: browsers let any page open one to loopback). Another port of
        # this host is another origin but the same site: Sec-Fetch-Site says "same-site",
        # and the Origin header (sent with fetches and WebSockets) names it.
        if request.path != "/":
            site, origin = request.headers.get("Sec-Fetch-Site"), request.headers.get("Origin")
            if site == "cross-site":
                raise web.HTTPForbidden(text="requests from a page of another site are refused")
            if site == "same-site" or (origin is not None and
                                       origin.split("://", 1)[-1].lower() != request.host.lower()):
                raise web.HTTPForbidden(text="requests from a page of another origin "
                                             f"({origin or 'the same site'}) are refused")
        return await handler(request)

    async def index(request):
        return web.Response(body=page, content_type="text/html", charset="utf-8")

    async def scene(request):
        return web.json_response(scene_summary(viewer.scene))

    async def webgl(request):
        try:
            body = await viewer.run(viewer.page_scene)
        except Exception as e:            # a bug: say so, keep serving
            log.error("GET %s: %s", request.path_qs, describe(e))
            raise web.HTTPInternalServerError(text=f"internal error: {describe(e)}") from None
        return web.Response(text=body, content_type="application/json")

    async def engine_js(request):
        return web.Response(body=engine, content_type="text/javascript", charset="utf-8")

    async def frame(request):
        try:
            png = await viewer.run(viewer.frame_png, parse_query(viewer.scene, request.query))
        except RendererUnavailable as e:
            raise web.HTTPServiceUnavailable(text=one_line(e)) from None
        except (TBufferError, MemoryError) as e:
            raise web.HTTPBadRequest(text=one_line(e) or "out of host memory") from None
        except Exception as e:            # a bug, or OpenCL failing: say so, keep serving
            log.error("GET %s: %s", request.path_qs, describe(e))
            raise web.HTTPInternalServerError(text=f"internal error: {describe(e)}") from None
        return web.Response(body=png, content_type="image/png")

    async def websocket(request):            # (another origin's page: refused by guard)
        # no permessage-deflate: a frame is JPEG or PNG (compressed already) or, on loopback,
        # raw RGBA, where deflating costs more CPU than sending it as it is
        ws = web.WebSocketResponse(max_msg_size=1 << 16, compress=False)
        await ws.prepare(request)
        sockets.add(ws)
        latest: list = [None]
        wake = asyncio.Event()
        worker = asyncio.create_task(serve_latest(ws, latest, wake, request))
        try:
            async for msg in ws:
                if msg.type in (WSMsgType.TEXT, WSMsgType.BINARY):
                    latest[0] = msg.data      # bytes: refused by read_request
                    wake.set()
        finally:
            worker.cancel()
            sockets.discard(ws)
            with contextlib.suppress(asyncio.CancelledError, ConnectionError):
                await worker              # a bug in it shows here, in aiohttp's log
        return ws

    async def serve_latest(ws, latest, wake, request):
        """Render the latest request, send it as JPEG; if none newer comes within
        SETTLE_SECONDS, send the same frame as PNG (with "encoding": "rgba8", send it once,
        as raw RGBA: lossless already). Each frame is sent out (sent_out) before the next is
        rendered, so a page that reads slowly has frames dropped, not queued.
        Errors go to the page as text messages; if this ends for any other reason, the
        socket is closed (the page reconnects)."""
        try:
            while True:
                await wake.wait()
                wake.clear()
                text = latest[0]          # newer ones may come while this one renders
                try:
                    header, req, both, encoding = read_request(text)
                    views = await viewer.run(viewer.frame_views, req, both)
                    await ws.send_bytes(await viewer.run(pack_frame, header, views, encoding))
                    await sent_out(request.transport)
                    if encoding == "rgba8":
                        continue
                    try:
                        await asyncio.wait_for(wake.wait(), SETTLE_SECONDS)
                    except asyncio.TimeoutError:
                        await ws.send_bytes(await viewer.run(pack_frame, header, views, "png"))
                        await sent_out(request.transport)
                except ConnectionError:
                    return                # the page went away
                except (TBufferError, MemoryError) as e:
                    await ws.send_json({"error": one_line(e) or "out of host memory"})
                except Exception as e:    # a bug, or OpenCL failing: say so, keep serving
                    log.error("WebSocket request %.200s: %s", text, describe(e))
                    await ws.send_json({"error": f"internal error: {describe(e)}"})
        finally:
            if not ws.closed:
                await ws.close(code=1011, message=b"viewer error")

    def read_request(text: str):
        """A WebSocket request {"seq": n, "params": {key: value}, "compare": bool,
        "encoding": "jpeg" | "rgba8"} -> (header echoed back, FrameRequest, both renderers?,
        encoding); params as /frame's query, encoding "jpeg" if not given."""
        if not isinstance(text, str):
            raise QueryError("a request is a text message (JSON), not binary")
        try:
            msg = json.loads(text)
        except ValueError:
            msg = None
        if not isinstance(msg, dict) or not isinstance(msg.get("params", {}), dict):
            raise QueryError("a request is a JSON object with a 'params' object")
        params = {str(k): str(v) for k, v in msg.get("params", {}).items()}
        encoding = msg.get("encoding", "jpeg")
        if encoding not in ENCODINGS:
            raise QueryError(f"encoding must be one of {', '.join(ENCODINGS)}, got "
                             f"{str(encoding)[:40]!r}")
        req, both = parse_query(viewer.scene, params), bool(msg.get("compare"))
        cam = req.scene.camera
        if both and cam.width * cam.height > MAX_COMPARE_PIXELS:
            raise QueryError(f"compare renders both renderers and a heat map: at most "
                             f"{MAX_COMPARE_PIXELS} pixels (2048 x 2048), got "
                             f"{cam.width} x {cam.height}")
        return {"seq": msg.get("seq"), "params": params}, req, both, encoding

    async def close_sockets(app):
        for ws in list(sockets):
            await ws.close(code=1001, message=b"server stopping")

    app = web.Application(middlewares=[guard])
    app.router.add_get("/", index)
    app.router.add_get("/scene", scene)
    app.router.add_get("/frame", frame)
    app.router.add_get("/ws", websocket)
    app.router.add_get("/webgl", webgl)
    app.router.add_get("/tbuffer_webgl.js", engine_js)
    app.on_shutdown.append(close_sockets)
    return app


async def start_server(viewer: Viewer, host: str, port: int) -> tuple[web.AppRunner, str]:
    """Listen on host:port (0: a free port); returns the runner (cleanup() stops it) and
    the page's URL."""
    listening: dict = {}
    runner = web.AppRunner(make_app(viewer, listening), access_log=None, shutdown_timeout=1.0)
    await runner.setup()
    try:
        await web.TCPSite(runner, host, port).start()
    except OSError as e:
        await runner.cleanup()
        raise TBufferError(f"cannot listen on {host}:{port}: {e.strerror or e}") from None
    bound = runner.addresses[0][1]
    listening.update(listen=host, port=bound)
    return runner, f"http://{'[' + host + ']' if ':' in host else host}:{bound}/"


def _stop_now(signum=None, frame=None):
    """Stop the process at once, without a traceback: Ctrl-C during a render (nothing is
    being written, so nothing is lost), or a second Ctrl-C while stopping."""
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    os.write(2, b"tbuffer view: stopped\n")
    os._exit(0)


def _first_ctrl_c(signum=None, frame=None):
    """The first Ctrl-C: a second one from now on stops at once (_stop_now), then the
    serving stops as Ctrl-C stops Python. Set once the renderer exists, over asyncio.run's
    handler (two Ctrl-Cs close together could land between its cancelling the server and
    serve() taking over, and leave the graceful close waiting) and over the one-shot handler
    of PoCL's LLVM (pipeline/opencl.py LLVM_SIGNALS: the renderer is made on the render
    thread, where Python cannot put its own back)."""
    signal.signal(signal.SIGINT, _stop_now)
    raise KeyboardInterrupt


async def serve(viewer: Viewer, host: str, port: int, open_browser: bool) -> None:
    """Listen (a port in use is said at once, not after the kernels), build the kernels,
    say where, and serve until cancelled (Ctrl-C)."""
    runner, url = await start_server(viewer, host, port)
    try:
        t0 = time.perf_counter()
        await viewer.run(viewer.warm_up)
        if threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGINT, _first_ctrl_c)
        ready = time.perf_counter() - t0
        click.echo(f"tbuffer view: {viewer.scene.name} at {url} (renderer ready in {ready:.1f} s; "
                   "Ctrl-C stops)", err=True)
        if open_browser:
            import webbrowser
            await asyncio.get_running_loop().run_in_executor(None, webbrowser.open, url)
        await asyncio.Event().wait()
    finally:
        if threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGINT, _stop_now)
        if not viewer.stop():             # a render in flight: no graceful close waits for it
            await runner.cleanup()


def launch(*args, timeout: float = 120.0):
    """`tbuffer view ARGS --no-browser` in a subprocess, for the tests and
    bench/view_latency.py: (process, URL or None if it exited or `timeout` passed first,
    its stderr lines so far, the thread that gathers them as they come: join it after the
    process ends for the rest). The subprocess imports this tbuffer (its folder first on
    PYTHONPATH)."""
    import re
    import subprocess
    root = str(Path(__file__).resolve().parents[2])
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([root] + [p for p in [env.get("PYTHONPATH")] if p])
    proc = subprocess.Popen([sys.executable, "-m", "tbuffer.tools.cli", "view", *map(str, args),
                             "--no-browser"], stderr=subprocess.PIPE, stdout=subprocess.DEVNULL,
                            text=True, env=env)
    lines: list[str] = []
    got_url = threading.Event()

    def read():
        for line in proc.stderr:
            lines.append(line)
            if re.match(r"tbuffer view: .* at http://\S+/ ", line):
                got_url.set()
        got_url.set()                     # it exited
    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    got_url.wait(timeout)
    found = [re.match(r"tbuffer view: .* at (http://\S+/) ", line) for line in list(lines)]
    return proc, next((m.group(1) for m in found if m), None), lines, reader


@click.command("view")
@click.argument("scene")
@click.option("--port", type=click.IntRange(0, 65535), default=DEFAULT_PORT, show_default=True,
              help="TCP port (0: any free one; the URL is printed).")
@click.option("--host", default="127.0.0.1", show_default=True,
              help="Address to listen on; anything but loopback is reachable from elsewhere.")
@click.option("--no-browser", is_flag=True, help="Do not open the page in a browser.")
@scene_options
@click.option("--device", help="OpenCL device for the T-Buffer.")
@click.option("--threads", type=int, help="Ray-tracer threads (default: every core).")
def command(scene, port, host, no_browser, width, height, beta, time_, device, threads):
    """Interactive viewer of SCENE in the browser (T-Buffer and ray tracer, live controls)."""
    check_count_flag(threads, "--threads")
    sc = load_cli_scene(scene, width, height, beta, time_)
    if not is_loopback(host):
        click.echo(f"warning: listening on {host}, not loopback: anyone who can reach it can "
                   "use this viewer", err=True)
    viewer = Viewer(sc, device, threads)
    try:
        asyncio.run(serve(viewer, host, port, not no_browser))
    except KeyboardInterrupt:
        signal.signal(signal.SIGINT, _stop_now)   # a second Ctrl-C: out at once
        if viewer.stop():             # a render in flight: do not wait for it (nor at exit)
            _stop_now()
        click.echo("tbuffer view: stopped", err=True)
        # a Ctrl-C that landed inside one of the server's tasks left it holding the
        # KeyboardInterrupt, which asyncio would log as "Task exception was never retrieved"
        # with a traceback when the task is collected at exit: after a stop there is nothing
        # to report
        logging.getLogger("asyncio").setLevel(logging.CRITICAL)
        # from here only the interpreter's exit (ms): ignore Ctrl-C (Python would otherwise
        # restore the default action while it finalises, and a second one would kill it)
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        # and every object left out of the garbage collector's reach: its last collection at
        # exit walks all that the renderers and their imports made (numba's, PoCL's), ~1 s
        # of the stop here, to free memory the process's exit frees anyway (objects not in
        # cycles are still freed, and their finalisers run, as modules are torn down)
        gc.freeze()
    finally:
        viewer.stop()
