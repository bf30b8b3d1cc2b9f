"""`tbuffer view`'s in-browser mode (issue 28, part 2; docs/viewer.md): in a real headless
Chromium (SwiftShader's WebGL2) the page fetches the scene once from /webgl and renders
each frame itself with the T-Buffer's WebGL2 shaders. Its image agrees with /frame's (the
OpenCL T-Buffer's PNG); the engine control switches between the modes; a scene the GL
back end cannot render (shadows) falls back to the stream and says why; and a page of
another origin cannot fetch the scene route."""
from __future__ import annotations

import base64
import io
import re
import urllib.error
import urllib.request

import numpy as np
import pytest

import tbuffer
from conftest import engine_script
from test_cross_origin import page_server
from test_view import _wait, serving
from tbuffer.tools import view as V

# (one worker for every file's page tests: tests/test_view.py)
pytestmark = pytest.mark.xdist_group("browser")

SIZE = (100, 70)


@pytest.fixture
def webgl_browser(browser):
    """The session's headless Chromium (tests/conftest.py), whose WebGL2 is SwiftShader's."""
    return browser


@pytest.fixture(scope="module")
def teapot(renderer):
    """The viewer of the teapot at 0.9c, its /webgl requests counted."""
    scene = tbuffer.load_scene("teapot", width=SIZE[0], height=SIZE[1], beta=(0.9, 0.0, 0.0))
    viewer = V.Viewer(scene, renderers={"tbuffer": renderer})
    calls = []
    page_scene = viewer.page_scene
    viewer.page_scene = lambda: calls.append(1) or page_scene()
    with serving(viewer) as url:
        yield url, calls


def wait_for(d, script: str, timeout: float = 120.0):
    return _wait(d, script, timeout)       # (SwiftShader: a longer wait than test_view's)


def png_rgb(data: bytes) -> np.ndarray:
    from PIL import Image
    return np.asarray(Image.open(io.BytesIO(data)).convert("RGB")).astype(np.int16)


def scene_at(name: str, width: int = 100, height: int = 70) -> "tbuffer.scene.Scene":
    """A built-in scene at 0.9c for the engine tests; the spheres at 4 subdivisions (15,360
    triangles, not 61,440): each claim there is per triangle or per pixel, while the
    payload's decoding in the page and the rows read back grow with the count."""
    scene = tbuffer.load_scene(name, width=width, height=height, beta=(0.9, 0.0, 0.0))
    if name == "spheres":
        for obj in scene.objects:
            obj.params["subdivisions"] = 4
    return scene


def page_pixels(d) -> np.ndarray:
    url = d.execute_script("return window.tbuffer.pixels()")
    assert url.startswith("data:image/png;base64,")
    return png_rgb(base64.b64decode(url.split(",", 1)[1]))


def test_the_page_renders_the_teapot_as_frame_does(webgl_browser, teapot):
    """The page's first frame is /frame's, and so is the next after orbiting and scrubbing
    time in the page (no round trip; each frame drawn anew: a frame after the first one
    too). (test_settings_changed_in_the_page_agree_with_frame's orbit case, on this test's
    page: one load of it.)"""
    url, _ = teapot
    d = webgl_browser
    d.get(url + "?engine=webgl")
    shown = wait_for(d, "const s = window.tbView.shown; return s && s.engine === 'webgl' && s")
    stats = d.execute_script("return window.tbuffer.stats()")
    assert stats["engine"] == "webgl" and stats["frames"] >= 1
    # the setup and visibility in the script on a CPU WebGL only; on a GPU, in the shaders
    software = re.search("swiftshader|llvmpipe|softpipe|software", stats["rasterizer"], re.I)
    assert stats["visibility"] == ("script" if software else "gpu"), stats
    page = page_pixels(d)
    want = frame_pixels(url, shown)
    assert page.shape == want.shape == (SIZE[1], SIZE[0], 3)
    close = np.all(np.abs(page - want) <= 2, axis=-1)       # 8-bit rounding of float32 vs double
    assert close.mean() >= 0.99, f"{close.mean():.4f} of the pixels agree"
    teapot_pixels = (want != want[0, 0]).any(axis=-1)
    assert teapot_pixels.mean() > 0.03                        # the teapot is in view
    assert close[teapot_pixels].mean() >= 0.95, f"{close[teapot_pixels].mean():.4f} of its pixels"
    assert_settings_agree_with_frame(d, url, "orbit")


def frame_pixels(url: str, shown: dict) -> np.ndarray:
    """/frame's pixels for the settings of the frame the page shows."""
    with urllib.request.urlopen(url + "frame?" + shown["query"]) as r:
        return png_rgb(r.read())


def assert_settings_agree_with_frame(d, url: str, toggle: str) -> None:
    """Orbit and scrub time ("orbit"), or click a render toggle, in the page: its next frame
    (or the first with the toggle on) is /frame's for its settings."""
    if toggle == "orbit":
        d.execute_script("orbit(0.4, 0.2); setTime(st.time + 3);")
        seen = "s.seq > 1"
    else:
        d.execute_script(f"document.getElementById('{toggle}').click();")
        seen = f"s.params.{toggle} === '1'"
    shown = wait_for(d, f"const s = window.tbView.shown; return s && s.engine === 'webgl' && {seen} && s")
    close = np.all(np.abs(page_pixels(d) - frame_pixels(url, shown)) <= 2, axis=-1)
    assert close.mean() >= 0.99, f"{toggle}: {close.mean():.4f} of the pixels agree"


def test_the_engine_control_switches_modes(webgl_browser, teapot):
    url, _ = teapot
    d = webgl_browser
    d.get(url)
    wait_for(d, "const s = window.tbView.shown; return s && s.lossless")
    assert d.execute_script("return window.tbuffer.stats().engine") == "stream"
    streamed = page_pixels(d)
    d.execute_script("const e = document.getElementById('engine'); e.value = 'webgl';"
                     "e.dispatchEvent(new Event('change'));")
    wait_for(d, "return window.tbuffer.stats().engine === 'webgl' && window.tbView.shown"
                " && window.tbView.shown.engine === 'webgl'")
    rendered = page_pixels(d)
    assert np.all(np.abs(rendered - streamed) <= 2, axis=-1).mean() >= 0.99
    # the ray tracer runs on the server: back to the stream, saying why
    d.execute_script("document.querySelector('input[value=raytrace]').click();")
    wait_for(d, "return window.tbuffer.stats().engine === 'stream'")
    note = d.execute_script("return document.getElementById('engine-note').textContent")
    assert "ray tracer runs on the server" in note
    d.execute_script("document.querySelector('input[value=tbuffer]').click();"
                     "const e = document.getElementById('engine'); e.value = 'webgl';"
                     "e.dispatchEvent(new Event('change'));")
    wait_for(d, "return window.tbuffer.stats().engine === 'webgl'")
    d.execute_script("const e = document.getElementById('engine'); e.value = 'stream';"
                     "e.dispatchEvent(new Event('change'));")
    wait_for(d, "const s = window.tbView.shown; return window.tbuffer.stats().engine === "
                "'stream' && s && s.lossless")


def test_a_shadowed_scene_falls_back_with_its_reason(webgl_browser, renderer):
    scene = tbuffer.load_scene("shadow_box", width=64, height=48)
    assert scene.render.shadows
    with serving(V.Viewer(scene, renderers={"tbuffer": renderer})) as url:
        d = webgl_browser
        d.get(url + "?engine=webgl")
        note = wait_for(d, "return document.getElementById('engine-note').textContent")
        wait_for(d, "const s = window.tbView.shown; return s && s.lossless")
        assert d.execute_script("return window.tbuffer.stats().engine") == "stream"
        assert d.execute_script("return document.getElementById('engine').value") == "stream"
    assert "does not support shadows (render.shadows)" in note and "streaming" in note, note


def test_another_origin_cannot_fetch_the_scene_route(webgl_browser, teapot):
    url, calls = teapot
    d = webgl_browser
    with page_server() as port:
        d.get(f"http://127.0.0.1:{port}/")
        calls.clear()
        d.set_script_timeout(30)
        got = d.execute_async_script(
            "const done = arguments[1]; fetch(arguments[0] + 'webgl').then("
            "r => done('status ' + r.status), e => done('error'))", url)
    try:
        urllib.request.urlopen(urllib.request.Request(url + "webgl",
                                                      headers={"Sec-Fetch-Site": "same-site"}))
        code = 200
    except urllib.error.HTTPError as e:
        code = e.code
    assert (got, calls, code) == ("error", [], 403)


# The digest of arrays' bytes by which the engine tests below compare images in the page,
# in place of sending each back (a frame's channels: ~0.3 MB of base64; the sequence of
# frames sent 4 MB). Two multiply-xor hashes over the 32-bit words (each step one-to-one,
# so that images differing in one word always differ), and the word count.
DIGEST_JS = """
const digest = (...arrays) => {
  let a = 0x811c9dc5, b = 0x9747b28c, n = 0;
  for (const x of arrays) {
    const w = new Uint32Array(x.buffer, x.byteOffset, x.byteLength >> 2);
    for (let i = 0; i < w.length; i++) {
      a = Math.imul(a ^ w[i], 0x01000193);
      b = Math.imul(b ^ w[i], 0x5bd1e995);
      b ^= b >>> 13;
    }
    n += w.length;
  }
  return (a >>> 0).toString(16) + "-" + (b >>> 0).toString(16) + "-" + n;
};
"""


TILED_JS = DIGEST_JS + """
const payload = arguments[0], out = {};
// one engine, its scene loaded once; each resolve on targets and the script's visibility
// buffers made anew (size, vis null), as a new engine's would be
const e = new TBufferGL(document.createElement('canvas'));
e.load(payload);
for (const tile of [payload.tile, 0]) {
  Object.assign(e, {tile, size: null, vis: null});
  e.draw(payload.uniforms, payload.width, payload.height, payload.doppler);
  const img = e.read(false);
  out[tile ? 'tiled' : 'full'] = digest(img.colour, img.channels);
}
return out;
"""


@pytest.mark.parametrize("name", ["teapot", "bars"])
def test_the_tiled_resolve_is_the_full_screen_resolve(webgl_browser, name):
    """The page's resolve over covered tiles only (resolve_tiles.vert; the tiles from the
    script's boxes on the point path, glsl/tiles.frag on the quad path: the bars at 0.9c)
    gives every channel of the full-screen resolve pass, bit for bit (an image size that is
    not a whole number of tiles)."""
    from tbuffer.opengl.webgl import frame_payload
    payload = frame_payload(tbuffer.load_scene(name, width=100, height=70,
                                               beta=(0.9, 0.0, 0.0)))
    assert payload["tile"] > 1
    out = engine_script(webgl_browser, TILED_JS, payload)
    assert out["tiled"] == out["full"]


SETUP_BOTH_JS = DIGEST_JS + """
const payload = arguments[0], out = {};
// one engine, its scene loaded once (decoding the payload costs more than the draws); each
// variant drawn on targets made anew (size null: cleared), as a new engine's would be
const e = new TBufferGL(document.createElement('canvas'));
e.load(payload);
for (const [name, setupInScript, trimInScript, visibilityInScript] of [
    ['shader', false, false, false], ['script', true, false, false],
    ['trimmed', true, true, false], ['visible', true, false, true]]) {
  Object.assign(e, {setupInScript, trimInScript, visibilityInScript, size: null});
  e.draw(payload.uniforms, payload.width, payload.height, payload.doppler);
  const img = e.read(false);
  out[name] = digest(img.colour, img.channels);
  if (name === 'visible') {                 // (the last: its background checked below)
    out.colour = tbufferBase64(img.colour);
    out.channels = tbufferBase64(img.channels);
  }
  if (name === 'trimmed') {
    const rows = new Float32Array(e.triangles * ROW_FLOATS);
    const kept = tbufferSetupRows(tbufferMesh(e.records, e.triangles), e.frameRows, payload.uniforms, rows).kept;
    out.points = [kept, tbufferTrimRows(rows, kept, payload.uniforms)];
  }
}
return out;
"""


# the teapot in the quick tier; the spheres and random triangles (5-9 s each in the
# browser) in the whole suite
@pytest.mark.parametrize("name", ["teapot", pytest.param("spheres", marks=pytest.mark.slow),
                                  pytest.param("random", marks=pytest.mark.slow)])
def test_the_script_setup_draws_the_shader_setups_image(webgl_browser, name):
    """The point path with its setup in the page's script (glsl/visibility_rows.vert) gives
    every channel of the GLSL point path (glsl/visibility_points.vert), bit for bit, and so
    does it with the rows trimmed (tbufferTrimRows: the boxes of a few pixels tested in the
    script, dropped where no pixel passes, shrunk to those that do), which leaves fewer
    points, and with the visibility pass in the script too (tbufferVisibility: the points'
    fragments, the exact test and the depth test; the keys and depth uploaded). random:
    10,000 small random triangles in front of the camera (1.4 a pixel at 100 x 70: denser
    than the 20,000 at 160 x 120 this once drew)."""
    from tbuffer.opengl.webgl import _rows, frame_payload
    payload = frame_payload(scene_at("teapot" if name == "random" else name))
    if name == "random":
        n = 10000
        records = random_records(n, payload["textures"]["frames"]["height"], 11,
                                 scales=(0.005, 0.02, 0.05))
        payload["textures"]["records"] = _rows(records)
        payload["triangles"] = n
        payload["uniforms"]["u_triangles"] = ["i", [n]]
        payload["uniforms"]["u_cull_back"] = ["i", [0]]
    out = engine_script(webgl_browser, SETUP_BOTH_JS, payload)
    assert out["script"] == out["shader"]
    assert out["trimmed"] == out["shader"]
    assert out["visible"] == out["shader"]
    kept, trimmed = out["points"]
    assert 0 < trimmed < 0.9 * kept                     # the trim drops points
    if name == "random":
        return
    # the background by clears: background.frag's channels, the scene's colour, D = 0
    import base64
    colour = np.frombuffer(base64.b64decode(out["colour"]), np.float32).reshape(-1, 4)
    channels = np.frombuffer(base64.b64decode(out["channels"]), np.uint32).reshape(-1, 4)
    empty = channels[:, 0] == 0xFFFFFFFF
    assert 0.2 < empty.mean() < 0.98
    np.testing.assert_array_equal(channels[empty], [[0xFFFFFFFF, 0xFFFFFFFF, 0xFF800000,
                                                     0x7F800000]] * int(empty.sum()))
    background = np.float32(payload["uniforms"]["u_background"][1] + [0.0])
    np.testing.assert_array_equal(colour[empty], np.tile(background, (int(empty.sum()), 1)))


# (the orbit case: in test_the_page_renders_the_teapot_as_frame_does, on its page)
@pytest.mark.slow
def test_settings_changed_in_the_page_agree_with_frame(webgl_browser, teapot):
    """Turning Doppler colour on in the page, then the searchlight too (auto exposure and
    Reinhard in the preview), needs no round trip and gives /frame's image each time (one
    page: each frame is drawn anew)."""
    url, _ = teapot
    d = webgl_browser
    d.get(url + "?engine=webgl")
    wait_for(d, "const s = window.tbView.shown; return s && s.engine === 'webgl'")
    for toggle in ("doppler", "searchlight"):
        assert_settings_agree_with_frame(d, url, toggle)


SETUP_JS = """
const [payload, N, BOX0, BOX1] = arguments;   // a setup row's floats, its box's
const e = new TBufferGL(document.createElement('canvas'));
e.load(payload);
const gl = e.gl, n = e.triangles, u = payload.uniforms;
e.setupPass(n, u, e.textures);
const shader = new Float32Array(n * N);
gl.bindBuffer(gl.ARRAY_BUFFER, e.rows);
gl.getBufferSubData(gl.ARRAY_BUFFER, 0, shader);
const rows = new Float32Array(n * ROW_FLOATS);
const {kept, overflow} = tbufferSetupRows(tbufferMesh(e.records, n), e.frameRows, u, rows);
// the shader's rows with a box (those it keeps), and their indices: not the others (half
// of the 2 MB a teapot's rows take to send back)
const index = [];
for (let i = 0; i < n; i++)
  if (shader.subarray(N * i + BOX0, N * i + BOX1).some((v) => v !== 0)) index.push(i);
const keptRows = new Float32Array(index.length * N);
index.forEach((i, k) => keptRows.set(shader.subarray(N * i, N * i + N), N * k));
return {shader: tbufferBase64(keptRows), index: tbufferBase64(new Int32Array(index)),
        script: tbufferBase64(rows.subarray(0, kept * ROW_FLOATS)),
        kept, overflow, rowFloats: ROW_FLOATS};
"""


def random_records(n: int, frames: int, seed: int,
                   scales=(0.01, 0.3, 1.0, 10.0)) -> np.ndarray:
    """(4 n, 4) float32 records (renderer.py triangle_rows' layout) of random triangles
    about the camera: small, large, behind it, edge-on and repeated vertices, closed and
    open surfaces, every frame."""
    rng = np.random.default_rng(seed)
    v = rng.normal(0.0, 3.0, (n, 3, 3)) * rng.choice(scales, (n, 1, 1))
    v += rng.normal(0.0, 4.0, (n, 1, 3)) + np.array([0.0, 0.0, -6.0])
    v[::17, 2] = v[::17, 0]                                 # a repeated vertex: edge-on
    v[::23, 2] = 0.5 * (v[::23, 0] + v[::23, 1])            # collinear
    out = np.zeros((n, 4, 4), np.float32)
    out[:, :3, :3] = v
    out[:, 0, 3] = rng.integers(0, frames, n)
    out[:, 2, 3] = rng.choice([0, 2], n)                    # TB_CULL_BACK or not
    return out.reshape(-1, 4)


@pytest.mark.parametrize("case", ["teapot", "spheres", "bars", "random"])
def test_the_scripts_setup_is_the_shaders(webgl_browser, case):
    """The page's triangle setup in script (tbuffer_webgl.js tbufferSetupRows, for the point
    path) gives the GLSL setup pass's rows (glsl/setup.vert by transform feedback, in
    SwiftShader) bit for bit: the same kept triangles in the same order, the same edge
    forms, denominator, num and box; and says when a box is wider than a point (the bars
    at 0.9c: the quad path)."""
    import base64
    from tbuffer.opengl.webgl import _rows, frame_payload
    name = "teapot" if case == "random" else case
    payload = frame_payload(scene_at(name))
    if case == "random":
        n = 3000
        payload["textures"]["records"] = _rows(random_records(n, payload["textures"]["frames"]["height"], 7))
        payload["triangles"] = n
        payload["uniforms"]["u_triangles"] = ["i", [n]]
    from tbuffer.opengl.renderer import GLRenderer
    floats, box = GLRenderer.SETUP_BYTES // 4, GLRenderer.SETUP_BOX
    out = engine_script(webgl_browser, SETUP_JS, payload, floats, box.start, box.stop)
    want = np.frombuffer(base64.b64decode(out["shader"]), np.float32).reshape(-1, floats)
    kept = np.frombuffer(base64.b64decode(out["index"]), np.int32)   # (a box: kept)
    script = np.frombuffer(base64.b64decode(out["script"]), np.float32).reshape(
        -1, out["rowFloats"])
    n = payload["triangles"]
    assert (want[:, box] != 0).any(axis=1).all() and np.all(np.diff(kept) > 0)
    assert out["kept"] == len(kept) > 0
    if case == "random":
        assert 0.1 * n < len(kept) < 0.9 * n            # some of each
    np.testing.assert_array_equal(script[:, 21], (n - 1 - kept))
    np.testing.assert_array_equal(script[:, :16], want[:, :16])        # edges, den
    np.testing.assert_array_equal(script[:, 16:20], want[:, 16:20])    # box
    np.testing.assert_array_equal(script[:, 20], want[:, 20])          # num
    side = (want[:, 18:20] - want[:, 16:18]).max(axis=1) + 0.5
    assert out["overflow"] == bool((side > 64).any()) == (case in ("bars", "random"))
    if case == "random":
        assert (side < 16).sum() > 100                  # bounded boxes too


SHOW_TILES_JS = DIGEST_JS + """
const [payload, view] = arguments, W = view.camera.width, H = view.camera.height;
const canvas = document.createElement('canvas');
const e = new TBufferGL(canvas, {preserveDrawingBuffer: true});
e.load(payload);
const gl = e.gl, out = {partial: [], full: [], drawn: []};
const canvasPixels = () => {
  const px = new Uint8Array(W * H * 4);
  gl.bindFramebuffer(gl.FRAMEBUFFER, null);
  gl.readPixels(0, 0, W, H, gl.RGBA, gl.UNSIGNED_BYTE, px);
  return digest(px);
};
const look = view.camera.look_at, p0 = view.camera.position;
for (let k = 0; k < 6; k++) {                   // orbiting, the teapot moving on the canvas
  const a = 0.25 * k, off = p0.map((v, i) => v - look[i]);
  const position = [look[0] + Math.cos(a) * off[0] + Math.sin(a) * off[2] + 0.4 * k, look[1] + off[1],
                    look[2] - Math.sin(a) * off[0] + Math.cos(a) * off[2]];
  const setup = tbufferFrameSetup(Object.assign({}, view, {camera: Object.assign({}, view.camera, {position})}));
  e.setFrames(setup.frames, view.frames.length);
  e.draw(Object.assign({}, payload.uniforms, setup.uniforms), W, H, false);
  const partial = e.preserved && e.marks && e.lastMarks && e.shownState;
  e.show(1, false);
  out.drawn.push(!!partial);
  out.partial.push(canvasPixels());
  e.shownState = null;                          // the full preview of the same frame
  e.show(1, false);
  out.full.push(canvasPixels());
}
return out;
"""


def test_the_preview_of_changed_tiles_is_the_full_preview(webgl_browser):
    """On a canvas that keeps its drawing buffer, show() redraws only the tiles covered in
    this frame or the one before (glsl/display_tiles.vert); over a sequence of orbiting
    frames the canvas is, byte for byte, the full preview of each frame."""
    from tbuffer.opengl.webgl import frame_payload, view_of
    scene = tbuffer.load_scene("teapot", width=100, height=70, beta=(0.9, 0.0, 0.0))
    payload = frame_payload(scene)
    out = engine_script(webgl_browser, SHOW_TILES_JS, payload, view_of(scene))
    assert out["drawn"] == [False] + [True] * 5          # the first frame is drawn whole
    assert len(set(out["full"])) == 6                    # the frames differ
    assert out["partial"] == out["full"]


FRAMES_JS = DIGEST_JS + """
const [payload, view] = arguments, W = view.camera.width, H = view.camera.height;
const e = new TBufferGL(document.createElement('canvas'));
e.load(payload);
const fresh = new TBufferGL(document.createElement('canvas'));
fresh.load(payload);
const out = {kept: [], fresh: [], quads: [], covered: []};
const look = view.camera.look_at, p0 = view.camera.position;
// orbiting, the teapot moving across the image, then zoomed in (the field of view times zoom)
// until its triangles' boxes are wider than a point, filling the image: the quad path; and back
const frames = [[0, 0, 1], [1, 0.4, 1], [2, 0.8, 1], [3, -0.8, 1], [3, 0, 0.01], [4, 0.4, 1],
                [5, 0, 1]];
for (const [k, shift, zoom] of frames) {
  const a = 0.25 * k, off = p0.map((v, i) => v - look[i]);
  const position = [look[0] + Math.cos(a) * off[0] + Math.sin(a) * off[2] + shift, look[1] + off[1],
                    look[2] - Math.sin(a) * off[0] + Math.cos(a) * off[2]];
  const camera = Object.assign({}, view.camera, {position, fov: view.camera.fov * zoom});
  const setup = tbufferFrameSetup(Object.assign({}, view, {camera}));
  const uniforms = Object.assign({}, payload.uniforms, setup.uniforms);
  fresh.size = null;                            // (its targets made anew: cleared)
  for (const [engine, list] of [[e, out.kept], [fresh, out.fresh]]) {
    engine.setFrames(setup.frames, view.frames.length);
    engine.draw(uniforms, W, H, false);
    const img = engine.read(false);
    list.push(digest(img.colour, img.channels));
    if (engine !== e) continue;
    out.quads.push(!e.marks);
    let hit = 0;                                // (pixels with an ID: not the background)
    for (let i = 0; i < W * H; i++) hit += img.channels[4 * i] !== 0xFFFFFFFF;
    out.covered.push(hit / (W * H));
  }
}
return out;
"""


def test_a_sequence_of_frames_is_each_frame_drawn_afresh(webgl_browser):
    """The script's visibility pass leaves keys and depth outside its tiles as they were,
    and the background is cleared only where the frame before shaded: over orbiting frames
    that move the teapot across the image, and a frame of the quad path between them (zoomed
    in: the teapot fills the image), every channel of each frame is that of the same frame
    drawn by a new engine."""
    from tbuffer.opengl.webgl import frame_payload, view_of
    scene = tbuffer.load_scene("teapot", width=100, height=70, beta=(0.9, 0.0, 0.0))
    out = engine_script(webgl_browser, FRAMES_JS, frame_payload(scene), view_of(scene))
    assert True in out["quads"] and False in out["quads"], out["quads"]
    assert all(c > 0.5 for c, quads in zip(out["covered"], out["quads"]) if quads), out
    assert len(set(out["fresh"])) == len(out["fresh"])           # the frames differ
    assert out["kept"] == out["fresh"]
