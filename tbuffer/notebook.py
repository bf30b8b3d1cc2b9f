"""Jupyter helpers (imported on first use: `tbuffer.notebook.render(...)` after `import tbuffer`).

    img = tbuffer.notebook.render("teapot", width=256, height=256)   # shows itself
    img.show("rgb", "T", "OBJ")                                       # channels, with scales
    v = tbuffer.notebook.view("teapot")                               # the viewer, in an IFrame
    tbuffer.notebook.animate("teapot", frames=24, time=(6, 20))       # an inline video

An Image displays itself (`Image._repr_png_`: the pixels `tbuffer render -o x.png` writes);
the objects returned here display themselves too (`_repr_png_`, `_repr_html_`), so nothing
needs IPython itself.
"""
from __future__ import annotations

import asyncio
import base64
import html
import tempfile
import threading
from pathlib import Path

from .errors import TBufferError
from .image import PNG, Image, channel_panels
from .scene import Scene

RENDERERS = ("tbuffer", "raytrace")
_renderers: dict = {}        # one renderer of each kind per kernel (kernels built once)


def _scene(scene, width=None, height=None, beta=None, time=None) -> Scene:
    """A Scene (a copy) from a Scene, a built-in name or a .toml path, with the CLI's
    overrides; beta: (bx, by, bz) for every moving frame or {NAME: (bx, by, bz)} for some."""
    from .scene import load_scene
    every, named = (None, beta) if isinstance(beta, dict) else (beta, {})
    if isinstance(scene, Scene):
        sc = scene.with_overrides(width=width, height=height, beta=every, time=time)
    else:
        sc = load_scene(scene, width=width, height=height, beta=every, time=time)
    for name, b in named.items():
        sc.set_frame_beta(name, b, f"beta[{name!r}]")
    return sc


def _check_renderer(name: str) -> None:
    if name not in RENDERERS:
        raise TBufferError(f"renderer must be one of {', '.join(RENDERERS)}, got {name!r}")


def get_renderer(name: str = "tbuffer"):
    """The notebook's T-Buffer Renderer or RayTracer, made once (on the calling thread)."""
    _check_renderer(name)
    if name not in _renderers:
        if name == "tbuffer":
            from .pipeline.renderer import Renderer
            _renderers[name] = Renderer()
        else:
            from raytrace_ref import RayTracer
            _renderers[name] = RayTracer()
    return _renderers[name]


def render(scene, renderer: str = "tbuffer", width=None, height=None, beta=None,
           time=None) -> Image:
    """Render `scene` (a Scene, a built-in name or a .toml path) and return the Image; as
    the last expression of a cell it shows itself. beta: (bx, by, bz) for every moving frame,
    or {NAME: (bx, by, bz)} for the frames named."""
    sc = _scene(scene, width, height, beta, time)
    return get_renderer(renderer).render(sc)


# ----------------------------------------------------------------------------- channels

# The channel panels are the Image's own display (Image.show, tbuffer/image.py).
channels = channel_panels


# ----------------------------------------------------------------------------- viewer

class ViewerHandle:
    """A running `tbuffer view` server (its own thread and event loop); the notebook shows
    its page in an IFrame. stop() ends it (so does the kernel's exit)."""

    def __init__(self, viewer, url: str, loop, thread, width: int, height: int):
        self.viewer, self.url, self._loop, self._thread = viewer, url, loop, thread
        self.width, self.height = width, height

    def _repr_html_(self) -> str:
        if not self._thread.is_alive():
            return f"<p>tbuffer viewer at {html.escape(self.url)}: stopped</p>"
        src = html.escape(self.url, quote=True)
        return (f'<iframe src="{src}" width="{self.width}" height="{self.height}" '
                f'style="border: 1px solid #ccc" title="tbuffer view"></iframe>'
                f'<p><a href="{src}" target="_blank">{html.escape(self.url)}</a> '
                f'(tbuffer view: call .stop() to end it)</p>')

    def __repr__(self) -> str:
        return f"<tbuffer viewer at {self.url}>"

    def stop(self, timeout: float = 10.0) -> None:
        if self._thread.is_alive():
            self._loop.call_soon_threadsafe(self._loop.stop)
            self._thread.join(timeout)
        self.viewer.stop()


def view(scene, width=None, height=None, beta=None, time=None, port: int = 0,
         host: str = "127.0.0.1", frame_width: int = 1000, frame_height: int = 720,
         timeout: float = 60.0) -> ViewerHandle:
    """Serve the interactive viewer (`tbuffer view`, docs/viewer.md) of `scene` from a
    background thread and return a handle the notebook shows as an IFrame of its page
    (frame_width x frame_height pixels). port 0: any free one. The page is loaded by the
    browser showing the notebook, so the kernel must run on that machine (or forward the
    port; `host` other than loopback makes it reachable from elsewhere)."""
    from .pipeline.renderer import Renderer
    from .tools.view import Viewer, start_server
    sc = _scene(scene, width, height, beta, time)
    # made here, on the kernel's main thread, where creating the OpenCL context can put
    # Python's signal handlers back (PoCL's LLVM takes SIGINT over): the kernel's interrupt
    # keeps working. The viewer's thread is then the only one that uses it.
    viewer = Viewer(sc, renderers={"tbuffer": Renderer()})
    loop = asyncio.new_event_loop()
    started = threading.Event()
    state: dict = {}

    def serve():
        asyncio.set_event_loop(loop)
        try:
            state["runner"], state["url"] = loop.run_until_complete(
                start_server(viewer, host, port))
        except BaseException as e:          # reported by view() on the caller's thread
            state["error"] = e
            started.set()
            loop.close()
            return
        started.set()
        try:
            loop.run_forever()
        finally:
            loop.run_until_complete(state["runner"].cleanup())
            loop.close()

    thread = threading.Thread(target=serve, name="tbuffer-notebook-view", daemon=True)
    thread.start()
    if not started.wait(timeout):
        raise TBufferError(f"the viewer did not start within {timeout:g} s")
    if "error" in state:
        viewer.stop()
        raise state["error"]
    return ViewerHandle(viewer, state["url"], loop, thread, frame_width, frame_height)


# ----------------------------------------------------------------------------- animation

class Animation:
    """A video (MP4) or GIF a notebook plays inline (`_repr_html_`); save(path) writes it."""

    def __init__(self, data: bytes, fmt: str, frames: int, width: int, height: int):
        self.data, self.format, self.frames = data, fmt, frames
        self.width, self.height = width, height

    @property
    def mime(self) -> str:
        return "image/gif" if self.format == "gif" else f"video/{self.format}"

    def _repr_html_(self) -> str:
        src = f"data:{self.mime};base64,{base64.b64encode(self.data).decode()}"
        if self.format == "gif":
            return f'<img src="{src}" width="{self.width}" height="{self.height}">'
        return (f'<video src="{src}" width="{self.width}" height="{self.height}" controls '
                'autoplay loop muted playsinline></video>')

    def save(self, path) -> Path:
        return PNG.save(self, path)       # the same bytes-to-file writer


def animate(scene, frames: int = 24, time=None, fps: float = 12.0, renderer: str = "tbuffer",
            format: str = "mp4", width=None, height=None, beta=None, exposure=None,
            tonemap=None, workers: int | None = None) -> Animation:
    """A time sweep of `scene` played inline: `frames` imaging times from time[0] to time[1]
    (both included; time is required), rendered by the batch machinery as
    `tbuffer render SCENE --frames N --time A:B -o x.mp4` does (worker processes), as MP4
    (HTML5 video) or GIF. exposure, tonemap: as the CLI's (default: its preview defaults,
    one exposure for the whole video)."""
    from .tools.batch import render_animation
    from .tools.cli import preview_defaults
    _check_renderer(renderer)
    if format not in ("mp4", "gif"):
        raise TBufferError(f"format must be 'mp4' or 'gif', got {format!r}")
    if time is None or len(time) != 2:
        raise TBufferError(f"time must be (start, end), the first and last frames' imaging "
                           f"times, got {time!r}")
    if isinstance(frames, bool) or not isinstance(frames, int) or frames < 1:
        raise TBufferError(f"frames must be a whole number >= 1, got {frames!r}")
    sc = _scene(scene, width, height, beta)
    e, t = preview_defaults(sc)
    with tempfile.TemporaryDirectory(prefix="tbuffer-animate-") as tmp:
        out = Path(tmp) / f"animation.{format}"
        n = render_animation(sc, out, renderer, frames, (float(time[0]), float(time[1])),
                             fps=fps, exposure=e if exposure is None else exposure,
                             tonemap=tonemap or t, workers=workers, quiet=True)
        data = out.read_bytes()
    return Animation(data, format, n, sc.camera.width, sc.camera.height)
