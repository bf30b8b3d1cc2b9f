"""Property-based fuzzing of `tbuffer view`'s two request surfaces (issue 29, item 1):
GET /frame queries and WebSocket messages. Shared by tests/test_fuzz_view.py (seeded quick
and slow runs) and bench/fuzz.py (`--surface view`, N cases).

The server runs in process (its event loop on a thread) with the renderers it is given.
The property, per case:
- /frame: a 200 whose PNG has exactly the pixels of the same scene rendered in process
  (tbuffer.tools.view.parse_query's scene, the CLI's preview), whose RGB is finite; or a 400
  whose body is one line, the message parse_query (or the render) raises in process.
- a WebSocket message: a valid request is answered with its frame (JPEG, then the PNG with
  the in-process pixels); anything else with one {"error": one line} text message, or (an
  oversized or non-UTF-8 text message: the protocol's own errors) the socket closed with
  1009 or 1007; the next connection is served as usual.
- never a 500, a log record of WARNING or above (aiohttp's "Error handling request"
  traceback included) or a RuntimeWarning (numpy's overflow warnings are errors while the
  fuzz runs: a warning in a render is a 500 and fails the case).
"""
from __future__ import annotations

import asyncio
import contextlib
import io
import json
import logging
import threading
import urllib.error
import urllib.request
import warnings
from dataclasses import dataclass
from urllib.parse import quote

import aiohttp
import numpy as np
from hypothesis import given
from hypothesis import strategies as st
from multidict import MultiDict

import fuzzing

SCENE = """
[camera]
position = [0.0, 0.5, 4.0]
width = 12
height = 8
[[frames]]
name = "ship"
beta = [0.5, 0.0, 0.0]
[[objects]]
shape = "sphere"
frame = "ship"
center = [0.0, 0.0, -2.0]
subdivisions = 2
[[objects]]
shape = "box"
center = [1.5, 0.0, -3.0]
size = [1.0, 1.0, 1.0]
[[lights]]
position = [0.0, 5.0, 0.0]
intensity = [40.0, 40.0, 40.0]
"""


class FuzzFailure(AssertionError):
    pass


# ----------------------------------------------------------------------------- strategies

NUMBERS = ["0", "-0", "1", "0.5", "2.5", "-3", "15", "1e308", "-1e308", "1e30", "-1e30",
           "1.0000001e30", "1e29", "1e-308", "5e-324", "1e309", "nan", "NaN", "inf", "-inf",
           "infinity", "", " ", "1_000", "0x10", "١٢", "１２", "1e", "--1", "9" * 400,
           "0." + "0" * 300 + "1", "\u202e1", "🚀", "1,2", "true"]
number = st.one_of(st.sampled_from(NUMBERS), st.floats(allow_nan=True).map(repr),
                   st.floats(-20, 20).map(repr), st.integers(-10**6, 10**6).map(str),
                   st.text(max_size=6))
small_number = st.one_of(st.floats(-0.7, 0.7).map(lambda v: f"{v:.6g}"), number)
vector = st.one_of(st.lists(small_number, min_size=3, max_size=3).map(",".join),
                   st.lists(number, min_size=0, max_size=5).map(",".join))
side = st.one_of(st.integers(1, 16).map(str), st.sampled_from(
    ["0", "-1", "4097", "4096", "1e3", "10.0", " 8", "8 ", "٨", "99999999999", "9" * 5000, ""]),
    number)
VALUES = {
    "beta": vector, "beta.ship": vector, "time": st.one_of(st.floats(-50, 50).map(repr), number),
    "width": side, "height": side,
    "renderer": st.sampled_from(["tbuffer", "raytrace", "TBUFFER", "", "embree", "ray trace"]),
    "fov": st.one_of(st.floats(1, 170).map(repr), number),
    "position": st.one_of(st.lists(st.floats(-6, 6).map(repr), min_size=3, max_size=3)
                          .map(",".join), vector),
    "look_at": vector,
    "doppler": st.sampled_from(["0", "1", "true", "FALSE", "yes", ""]),
    "searchlight": st.sampled_from(["0", "1", "true", "false", "2"]),
    "shadows": st.sampled_from(["0", "1", "True", "no"]),
}
junk_key = st.one_of(st.sampled_from(["beta.nowhere", "beta.", "Time", "scene", "path",
                                      "../x", "ü", "\x00", "width[]"]), st.text(max_size=6))


@st.composite
def queries(draw) -> list[tuple[str, str]]:
    """A /frame query as (key, value) pairs: known keys mostly, a junk key or a repeated
    one now and then; sizes mostly small so a valid case renders in a few ms."""
    keys = draw(st.lists(st.sampled_from(list(VALUES)), max_size=5, unique=True))
    pairs = [(k, draw(VALUES[k])) for k in keys]
    if "width" not in keys and draw(st.integers(0, 9)) == 0:
        pairs.append(("width", draw(side)))
    r = draw(st.integers(0, 19))
    if r == 0:
        pairs.append((draw(junk_key), draw(number)))
    elif r == 1 and pairs:
        pairs.append(pairs[0])
    return pairs


json_scalar = st.one_of(st.none(), st.booleans(), st.integers(-2**70, 2**70),
                        st.floats(allow_nan=True), st.text(max_size=8))
json_junk = st.recursive(json_scalar, lambda inner: st.one_of(
    st.lists(inner, max_size=3), st.dictionaries(st.text(max_size=5), inner, max_size=3)),
    max_leaves=6)


@st.composite
def ws_messages(draw):
    """("text", str) | ("bytes", bytes) | ("raw_text", bytes: a text frame of any bytes)."""
    r = draw(st.integers(0, 19))
    if r < 11:                            # a request: its params as a query's
        params = dict(draw(queries()))
        if draw(st.integers(0, 5)) == 0:
            params[draw(st.text(max_size=4))] = draw(json_junk)
        msg = {"seq": draw(st.one_of(st.integers(0, 10**6), json_junk)), "params": params}
        if draw(st.integers(0, 4)) == 0:
            msg["compare"] = draw(json_junk)
        return "text", json.dumps(msg)
    if r < 14:                            # wrong shapes and types
        return "text", json.dumps(draw(st.one_of(
            json_junk, st.fixed_dictionaries({"params": json_junk}),
            st.fixed_dictionaries({"seq": json_junk, "params": st.dictionaries(
                st.sampled_from(list(VALUES)), json_junk, max_size=3)}))))
    if r < 16:
        return "text", draw(st.sampled_from(["", "{", "nul\x00", "[]", "{}", "null", "NaN",
                                             '{"params": {"time": 1e999}}']))
    if r == 16:                           # oversized (the limit is 64 KiB)
        return "text", '{"params": {"time": "' + "1" * draw(st.integers(65536, 200000)) + '"}}'
    if r == 17:
        return "bytes", draw(st.binary(max_size=64))
    return "raw_text", draw(st.sampled_from([b"\xff\xfe", b'{"params": "\xc3"}', b"\xed\xa0\x80"]))


# ----------------------------------------------------------------------------- the server

class LogRecords(logging.Handler):
    def __init__(self):
        super().__init__(logging.WARNING)
        self.records: list[str] = []

    def emit(self, record):
        self.records.append(f"{record.name}: {record.getMessage()}"
                            + (" (with a traceback)" if record.exc_info else ""))


@dataclass
class Served:
    viewer: object
    loop: asyncio.AbstractEventLoop
    url: str
    log: LogRecords

    def run(self, coro, timeout=120):
        return asyncio.run_coroutine_threadsafe(coro, self.loop).result(timeout)


@contextlib.contextmanager
def serving(renderers: dict | None = None, settle: float = 0.01):
    """The viewer of SCENE on a free loopback port, its event loop on a thread, RuntimeWarnings
    as errors and every WARNING+ log record kept; yields a Served."""
    import tempfile
    from pathlib import Path

    import tbuffer
    from tbuffer.tools import view as V
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "fuzz_view.toml"
        path.write_text(SCENE)
        viewer = V.Viewer(tbuffer.load_scene(path), renderers=renderers)
        handler = LogRecords()
        logging.getLogger().addHandler(handler)
        loop = asyncio.new_event_loop()
        settle_before, V.SETTLE_SECONDS = V.SETTLE_SECONDS, settle
        runner, url = loop.run_until_complete(V.start_server(viewer, "127.0.0.1", 0))
        thread = threading.Thread(target=loop.run_forever, daemon=True)
        thread.start()
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("error", RuntimeWarning)
                yield Served(viewer, loop, url, handler)
        finally:
            asyncio.run_coroutine_threadsafe(runner.cleanup(), loop).result(10)
            loop.call_soon_threadsafe(loop.stop)
            thread.join(10)
            viewer.executor.shutdown()
            V.SETTLE_SECONDS = settle_before
            logging.getLogger().removeHandler(handler)


def expected(served: Served, params) -> tuple[str, object]:
    """What the server must answer, computed in process on the render thread (the
    renderers are not thread-safe): ("error", message) or ("frame", (rgb8, request))."""
    from tbuffer.errors import TBufferError
    from tbuffer.tools import view as V

    def on_thread():
        try:
            req = V.parse_query(served.viewer.scene, MultiDict(params))
            img = served.viewer.renderer(req.renderer).render(req.scene)
        except TBufferError as e:
            return "error", V.one_line(e)
        if not np.isfinite(img.rgb).all():
            raise FuzzFailure(f"NaN or inf in RGB for {params!r}")
        return "frame", (served.viewer.preview(img, req.scene), req)
    return served.viewer.executor.submit(on_thread).result(120)


def pixels(png: bytes) -> np.ndarray:
    from PIL import Image
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))


def _check_log(served: Served, what: str):
    if served.log.records:
        records, served.log.records[:] = list(served.log.records), []
        raise FuzzFailure(f"{what}: the server logged {records}")


def check_frame(served: Served, pairs: list[tuple[str, str]]) -> str:
    """One /frame query (the property above); returns its outcome, "image" or "error"."""
    query = "&".join(f"{quote(k, safe='')}={quote(v, safe='')}" for k, v in pairs)
    try:
        with urllib.request.urlopen(served.url + "frame?" + query, timeout=120) as r:
            status, body = r.status, r.read()
    except urllib.error.HTTPError as e:
        status, body = e.code, e.read()
    _check_log(served, f"/frame?{query}")
    kind, want = expected(served, pairs)
    if kind == "error":
        text = body.decode("utf-8", "replace")
        if status != 400 or text != want:
            raise FuzzFailure(f"/frame?{query}: {status} {text[:300]!r}, expected 400 {want!r}")
        if "\n" in text or not text or "Traceback" in text:
            raise FuzzFailure(f"/frame?{query}: 400 body is not one line: {text[:300]!r}")
        return "error"
    if status != 200:
        raise FuzzFailure(f"/frame?{query}: {status} {body[:300]!r}, expected the frame")
    got = pixels(body)
    if got.shape != want[0].shape or not np.array_equal(got, want[0]):
        raise FuzzFailure(f"/frame?{query}: the PNG differs from the in-process render")
    return "image"


async def _ws_case(url: str, kind: str, data, timeout: float = 60):
    """Send one message on a fresh socket; ("close", code) or ("error", text) or
    ("frame", [unpacked binary messages up to the PNG])."""
    from tbuffer.tools.view import unpack_frame
    got = []
    async with aiohttp.ClientSession() as s:
        async with s.ws_connect(url.replace("http", "ws") + "ws", max_msg_size=0) as ws:
            if kind == "text":
                await ws.send_str(data)
            elif kind == "bytes":
                await ws.send_bytes(data)
            else:                         # a text frame whose payload is not UTF-8
                await ws._writer.send_frame(data, aiohttp.WSMsgType.TEXT)
            while True:
                msg = await asyncio.wait_for(ws.receive(), timeout)
                if msg.type in (aiohttp.WSMsgType.CLOSE, aiohttp.WSMsgType.CLOSED,
                                aiohttp.WSMsgType.CLOSING):
                    return "close", ws.close_code, got
                if msg.type == aiohttp.WSMsgType.TEXT:
                    return "error", msg.data, got
                head, images = unpack_frame(msg.data)
                got.append((head, images))
                if head["lossless"]:
                    return "frame", None, got


def check_ws(served: Served, message) -> str:
    """One WebSocket message (the property above); returns its outcome."""
    from tbuffer.tools import view as V
    kind, data = message
    what = f"WebSocket {kind} message {str(data)[:200]!r}"
    outcome, value, frames = served.run(_ws_case(served.url, kind, data))
    _check_log(served, what)
    if kind == "text" and len(data.encode()) > (1 << 16):
        if outcome != "close" or value != 1009:
            raise FuzzFailure(f"{what}: {outcome} {value!r}, expected close 1009 (too big)")
        return "refused"
    if kind == "raw_text":
        if outcome != "close" or value != 1007:
            raise FuzzFailure(f"{what}: {outcome} {value!r}, expected close 1007 (not UTF-8)")
        return "refused"
    if kind == "bytes":
        if outcome != "error" or "text" not in json.loads(value)["error"]:
            raise FuzzFailure(f"{what}: {outcome} {value!r}, expected a text-only error")
        return "error"
    try:
        msg = json.loads(data)
    except ValueError:
        msg = None
    params = msg.get("params", {}) if isinstance(msg, dict) else None
    if not isinstance(params, dict):
        want = ("error", "a request is a JSON object with a 'params' object")
    else:
        want = expected(served, [(str(k), str(v)) for k, v in params.items()])
        if want[0] == "frame" and bool(msg.get("compare")):
            cam = want[1][1].scene.camera
            if cam.width * cam.height > V.MAX_COMPARE_PIXELS:
                want = ("error", "compare renders both renderers")
    if want[0] == "error":
        err = json.loads(value)["error"] if outcome == "error" else None
        if err is None or not err.startswith(want[1]) or "\n" in err or "internal" in err:
            raise FuzzFailure(f"{what}: {outcome} {value!r}, expected the error {want[1]!r}")
        return "error"
    if outcome != "frame":
        raise FuzzFailure(f"{what}: {outcome} {value!r}, expected a frame")
    head, images = frames[-1]
    name = want[1][1].renderer
    if head["params"] != {str(k): str(v) for k, v in params.items()} or head["format"] != "png":
        raise FuzzFailure(f"{what}: the PNG's header {head!r} is not the request's")
    if not np.array_equal(pixels(images[name]), want[1][0]):
        raise FuzzFailure(f"{what}: the PNG differs from the in-process render")
    return "image"


any_view_case = st.one_of(queries().map(lambda q: ("frame", q)),
                          ws_messages().map(lambda m: ("ws", m)))


def check_view_case(served: Served, case) -> str:
    surface, value = case
    return ("frame " if surface == "frame" else "ws ") + (
        check_frame(served, value) if surface == "frame" else check_ws(served, value))


def fuzz_view(n: int, renderers: dict | None = None, on_case=None):
    """n seeded cases (queries and WebSocket messages); on_case(case, outcome) after each."""
    with serving(renderers) as served:
        @fuzzing.fuzz_settings(n)
        @given(any_view_case)
        def prop(case):
            outcome = check_view_case(served, case)
            if on_case is not None:
                on_case(case, outcome)
        prop()
