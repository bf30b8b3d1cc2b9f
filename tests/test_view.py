"""`tbuffer view`: GET /frame has the pixels of `tbuffer render|raytrace` under the same
overrides, bad queries are 400s the server survives, the WebSocket sends the latest request
(JPEG, then PNG once the settings rest; or raw RGBA rows, once), and the page in a real
headless Chromium shows what /frame returns for its settings and drops malformed frames.

The quick tests serve in-process, on a thread, with the session's renderers; the `slow`
ones run `tbuffer view` in a subprocess (CLI errors, --host warning, Ctrl-C)."""
from __future__ import annotations

import asyncio
import base64
import contextlib
import http.client
import io
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path
from urllib.parse import parse_qsl, urlencode

import aiohttp
import numpy as np
import pytest

import tbuffer
from conftest import run_main
from tbuffer.image import preview_rgb8
from tbuffer.tools import view as V
from tbuffer.tools.cli import preview_defaults

# The page tests of every file on one pytest-xdist worker (one Chromium a run, its start
# and SwiftShader's first WebGL2 page paid once): test_view.py, test_view_webgl.py,
# test_cross_origin.py, and the browser tests of test_opengl.py and test_report_page.py.
pytestmark = pytest.mark.xdist_group("browser")

REPO = Path(__file__).resolve().parents[1]
SCENE = """
[camera]
width = 64
height = 48
[render]
ambient = 0.1
[[frames]]
name = "ship"
beta = [0.5, 0.0, 0.0]
[[frames]]
name = "rock"
beta = [0.0, 0.3, 0.0]
[[frames]]
name = "a&b <i>"               # no objects: a name for the page to show as it is
beta = [0.2, 0.1, 0.0]         # a direction off the sliders' whole degrees
[[objects]]
shape = "sphere"
frame = "ship"
center = [0.0, 0.0, -6.0]
subdivisions = 3
[[objects]]
shape = "box"
frame = "rock"
center = [2.0, 0.0, -8.0]
size = [1.0, 1.0, 1.0]
color = [0.9, 0.3, 0.2]
[[lights]]
position = [0.0, 5.0, 0.0]
intensity = [40.0, 40.0, 40.0]
"""


@pytest.fixture(scope="module")
def scene_path(tmp_path_factory):
    path = tmp_path_factory.mktemp("view") / "ships.toml"
    path.write_text(SCENE)
    return path


@contextlib.contextmanager
def serving(viewer):
    """The viewer's app on a free loopback port, its event loop on a thread; yields the URL."""
    loop = asyncio.new_event_loop()
    runner, url = loop.run_until_complete(V.start_server(viewer, "127.0.0.1", 0))
    thread = threading.Thread(target=loop.run_forever, daemon=True)
    thread.start()
    try:
        yield url
    finally:
        asyncio.run_coroutine_threadsafe(runner.cleanup(), loop).result(10)
        loop.call_soon_threadsafe(loop.stop)
        thread.join(10)
        viewer.executor.shutdown()


@pytest.fixture(scope="module")
def server(scene_path, renderer, tracer):
    viewer = V.Viewer(tbuffer.load_scene(scene_path),
                      renderers={"tbuffer": renderer, "raytrace": tracer})
    with serving(viewer) as url:
        yield url


def get(url: str, timeout: float = 60, headers=None) -> tuple[int, str, bytes]:
    """(status, content type, body) of a GET, error statuses included."""
    try:
        with urllib.request.urlopen(urllib.request.Request(url, headers=headers or {}),
                                    timeout=timeout) as r:
            return r.status, r.headers.get_content_type(), r.read()
    except urllib.error.HTTPError as e:
        return e.code, e.headers.get_content_type(), e.read()


def pixels(png: bytes) -> np.ndarray:
    from PIL import Image
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))


def frame(url: str, **query) -> np.ndarray:
    status, ctype, body = get(url + "frame?" + urlencode(query))
    assert (status, ctype) == (200, "image/png"), body[:300]
    return pixels(body)


def cli_preview(scene, img) -> np.ndarray:
    """What `tbuffer render|raytrace SCENE -o x.png` writes for this image."""
    return preview_rgb8(img.rgb, *preview_defaults(scene))


def test_frame_has_the_pixels_of_tbuffer_render(server, scene_path, renderer):
    # the CLI's overrides, exactly as `tbuffer render` applies them
    for query in ({}, {"beta": "0.8,0,0", "time": "2"}, {"width": "40", "height": "30"}):
        overrides = {"beta": [float(x) for x in query["beta"].split(",")] if "beta" in query else None,
                     "time": float(query["time"]) if "time" in query else None,
                     "width": int(query["width"]) if "width" in query else None,
                     "height": int(query["height"]) if "height" in query else None}
        sc = tbuffer.load_scene(scene_path, **overrides)
        np.testing.assert_array_equal(frame(server, **query), cli_preview(sc, renderer.render(sc)))
    # the page's further settings: one frame's velocity, the camera, the render toggles
    sc = tbuffer.load_scene(scene_path)
    sc.frames[2].beta = np.array([0.0, 0.0, 0.6])
    sc.camera.fov, sc.camera.position = 45.0, np.array([1.0, 1.0, 2.0])
    sc.render.doppler = sc.render.searchlight = sc.render.shadows = True
    served = frame(server, **{"beta.rock": "0,0,0.6", "fov": "45", "position": "1,1,2",
                              "doppler": "1", "searchlight": "true", "shadows": "1"})
    np.testing.assert_array_equal(served, cli_preview(sc, renderer.render(sc)))


def test_frame_has_the_pixels_of_tbuffer_raytrace(server, scene_path, tracer):
    sc = tbuffer.load_scene(scene_path, beta=[0.3, 0.0, 0.0])
    np.testing.assert_array_equal(frame(server, renderer="raytrace", beta="0.3,0,0"),
                                  cli_preview(sc, tracer.render(sc)))


def test_frame_has_the_pixels_of_fresh_renderers(server, scene_path):
    """Against renderers made for this test alone (not the server's warm ones), with the
    Doppler and shadow toggles too."""
    from raytrace_ref import RayTracer
    query = {"beta": "0.6,0.2,0", "time": "0.5", "doppler": "1", "shadows": "1"}
    sc = tbuffer.load_scene(scene_path, beta=[0.6, 0.2, 0.0], time=0.5)
    sc.render.doppler = sc.render.shadows = True
    for name, make in (("tbuffer", tbuffer.Renderer), ("raytrace", RayTracer)):
        np.testing.assert_array_equal(frame(server, renderer=name, **query),
                                      cli_preview(sc, make().render(sc)), err_msg=name)


@pytest.mark.parametrize("jit", [False, True])
@pytest.mark.parametrize("exposure", [0.0, -1.3, 2.7, "auto", 130.0])
def test_fast_preview_is_preview_rgb8_bit_for_bit(exposure, jit):
    from functools import partial

    from tbuffer.image import _preview_table, exposure_stops
    from tbuffer.image import preview_rgb8_fast as fast
    preview_rgb8_fast = partial(fast, jit=jit)
    rng = np.random.default_rng(7)
    rgb = (rng.standard_normal((96, 64, 3)) * np.exp(rng.uniform(-25, 6, (96, 64, 3))))
    rgb = rgb.astype(np.float32)
    rgb[0, :8, 0] = [np.nan, np.inf, -np.inf, -0.0, 0.0, 1e-45, 3e38, -3e38]
    stops = exposure_stops(rgb, exposure)
    if stops > 120:           # the subnormals' buckets span several 8-bit steps: no table
        assert _preview_table(stops) is None
        np.testing.assert_array_equal(preview_rgb8_fast(rgb, exposure), preview_rgb8(rgb, exposure))
        return
    _, step = _preview_table(stops)
    # every float where the 8-bit value steps up, and the float just below it
    steps = step[np.isfinite(step)]
    edges = np.concatenate([steps, np.nextafter(steps, np.float32(0))]).astype(np.float32)
    for x in (rgb, edges.reshape(-1, 1, 1).repeat(3, axis=2)):
        np.testing.assert_array_equal(preview_rgb8_fast(x, stops), preview_rgb8(x, stops))
    np.testing.assert_array_equal(preview_rgb8_fast(rgb, exposure), preview_rgb8(rgb, exposure))
    assert len(steps) == 255 or exposure == "auto"    # auto: 3e38 darkens all but the top
    np.testing.assert_array_equal(preview_rgb8_fast(rgb, exposure, "reinhard"),
                                  preview_rgb8(rgb, exposure, "reinhard"))


def test_fast_preview_of_a_nearly_black_image_with_auto_exposure():
    from tbuffer.image import exposure_stops, preview_rgb8_fast
    rgb = np.full((4, 4, 3), 1e-38, np.float32)
    rgb[0, 0] = [2e-38, 5e-39, 1e-40]
    assert exposure_stops(rgb, "auto") > 122
    np.testing.assert_array_equal(preview_rgb8_fast(rgb, "auto"), preview_rgb8(rgb, "auto"))


BAD_QUERIES = [
    ("beta=a,b,c", "beta must be a finite number"),
    ("beta=nan,0,0", "beta must be a finite number"),
    ("beta=0.5,0,%D9%A1", "beta must be a finite number"),     # an Arabic-Indic digit one
    ("beta=0.5,0", "three comma-separated numbers"),
    ("beta=0.9,0.9,0", ">= 1"),
    ("beta.ship=1,0,0", ">= 1"),
    ("time=nan", "finite number"),
    ("time=soon", "finite number"),
    ("time=inf", "finite number"),
    ("time=" + "1" * 400, "finite number"),                   # float() gives inf
    ("width=0", "from 1 to 4096"),
    ("width=-5", "from 1 to 4096"),
    ("height=100000", "from 1 to 4096"),
    ("width=1.5", "whole number"),
    ("width=%C2%B2", "whole number"),                         # superscript two: isdigit()
    ("height=%D9%A1%D9%A2", "whole number"),                  # Arabic-Indic twelve
    ("width=" + "9" * 5000, "whole number"),                  # int() refuses 4300+ digits
    ("width=" + "0" * 20 + "8", "whole number"),
    ("renderer=pbrt", "renderer must be one of tbuffer, raytrace"),
    ("bogus=1", "unknown parameter 'bogus'"),
    ("beta.nosuchframe=0,0,0", "unknown parameter"),
    ("time=1&time=2", "more than once"),
    ("fov=0", "fov"),
    ("doppler=maybe", "doppler must be"),
    ("searchlight=1", "searchlight needs doppler"),
    ("position=0,0,-1&look_at=0,0,-1", "must differ"),
    ("position=0,0,-6", "inside object 0"),               # the camera inside the sphere
    ("position=inf,0,0", "position must be a finite number"),
    ("look_at=0,-nan,0", "look_at must be a finite number"),
    ("position=1e300,0,0", "within +-1e+30"),
    ("position=0,-2e30,0", "within +-1e+30"),
    ("look_at=1e31,0,0", "within +-1e+30"),
]


def test_bad_queries_are_400_with_one_line_and_the_server_goes_on(server):
    for query, message in BAD_QUERIES:
        status, ctype, body = get(server + "frame?" + query)
        text = body.decode()
        assert (status, ctype) == (400, "text/plain"), (query, status, text)
        assert message in text and "\n" not in text.strip() and "Traceback" not in text, (query, text)
        assert get(server + "frame?width=8&height=8")[0] == 200, query


def test_fixed_routes_only(server):
    status, ctype, body = get(server)
    assert (status, ctype) == (200, "text/html") and b"tbuffer view" in body
    status, ctype, body = get(server + "scene")
    summary = json.loads(body)
    assert [f["name"] for f in summary["frames"]] == ["ship", "rock", "a&b <i>"]
    assert summary["camera"]["width"] == 64
    for path in ("index.html", "view_page/index.html", "..%2f..%2fetc%2fpasswd", "static/x",
                 "frame/../scene.toml"):
        assert get(server + path)[0] == 404, path
    req = urllib.request.Request(server + "frame", method="POST", data=b"")
    with pytest.raises(urllib.error.HTTPError) as e:
        urllib.request.urlopen(req, timeout=30)
    assert e.value.code == 405


def test_requests_naming_another_host_are_refused(server):
    """DNS rebinding: a page of evil.example, its name resolved to 127.0.0.1, sends its own
    name as the Host."""
    port = int(server.rsplit(":", 1)[1].rstrip("/"))
    for path in ("", "scene", "frame?width=8&height=8", "ws"):
        for host in (f"evil.example:{port}", "evil.example", f"127.0.0.1:{port + 1}",
                     f"localhost.evil.example:{port}"):
            status, _, body = get(server + path, headers={"Host": host})
            assert status == 403 and b"not this viewer's address" in body, (path, host, status)
        for host in (f"127.0.0.1:{port}", f"localhost:{port}", f"[::1]:{port}"):
            assert get(server + path, headers={"Host": host})[0] in (200, 400), (path, host)
    with pytest.raises(aiohttp.WSServerHandshakeError) as e:
        asyncio.run(_exchange(server, [], headers={"Host": f"evil.example:{port}"}))
    assert e.value.status == 403


def test_host_allowed():
    assert V.host_allowed("127.0.0.1:8716", "127.0.0.1", 8716)
    assert V.host_allowed("LOCALHOST:8716", "127.0.0.1", 8716)
    assert not V.host_allowed("127.0.0.1", "127.0.0.1", 8716)            # port 80
    assert V.host_allowed("localhost", "127.0.0.1", 80)
    assert V.host_allowed("[::1]:8716", "::1", 8716)
    assert V.host_allowed("10.1.2.3:8716", "10.1.2.3", 8716)              # --host 10.1.2.3
    assert not V.host_allowed("10.1.2.4:8716", "10.1.2.3", 8716)
    assert V.host_allowed("myhost.lan:8716", "myhost.lan", 8716)
    assert V.host_allowed("192.168.0.9:8716", "0.0.0.0", 8716)            # every address
    assert V.host_allowed("[fe80::1]:8716", "::", 8716)
    assert not V.host_allowed("evil.example:8716", "0.0.0.0", 8716)
    assert not V.host_allowed("evil.example:8716", "127.0.0.1", 8716)


def test_cross_site_requests_are_refused(server):
    for path in ("scene", "frame?width=4096&height=4096&renderer=raytrace", "ws"):
        status, _, body = get(server + path, headers={"Sec-Fetch-Site": "cross-site"})
        assert status == 403 and b"another site" in body, (path, status, body)
    assert get(server, headers={"Sec-Fetch-Site": "cross-site"})[0] == 200   # a link to it
    for site in ("same-origin", "none"):
        assert get(server + "frame?width=8&height=8", headers={"Sec-Fetch-Site": site})[0] == 200


def test_unavailable_renderer_and_internal_errors_are_one_line(scene_path, renderer, monkeypatch,
                                                               caplog):
    monkeypatch.setitem(sys.modules, "raytrace_ref", None)     # import raytrace_ref fails
    viewer = V.Viewer(tbuffer.load_scene(scene_path), renderers={"tbuffer": renderer})
    failures = [RuntimeError("clEnqueueNDRangeKernel failed:\nOUT_OF_RESOURCES")]

    def preview(img, scene):
        if failures:
            raise failures.pop()
        return V.Viewer.preview(viewer, img, scene)
    monkeypatch.setattr(viewer, "preview", preview)
    with serving(viewer) as url:
        status, ctype, body = get(url + "frame?width=8&height=8")
        assert (status, ctype) == (500, "text/plain"), (status, body)
        assert body.decode() == "internal error: RuntimeError: clEnqueueNDRangeKernel failed: OUT_OF_RESOURCES"
        status, ctype, body = get(url + "frame?renderer=raytrace")
        assert (status, ctype) == (503, "text/plain"), (status, body)
        assert body.decode().startswith("the ray tracer is unavailable: ") and b"\n" not in body
        assert get(url + "frame?width=8&height=8")[0] == 200               # still serving
    errors = [r for r in caplog.records if r.name == V.__name__]
    assert len(errors) == 1 and "RuntimeError" in errors[0].getMessage(), errors
    assert "\n" not in errors[0].getMessage() and not errors[0].exc_info


unpack = V.unpack_frame            # a WebSocket frame message -> (header, {name: bytes})


async def _exchange(url: str, batches: list, origin=None, headers=None, timeout=60) -> list:
    """Send each batch of requests at once, then collect messages until an error or the PNG
    of the batch's last seq; returns every message (errors as dicts, frames as unpack())."""
    got = []
    headers = dict(headers or {}) | ({"Origin": origin} if origin else {})
    async with aiohttp.ClientSession() as s:
        async with s.ws_connect(url.replace("http", "ws") + "ws", headers=headers) as ws:
            for batch in batches:
                for r in batch:
                    await ws.send_str(r if isinstance(r, str) else json.dumps(r))
                while True:
                    msg = await asyncio.wait_for(ws.receive(), timeout)
                    if msg.type == aiohttp.WSMsgType.TEXT:
                        got.append(json.loads(msg.data))
                        break
                    assert msg.type == aiohttp.WSMsgType.BINARY, msg
                    got.append(unpack(msg.data))
                    if got[-1][0]["lossless"] and got[-1][0]["seq"] == batch[-1]["seq"]:
                        break
    return got


def test_websocket_sends_the_latest_request_jpeg_then_png(server):
    requests = [{"seq": i, "params": {"time": str(0.1 * i)}} for i in range(1, 21)]
    got = asyncio.run(_exchange(server, [requests]))
    frames = [g for g in got if isinstance(g, tuple)]
    seqs = [h["seq"] for h, _ in frames]
    assert seqs == sorted(seqs) and len(set(seqs)) < 20, seqs    # stale requests were dropped
    head, images = frames[-1]
    assert frames[-2][0]["seq"] == 20 and frames[-2][0]["format"] == "jpeg"
    assert head["format"] == "png" and head["params"] == {"time": "2.0"}
    assert set(head["timings"]["tbuffer"]) >= {"scan", "tbuffer", "shading", "total"}
    np.testing.assert_array_equal(pixels(images["tbuffer"]), frame(server, time="2.0"))


def rgba_pixels(data: bytes, height: int, width: int) -> np.ndarray:
    """An RGBA8_MIME image -> its RGB pixels; its alpha must be 255 throughout."""
    rgba = np.frombuffer(data, np.uint8).reshape(height, width, 4)
    assert np.all(rgba[..., 3] == 255)
    return rgba[..., :3]


def test_websocket_rgba8_sends_each_frame_once_as_its_raw_rows(server):
    """"encoding": "rgba8": one message per frame rendered, lossless at once (no PNG after
    it), the image as height x width x 4 bytes: /frame's PNG pixels, alpha 255."""
    requests = [{"seq": i, "params": {"time": str(0.1 * i)}, "encoding": "rgba8"}
                for i in range(1, 11)]
    got = asyncio.run(_exchange(server, [requests, [requests[-1] | {"seq": 11, "compare": True}]]))
    frames = [g for g in got if isinstance(g, tuple)]
    assert all(h["format"] == "rgba8" and h["lossless"] for h, _ in frames)
    seqs = [h["seq"] for h, _ in frames]
    assert len(seqs) == len(set(seqs)) and seqs[-2:] == [10, 11], seqs    # each sent once
    head, images = frames[-2]
    assert head["images"] == [{"name": "tbuffer", "mime": V.RGBA8_MIME, "bytes": 48 * 64 * 4,
                               "width": 64, "height": 48}]
    np.testing.assert_array_equal(rgba_pixels(images["tbuffer"], 48, 64), frame(server, time="1.0"))
    head, images = frames[-1]                    # compare: three images, each its own rows
    assert [im["name"] for im in head["images"]] == ["tbuffer", "raytrace", "heatmap"]
    np.testing.assert_array_equal(rgba_pixels(images["raytrace"], 48, 64),
                                  frame(server, time="1.0", renderer="raytrace"))
    bad = asyncio.run(_exchange(server, [[{"seq": 1, "params": {}, "encoding": "webp"}],
                                         [{"seq": 2, "params": {}, "encoding": ["rgba8"]}]]))
    assert "encoding must be one of jpeg, rgba8, got 'webp'" in bad[0]["error"], bad
    assert "encoding must be one of" in bad[1]["error"], bad


def test_websocket_rgba8_to_a_slow_reader_drops_frames(server):
    """The backpressure rule holds for raw frames too: a client with a 16 KiB receive window
    that asks for 40 frames a second and reads one message every 0.25 s, for a second, gets
    fewer than half the frames it asked for, counting those still buffered when it stops,
    and the last is its latest (bench/view_soak.py's slow client and verdict). 48 KiB
    frames: small enough that, without the rule, the kernel's buffers queue them (checked,
    sent_out returning at once: all 38 came, 34 of them still waiting); 1 MiB ones
    aiohttp's own write limit would hold back."""
    import runpy
    soak = runpy.run_path(str(REPO / "bench" / "view_soak.py"))
    summary = json.loads(get(server + "scene")[2])
    orbit = soak["Orbit"](summary, 0.0, (128, 96))
    slow = asyncio.run(soak["slow_client"](server.replace("http", "ws") + "ws", orbit, 40.0,
                                           time.monotonic() + 1.0, 0.25, encoding="rgba8"))
    assert slow["received"] + slow["backlog"] < slow["sent"] / 2, slow
    assert slow["last"] == slow["sent"], slow


def test_websocket_compare_and_errors(server):
    bad = {"seq": 1, "params": {"width": "0"}}
    both = {"seq": 2, "params": {"beta": "0.4,0,0"}, "compare": True}
    got = asyncio.run(_exchange(server, [["not json"], [bad], [both]]))
    assert "JSON object" in got[0]["error"] and "from 1 to 4096" in got[1]["error"]
    head, images = got[-1]
    assert list(images) == ["tbuffer", "raytrace", "heatmap"]
    assert 0 <= head["metrics"]["flip_mean"] <= 1 and head["metrics"]["prim_agreement"] > 0.9
    np.testing.assert_array_equal(pixels(images["raytrace"]),
                                  frame(server, beta="0.4,0,0", renderer="raytrace"))
    assert pixels(images["heatmap"]).shape == (48, 64, 3)


def test_websocket_compare_is_capped(server):
    big = {"seq": 1, "params": {"width": "4096", "height": "2048"}, "compare": True}
    got = asyncio.run(_exchange(server, [[big]]))
    assert "at most 4194304 pixels (2048 x 2048), got 4096 x 2048" in got[0]["error"], got


def test_websocket_survives_a_failure_while_sending(server, monkeypatch):
    """A failure outside the render (packing the frame) is reported, and the next request
    is served on the same socket."""
    pack, failures = V.pack_frame, [RuntimeError("packing failed")]

    def pack_frame(*args):
        if failures:
            raise failures.pop()
        return pack(*args)
    monkeypatch.setattr(V, "pack_frame", pack_frame)
    got = asyncio.run(_exchange(server, [[{"seq": 1, "params": {"time": "0.3"}}],
                                         [{"seq": 2, "params": {"time": "0.4"}}]], timeout=20))
    assert got[0] == {"error": "internal error: RuntimeError: packing failed"}, got
    assert got[-1][0]["seq"] == 2 and got[-1][0]["lossless"]


def test_websocket_from_another_origin_is_refused(server):
    with pytest.raises(aiohttp.WSServerHandshakeError) as e:
        asyncio.run(_exchange(server, [], origin="http://evil.example"))
    assert e.value.status == 403


# ----------------------------------------------------------------------------- the page

def _wait(browser, script: str, timeout: float = 60):
    from selenium.webdriver.support.ui import WebDriverWait
    return WebDriverWait(browser, timeout, poll_frequency=0.05).until(
        lambda d: d.execute_script(script))


def _shown_png(browser, element="view-main") -> bytes:
    """The pixels of the canvas the page shows, as a PNG."""
    url = browser.execute_script(f"return document.getElementById('{element}').toDataURL('image/png')")
    return base64.b64decode(url.split(",", 1)[1])


def test_page_in_a_browser_shows_frame_for_its_settings(browser, server):
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.keys import Keys
    browser.get(server)
    first = _wait(browser, "const s = window.tbView.shown; return s && s.lossless && s.query")
    before = pixels(_shown_png(browser))
    np.testing.assert_array_equal(before, frame(server, **dict(parse_qsl(first))))
    browser.find_element(By.ID, "time").send_keys(Keys.PAGE_UP)        # a user moves the slider
    query = _wait(browser, "const s = window.tbView.shown; "
                           f"return s && s.lossless && s.query !== {json.dumps(first)} && s.query")
    params = dict(parse_qsl(query))
    assert float(params["time"]) > 1.0, params
    shown = pixels(_shown_png(browser))
    assert not np.array_equal(shown, before)
    np.testing.assert_array_equal(shown, frame(server, **params))
    # compare mode: both renderers and the heat map
    browser.execute_script("const m = document.getElementById('mode'); m.value = 'split';"
                           "m.dispatchEvent(new Event('change'));")
    _wait(browser, "const s = window.tbView.shown; return s && s.lossless && s.images.length === 3")
    np.testing.assert_array_equal(pixels(_shown_png(browser, "view-raytrace")),
                                  frame(server, **(params | {"renderer": "raytrace"})))


MALFORMED = """
const message = (head, extra) => {
  const t = new TextEncoder().encode(typeof head === "string" ? head : JSON.stringify(head));
  const b = new Uint8Array(4 + t.length + extra);
  new DataView(b.buffer).setUint32(0, t.length);
  b.set(t, 4);
  return b.buffer;
};
const rgba = (w, h, bytes, mime) => ({seq: 1e9, params: {}, format: "rgba8", lossless: true,
  timings: {}, info: {}, images: [{name: "tbuffer", mime: mime || RGBA8, bytes: bytes, width: w, height: h}]});
const short = new ArrayBuffer(8);
new DataView(short).setUint32(0, 1000);          // a header longer than the message
const cases = {
  "3 bytes": new ArrayBuffer(3), "header past the end": short,
  "truncated image": message(rgba(2, 2, 16), 16).slice(0, -1),
  "size not width x height x 4": message(rgba(2, 3, 16), 16),
  "negative size": message(rgba(2, 2, -1), 0), "fractional width": message(rgba(1.5, 2, 12), 12),
  "unknown MIME type": message(rgba(2, 2, 16, "text/html"), 16),
  "no images": message({seq: 1e9, images: []}, 0), "not JSON": message("{seq: 1", 0),
  "JSON not an object": message("[1, 2]", 0),
};
const out = {};
for (const [name, buf] of Object.entries(cases)) { view.error = null; receive(buf); out[name] = view.error; }
return out;
"""


def test_page_jpeg_encoding_and_malformed_frame_messages(browser, server):
    """?encoding=jpeg (what the page asks for away from loopback): JPEG while moving, then
    the PNG, whose pixels are /frame's. Each malformed or truncated frame message is dropped
    with one line in the status; the frame shown stays, and the next frames come."""
    browser.get(server + "?encoding=jpeg")
    query = _wait(browser, "const s = window.tbView.shown; "
                           "return s && s.lossless && s.format === 'png' && s.query")
    before = pixels(_shown_png(browser))
    np.testing.assert_array_equal(before, frame(server, **dict(parse_qsl(query))))
    seq = browser.execute_script("return window.tbView.shown.seq")
    errors = browser.execute_script(MALFORMED)
    assert all(e == "a malformed frame message from the server was dropped"
               for e in errors.values()), errors
    time.sleep(0.2)                                  # (a frame drawn would be by now)
    assert browser.execute_script("return window.tbView.shown.seq") == seq
    np.testing.assert_array_equal(pixels(_shown_png(browser)), before)
    assert "malformed" in browser.find_element("id", "status").text
    browser.execute_script("const t = document.getElementById('time-num'); t.value = 2.5;"
                           "t.dispatchEvent(new Event('change'));")
    query = _wait(browser, f"const s = window.tbView.shown; return s.seq > {seq} && s.lossless "
                           "&& s.format === 'png' && s.query")
    np.testing.assert_array_equal(pixels(_shown_png(browser)), frame(server, **dict(parse_qsl(query))))
    assert browser.find_element("id", "status").text == ""
    assert not [e for e in browser.get_log("browser") if e["level"] == "SEVERE"]


def test_page_orbit_fly_play_and_renderer_controls(browser, server):
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By
    browser.get(server)
    shown = "window.tbView.shown && window.tbView.shown.params"
    start = _wait(browser, f"return {shown}")

    def after(action, key):
        """Do `action`; the params of the first frame shown whose `key` has changed."""
        action()
        return _wait(browser, f"const p = {shown}; "
                              f"return p && p[{json.dumps(key)}] !== {json.dumps(start[key])} && p")
    vp = browser.find_element(By.ID, "viewport")
    # (pointer moves in one step, not selenium's 250 ms glide: a drag is a drag either way)
    orbited = after(lambda: ActionChains(browser, duration=0).move_to_element(vp).click_and_hold()
                    .move_by_offset(60, 20).release().perform(), "position")
    assert orbited["look_at"] == start["look_at"]            # orbit turns about look_at
    flown = after(lambda: ActionChains(browser, duration=0).click(vp).key_down("w").pause(0.3)
                  .key_up("w").perform(), "look_at")
    assert flown["position"] != orbited["position"]          # fly moves both
    play = browser.find_element(By.ID, "play")
    played = after(play.click, "time")
    play.click()
    assert float(played["time"]) > float(start["time"])
    traced = after(browser.find_element(By.CSS_SELECTOR, "input[value=raytrace]").click, "renderer")
    assert traced["renderer"] == "raytrace"
    query = _wait(browser, "const s = window.tbView.shown; return s.lossless && "
                           "s.params.renderer === 'raytrace' && s.query")
    np.testing.assert_array_equal(pixels(_shown_png(browser)), frame(server, **dict(parse_qsl(query))))
    assert not [e for e in browser.get_log("browser") if e["level"] == "SEVERE"]


def test_page_frame_controls_fps_and_a_cancelled_drag(browser, server):
    from selenium.webdriver.common.by import By
    browser.get(server)
    _wait(browser, "const s = window.tbView.shown; return s && s.lossless")
    # the frame's name as written (not parsed as HTML, not stripped of < > &)
    legends = [e.text for e in browser.find_elements(By.CSS_SELECTOR, "#frames legend")]
    assert legends == ["frame ship", "frame rock", "frame a&b <i>"], legends
    assert not browser.find_elements(By.CSS_SELECTOR, "#frames i")
    # |beta| alone: the direction stays the scene's (0.2, 0.1, 0), not whole degrees
    seq = browser.execute_script("return window.tbView.shown.seq")
    browser.execute_script("const s = document.getElementById('beta-a&b <i>'); s.value = 0.5;"
                           "s.dispatchEvent(new Event('input'));")
    params = _wait(browser, f"const s = window.tbView.shown; return s.seq > {seq} && s.lossless && s.params")
    beta = np.array([float(x) for x in params["beta.a&b <i>"].split(",")])
    np.testing.assert_allclose(beta, 0.5 * np.array([0.2, 0.1, 0.0]) / np.hypot(0.2, 0.1), atol=2e-6)
    # a drag the browser cancels (a touch turned into a scroll, a lost capture) ends the orbit
    # (before the fps check below: its 0.3 s pass within the second that check waits out)
    sent = browser.execute_script(
        "const vp = document.getElementById('viewport'), at = (x) => ({pointerId: 1, "
        "clientX: x, clientY: 10, bubbles: true});"
        "vp.dispatchEvent(new PointerEvent('pointerdown', at(10)));"
        "vp.dispatchEvent(new PointerEvent('pointercancel', at(10)));"
        "vp.dispatchEvent(new PointerEvent('pointermove', at(200)));"
        "return window.tbView.sent;")
    time.sleep(0.3)
    assert browser.execute_script("return window.tbView.sent") == sent
    # fps counts frames, not the JPEG and the PNG of one frame twice
    _wait(browser, "return window.tbuffer.stats().fps === 0")    # none within the last second
    seq = browser.execute_script("return window.tbView.shown.seq")
    browser.execute_script("const t = document.getElementById('time-num'); t.value = 3.25;"
                           "t.dispatchEvent(new Event('change'));")
    fps = _wait(browser, f"const s = window.tbView.shown; return s.seq > {seq} && s.lossless && "
                         "document.getElementById('fps').textContent")
    assert fps == "1 fps", fps
    assert not [e for e in browser.get_log("browser") if e["level"] == "SEVERE"]


# ----------------------------------------------------------------------------- the CLI

def _env() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO)] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
    return env


@contextlib.contextmanager
def view_process(*args, timeout: float = 60):
    """`tbuffer view ARGS --no-browser` in a subprocess (V.launch); yields (process, url,
    stderr lines so far). Stopped with SIGINT (Ctrl-C) at the end."""
    proc, url, lines, reader = V.launch(*args, timeout=timeout)
    try:
        yield proc, url, lines
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(20)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        reader.join(5)


@pytest.mark.slow
def test_cli_serves_frame_like_tbuffer_render_and_stops_on_ctrl_c(scene_path, tmp_path):
    with view_process(scene_path, "--port", 0) as (proc, url, lines):
        assert url and url.startswith("http://127.0.0.1:"), lines
        served = frame(url, beta="0.7,0.1,0", time="1.5")
        proc.send_signal(signal.SIGINT)
        assert proc.wait(20) == 0
    err = "".join(lines)
    assert "stopped" in err and "Traceback" not in err and "warning" not in err, err
    out = tmp_path / "x.png"            # (`tbuffer render` in-process: its exit is not the claim)
    assert run_main("render", scene_path, "-o", out, "--beta", "0.7,0.1,0", "--time", "1.5") == 0
    np.testing.assert_array_equal(served, pixels(out.read_bytes()))


@pytest.mark.slow
def test_ctrl_c_does_not_wait_for_a_render_in_flight(scene_path):
    """A 4096 x 4096 ray trace takes seconds here; Ctrl-C while it runs stops at once. The
    render has begun once the server has spent 0.1 CPU-seconds on the request (its event
    loop at rest spends next to none, parsing the query a millisecond): the render thread
    is making the ray tracer or tracing, well short of the seconds the frame takes."""
    import psutil
    slow = "frame?width=4096&height=4096&renderer=raytrace&shadows=1"
    with view_process(scene_path, "--port", 0) as (proc, url, lines):
        assert url, lines
        server = psutil.Process(proc.pid)

        def cpu() -> float:
            t = server.cpu_times()
            return t.user + t.system

        def request():
            with contextlib.suppress(OSError, http.client.HTTPException):  # cut off: expected
                get(url + slow)
        at_rest = cpu()
        threading.Thread(target=request, daemon=True).start()
        deadline = time.monotonic() + 30
        while cpu() - at_rest < 0.1 and time.monotonic() < deadline:
            time.sleep(0.02)
        t0 = time.monotonic()
        proc.send_signal(signal.SIGINT)
        assert proc.wait(20) == 0
        stopped_in = time.monotonic() - t0
    err = "".join(lines)
    assert stopped_in < 2.0, (stopped_in, err)         # the render alone takes seconds
    assert err.count("stopped") == 1 and "Traceback" not in err, err


@pytest.mark.slow
def test_a_second_ctrl_c_while_stopping_has_no_traceback(scene_path):
    for pause in (0.0, 0.01, 0.03, 0.06):   # (a stop takes ~0.1 s)
        with view_process(scene_path, "--port", 0) as (proc, url, lines):
            assert url, lines
            assert get(url + "frame?width=8&height=8")[0] == 200
            proc.send_signal(signal.SIGINT)
            time.sleep(pause)
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
            assert proc.wait(20) == 0
        err = "".join(lines)
        assert "stopped" in err and "Traceback" not in err and "Exception" not in err, (pause, err)


@pytest.mark.slow
def test_cli_warns_when_not_on_loopback(scene_path):
    with view_process(scene_path, "--port", 0, "--host", "0.0.0.0") as (proc, url, lines):
        assert url, lines
        warnings = [line for line in lines if line.startswith("warning:")]
        assert len(warnings) == 1 and "0.0.0.0" in warnings[0] and "not loopback" in warnings[0]
        port = url.rsplit(":", 1)[1].rstrip("/")
        assert get(f"http://127.0.0.1:{port}/frame?width=8&height=8")[0] == 200
        assert get(f"http://127.0.0.1:{port}/frame?width=8&height=8",
                   headers={"Host": f"evil.example:{port}"})[0] == 403


@pytest.mark.slow
def test_cli_user_errors_are_one_line_exit_2(scene_path, tmp_path, capsys, monkeypatch):
    """A missing scene and a bad --beta (refused before anything starts: in-process, where
    a viewer that started would fail the test), and a port in use (the real process: its
    server fails to start)."""
    def started(*args):
        raise AssertionError("the viewer started")
    monkeypatch.setattr(V, "serve", started)

    def in_process(*args):
        code = run_main("view", *args, "--no-browser")
        return subprocess.CompletedProcess(args, code, "", capsys.readouterr().err)

    def view(*args):
        return subprocess.run([sys.executable, "-m", "tbuffer.tools.cli", "view", *map(str, args),
                               "--no-browser"], capture_output=True, text=True, env=_env(),
                              timeout=120)
    r = in_process(tmp_path / "missing.toml")
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "no scene" in r.stderr, r.stderr
    r = in_process(scene_path, "--beta", "2,0,0")
    assert r.returncode == 2 and ">= 1" in r.stderr and "Traceback" not in r.stderr, r.stderr
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        r = view(scene_path, "--port", taken.getsockname()[1])
    assert r.returncode == 2 and "cannot listen on 127.0.0.1:" in r.stderr, r.stderr
    assert r.stderr.count("\n") == 1 and "Traceback" not in r.stderr, r.stderr


def test_paper_index_says_how_to_open_each_figure_in_the_viewer(tmp_path):
    from tbuffer.tools import paper
    fig = {"id": "fig4", "title": "t", "caption": "c", "scene": "bars",
           "view": paper.view_command(paper.FIGURES[1]), "size": [8, 8],
           "files": {}, "timings": {"tbuffer": {"total": 0.1}}, "notes": []}
    html = paper.write_index(tmp_path, [fig], {"device": "d", "raytracer": {"available": True},
                                                "diff_available": True}, None, [], 1.0).read_text()
    assert "tbuffer view bars --beta 0.9,0,0" in html
