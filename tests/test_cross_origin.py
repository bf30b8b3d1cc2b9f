"""A page of another origin cannot use the viewer (issue 29, item 4): a real headless
Chromium loads a page from a second loopback server (another port: the same site, another
origin; and `localhost`: another site) whose script opens the viewer's WebSocket, fetches
/frame and shows it as an <img>; the viewer refuses each (Sec-Fetch-Site, and the Origin
header for clients that send no Sec-Fetch-Site) and renders nothing. The same script run
by the viewer's own page gets its frames, so the refusals are the guard's."""
from __future__ import annotations

import contextlib
import threading
import urllib.error
import urllib.request
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import pytest

import view_fuzzing

# (one worker for every file's page tests: tests/test_view.py)
pytestmark = pytest.mark.xdist_group("browser")

SCRIPT = """
const viewer = arguments[0], done = arguments[arguments.length - 1];
const out = {};
const settle = (key, value) => { if (!(key in out)) out[key] = value;
  if (Object.keys(out).length === 4) done(out); };
const img = new Image();
img.onload = () => settle("img", "loaded " + img.naturalWidth);
img.onerror = () => settle("img", "refused");
img.src = viewer + "frame?width=8&height=6";
fetch(viewer + "frame?width=8&height=4", {mode: "no-cors"})
  .then(r => settle("fetch", r.type === "opaque" ? "opaque" : "status " + r.status))
  .catch(e => settle("fetch", "error"));
fetch(viewer + "scene").then(r => settle("cors", "status " + r.status))
  .catch(e => settle("cors", "error"));
const ws = new WebSocket(viewer.replace("http", "ws") + "ws");
ws.binaryType = "arraybuffer";
ws.onopen = () => ws.send(JSON.stringify({seq: 1, params: {width: "8", height: "2"}}));
ws.onmessage = m => settle("ws", "frame");
ws.onclose = e => settle("ws", "closed " + e.code);
"""


@contextlib.contextmanager
def page_server():
    """A second origin: a loopback server of one blank page; yields its port."""
    class Page(BaseHTTPRequestHandler):
        def do_GET(self):
            body = b"<!doctype html><title>another origin</title>"
            self.send_response(200)
            self.send_header("Content-Type", "text/html")
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, *args):
            pass
    httpd = ThreadingHTTPServer(("127.0.0.1", 0), Page)
    thread = threading.Thread(target=httpd.serve_forever, daemon=True)
    thread.start()
    try:
        yield httpd.server_address[1]
    finally:
        httpd.shutdown()
        httpd.server_close()


@pytest.fixture(scope="module")
def counted(renderer, tracer):
    """The fuzz viewer, serving, with a count of the frames it renders."""
    with view_fuzzing.serving({"tbuffer": renderer, "raytrace": tracer}) as served:
        calls = []
        frame_views = served.viewer.frame_views
        served.viewer.frame_views = lambda *a: calls.append(a) or frame_views(*a)
        yield served, calls


def run_script(browser, viewer_url: str) -> dict:
    browser.set_script_timeout(30)
    return browser.execute_async_script(SCRIPT, viewer_url)


@pytest.mark.parametrize("page_host", ["127.0.0.1", "localhost"])
def test_a_page_of_another_origin_cannot_use_the_viewer(browser, counted, page_host):
    served, calls = counted
    with page_server() as port:
        browser.get(f"http://{page_host}:{port}/")
        calls.clear()
        got = run_script(browser, served.url)
    assert got == {"img": "refused", "fetch": "opaque", "cors": "error", "ws": "closed 1006"}, got
    assert calls == [], "the viewer rendered for another origin's page"
    view_fuzzing._check_log(served, "cross-origin page")


def test_the_same_script_on_the_viewers_own_page_gets_frames(browser, counted):
    served, calls = counted
    browser.get(served.url)
    calls.clear()
    got = run_script(browser, served.url)
    assert got == {"img": "loaded 8", "fetch": "status 200", "cors": "status 200",
                   "ws": "frame"}, got
    assert len(calls) >= 3          # the script's three (the page itself may ask for more)


def status(url: str, headers: dict) -> tuple[int, str]:
    try:
        with urllib.request.urlopen(urllib.request.Request(url, headers=headers)) as r:
            return r.status, ""
    except urllib.error.HTTPError as e:
        return e.code, e.read().decode()


def test_origin_is_checked_without_sec_fetch_site(counted):
    """A client that sends Origin but no Sec-Fetch-Site (an older browser) is refused when
    the Origin is not the viewer's; its own Origin, no Origin (curl) and the page are served."""
    served, _ = counted
    own = served.url.rstrip("/")
    for path in ("frame?width=4&height=4", "scene", "ws"):
        code, body = status(served.url + path, {"Origin": "http://127.0.0.1:1"})
        assert code == 403 and "another origin (http://127.0.0.1:1)" in body, (path, code, body)
        assert status(served.url + path, {"Origin": "null"})[0] == 403
    code, body = status(served.url + "scene", {"Sec-Fetch-Site": "same-site"})
    assert code == 403 and "another origin" in body
    assert status(served.url + "frame?width=4&height=4", {"Origin": own})[0] == 200
    assert status(served.url + "frame?width=4&height=4", {})[0] == 200
    assert status(served.url, {"Origin": "http://127.0.0.1:1"})[0] == 200
