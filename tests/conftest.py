"""Shared fixtures and helpers: one OpenCL renderer and one reference ray tracer per test
session (kernels are built once), each built-in shape's mesh and each scene's geometry
built once a test process, the one place that keeps failure images (tests/_failures/), and
the headless browser of the page tests (one a test process)."""
from __future__ import annotations

import os
import re
import shutil
import signal
import sys
import time
from contextlib import contextmanager
from pathlib import Path

# One OpenBLAS thread a process (set before numpy loads; the pytest-xdist workers and the CLI
# subprocesses inherit it): each of the two workers has one of the two cores, and OpenBLAS's
# idle threads spin for a while after each call, taking the other worker's core (the Doppler
# tables' matrix products: test_doppler_textures.py used 27 CPU-seconds, 20 with one thread).
# gemm splits its output between threads, so the results are the same.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

FAILURES = Path(__file__).parent / "_failures"


def _keep_bytecode() -> None:
    """Under PYTHONDONTWRITEBYTECODE=1 every process of a run (each pytest-xdist worker, each
    CLI subprocess) would compile tbuffer and the test modules, with pytest's assertion
    rewriting, from source: ~4 CPU-seconds a worker and ~0.3 a subprocess. The run keeps
    bytecode instead, outside the tree as the variable asks (tbuffer's cache folder), and
    its workers and subprocesses inherit that."""
    if not os.environ.get("PYTHONDONTWRITEBYTECODE") or os.environ.get("PYTHONPYCACHEPREFIX"):
        return
    from tbuffer.cache import cache_dir
    prefix = str(cache_dir() / "pycache")
    del os.environ["PYTHONDONTWRITEBYTECODE"]
    os.environ["PYTHONPYCACHEPREFIX"] = sys.pycache_prefix = prefix
    sys.dont_write_bytecode = False


_keep_bytecode()


@pytest.fixture(scope="session")
def renderer():
    """The T-Buffer renderer shared by every test (tests that need a second OpenCL context
    build their own on purpose)."""
    import tbuffer
    return tbuffer.Renderer()


@pytest.fixture(scope="session")
def gl():
    """The OpenGL back end's renderer (tbuffer/opengl), or a skip saying why (moderngl or EGL
    missing); with TBUFFER_REQUIRE_OPENGL=1 (.ci/run) a failure instead."""
    import tbuffer
    from tbuffer.errors import DeviceError
    try:
        import moderngl  # noqa: F401
        return tbuffer.GLRenderer()
    except ImportError:
        why = "no moderngl: pip install 'tbuffer[opengl]'"
    except DeviceError as e:
        why = (f"no OpenGL through EGL ({e}): apt-get install libegl1 libegl-mesa0 "
               "libgl1-mesa-dri")
    if os.environ.get("TBUFFER_REQUIRE_OPENGL") == "1":
        pytest.fail(f"TBUFFER_REQUIRE_OPENGL=1 but {why}")
    pytest.skip(why)


@pytest.fixture(scope="session")
def tracer():
    """The Embree reference ray tracer shared by every test (it rebuilds its BVHs whenever
    the scene's objects change)."""
    from raytrace_ref import RayTracer
    return RayTracer()


@pytest.fixture(scope="session")
def paper_quick(tmp_path_factory):
    """`tbuffer paper --quick`, run once (click's runner, in process): (its folder, the
    result). Read by test_bench.py and test_report_page.py, whose tests that take it are in
    the xdist group "paper_quick" (one worker, one run: ~8 CPU-seconds)."""
    from click.testing import CliRunner
    from tbuffer.tools import paper
    out = tmp_path_factory.mktemp("paper") / "paper_out"
    return out, CliRunner().invoke(paper.command, ["--out", str(out), "--quick"])


def _frozen(value):
    """A hashable key of a scene object's parameter value, exact (floats by their bits,
    arrays by dtype, shape and bytes); TypeError for a type it does not know."""
    if isinstance(value, np.ndarray):
        return ("array", value.dtype.str, value.shape, value.tobytes())
    if isinstance(value, (list, tuple)):
        return (type(value).__name__, tuple(_frozen(v) for v in value))
    if isinstance(value, float):
        return ("float", float(value).hex())
    if isinstance(value, (bool, int, str)) or value is None:
        return (type(value).__name__, value)
    raise TypeError(type(value))


MESH_MEMO_BYTES = 256 * 2**20          # the meshes a test process keeps, all together


@pytest.fixture(scope="session", autouse=True)
def built_in_meshes_built_once():
    """Each built-in shape's mesh built once a test process: shapes.build_mesh memoised on
    its shape and parameters (exactly), every caller given its own deep copy. The same
    spheres, teapots, bars and lattices recur in hundreds of tests (fresh renderers, the
    tracer, reloaded scenes): in the quick tier 1,700 of 2,500 builds repeated one made
    earlier in that process, ~18 of its ~140 CPU-seconds. Mesh files are read every time
    (a test may rewrite one); the tessellation itself stays tested by the first build of
    each key and by the tests that call the shape functions directly."""
    import copy
    from collections import OrderedDict

    from tbuffer import shapes
    build = shapes.build_mesh
    kept: OrderedDict = OrderedDict()
    kept_bytes = [0]                   # their sizes' sum, kept as they come and go

    def size(mesh) -> int:
        return sum(v.nbytes for v in vars(mesh).values() if isinstance(v, np.ndarray))

    def memoised(shape: str, params: dict):
        try:
            key = None if shape == "mesh" else (shape, _frozen(sorted(params.items())))
        except TypeError:
            key = None
        if key is None:
            return build(shape, params)
        if key in kept:
            kept.move_to_end(key)
            return copy.deepcopy(kept[key])
        mesh = build(shape, params)
        if size(mesh) <= MESH_MEMO_BYTES // 8:
            kept[key] = copy.deepcopy(mesh)
            kept_bytes[0] += size(mesh)
            while kept_bytes[0] > MESH_MEMO_BYTES:
                kept_bytes[0] -= size(kept.popitem(last=False)[1])
        return mesh

    shapes.build_mesh = memoised
    yield
    shapes.build_mesh = build


GEOMETRY_MEMO_BYTES = 256 * 2**20      # the scenes' geometries a test process keeps


@pytest.fixture(scope="session", autouse=True)
def scene_geometry_built_once():
    """A scene's geometry (geometry.build_geometry: its triangles renumbered, normals, the
    per-row arrays) built once a test process for the renderers' SceneCache (prepared.py):
    a memo under prepared.geometry_key, the last GEOMETRY_MEMO_BYTES of them. Each caller
    gets a shallow copy of its own (one SceneGeometry object a cache, as a fresh build
    gives: a cache's builds count and _LIVE_GEOMETRY's weak references behave as they
    would), whose arrays the renderers only read, as they do when two caches share one
    (_LIVE_GEOMETRY). Not kept: scenes with mesh files or textures (a test may rewrite a
    file under the same name and time stamp), and errors (raised every time). The same
    built-in scenes are prepared again by fresh renderers and the tracer in many tests;
    build_geometry stays tested by the first build of each key and by the tests that call
    it directly."""
    import copy
    from collections import OrderedDict

    from tbuffer import prepared
    build = prepared.build_geometry
    kept: OrderedDict = OrderedDict()
    kept_bytes = [0]

    def size(geometry) -> int:
        return sum(v.nbytes for v in vars(geometry).values() if isinstance(v, np.ndarray))

    def own_copy(geometry):
        mine = copy.copy(geometry)
        mine.textures = list(geometry.textures)
        return mine

    def memoised(scene):
        if any(o.shape == "mesh" or o.texture is not None for o in scene.objects):
            return build(scene)
        key = prepared.geometry_key(scene)
        if key in kept:
            kept.move_to_end(key)
            return own_copy(kept[key])
        geometry = build(scene)
        if size(geometry) <= GEOMETRY_MEMO_BYTES // 8:
            kept[key] = geometry
            kept_bytes[0] += size(geometry)
            while kept_bytes[0] > GEOMETRY_MEMO_BYTES:
                kept_bytes[0] -= size(kept.popitem(last=False)[1])
        return own_copy(geometry)

    prepared.build_geometry = memoised
    yield
    prepared.build_geometry = build


def failure_dir(name: str) -> Path:
    """tests/_failures/<name>/ (created), for a test that keeps more than images."""
    folder = FAILURES / re.sub(r"[^\w.-]+", "_", name)
    folder.mkdir(parents=True, exist_ok=True)
    return folder


def save_failure_images(name: str, images: dict) -> None:
    """Write each Image as tests/_failures/<name>_<key>.exr and an auto-exposed .png."""
    FAILURES.mkdir(exist_ok=True)
    for key, img in images.items():
        img.save(FAILURES / f"{name}_{key}.exr")
        img.save(FAILURES / f"{name}_{key}.png", exposure="auto")


@contextmanager
def saved_on_failure(name: str, **images):
    """Keep the images when the block raises (an assertion failure included)."""
    try:
        yield
    except BaseException:
        save_failure_images(name, images)
        raise


@pytest.fixture
def save_on_failure(request):
    """Call with (name, image) to keep a rendered Image when the test fails."""
    kept = []
    yield kept.append
    rep = getattr(request.node, "rep_call", None)
    if rep is not None and rep.failed:
        save_failure_images(request.node.name, dict(kept))


def pytest_collection_modifyitems(items):
    """Under pytest-xdist (`--dist loadgroup`, pyproject.toml) a test that uses a module- or
    class-scoped fixture (a served viewer, a built wheel, two renderers) runs on the worker of the
    other such tests of its file, so the fixture is made once; every other test is
    scheduled on its own (the long fuzz run's parts name their own groups). The slow tests
    (the longest: seconds to a minute each) are handed out first, then the groups (a viewer's
    page tests: 5-20 s), so that the short ones fill in at the end rather than one long test or
    group running alone there."""
    for item in items:
        if item.get_closest_marker("xdist_group") is not None:
            continue
        info = getattr(item, "_fixtureinfo", None)
        defs = info.name2fixturedefs.values() if info is not None else ()
        if any(d[-1].scope in ("module", "class", "package") for d in defs if d):
            item.add_marker(pytest.mark.xdist_group(item.nodeid.split("::")[0]))
    items.sort(key=lambda item: (item.get_closest_marker("slow") is None,       # (stable)
                                 item.get_closest_marker("xdist_group") is None))


def pytest_collection_finish(session):
    """What the imports and the collection made (modules, the tests' items) stays to the
    end: moved out of the garbage collector's reach, so that its full collections during
    the run do not walk it again each time (~0.2-0.4 CPU-seconds a test process)."""
    import gc
    gc.freeze()


@pytest.hookimpl(trylast=True)
def pytest_unconfigure(config):
    """Every object left at the end is moved out of the garbage collector's reach: the
    interpreter's shutdown would otherwise collect them all (a test process's modules,
    renderers, tracers and memos: ~1.3 CPU-seconds a process, each pytest-xdist worker's
    and the run's own, which waits for its workers). Nothing is saved by a collection at
    exit (the reports are written by then; atexit handlers still run)."""
    import gc
    gc.freeze()


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    rep = outcome.get_result()
    setattr(item, "rep_" + rep.when, rep)


def frozen_at_frames(proc, folder: Path, frames: int, seconds: float = 60.0,
                     pattern: str = "frame_*.exr") -> None:
    """Returns once `folder` holds `frames` finished frames (files named `pattern`), the job
    ended, or time ran out, with the job's process group stopped (a batch started with
    start_new_session: test_batch.py, test_cli_new.py). It runs only between looks (SIGSTOP
    before each count), so it cannot finish between the count and what the caller does next
    (SIGKILL; SIGINT; SIGCONT to let it go on): a 400-frame job of 5 ms frames once did, on
    a loaded machine."""
    deadline = time.monotonic() + seconds
    while True:
        time.sleep(0.01)
        try:
            os.killpg(proc.pid, signal.SIGSTOP)
        except ProcessLookupError:                # the whole group has ended
            return
        if (proc.poll() is not None or time.monotonic() > deadline or
                len(list(folder.glob(pattern))) >= frames):
            return
        os.killpg(proc.pid, signal.SIGCONT)


def scene_from_toml(text: str, tmp_path: Path, name: str = "scene.toml"):
    import tbuffer
    path = tmp_path / name
    path.write_text(text)
    return tbuffer.load_scene(path)


def run_main(*args) -> int:
    """Run `tbuffer ...` in-process; return the exit code as the process's would be (0
    when it returns or exits with None, 1 for a message)."""
    from tbuffer.tools.cli import main
    try:
        main([str(a) for a in args])
    except SystemExit as e:
        return 0 if e.code is None else e.code if isinstance(e.code, int) else 1
    return 0


def boundary_mask(covered: np.ndarray) -> np.ndarray:
    """Covered pixels with at least one uncovered 4-neighbour (image edge excluded)."""
    c = covered
    inner = np.zeros_like(c)
    inner[1:-1, 1:-1] = (c[1:-1, 1:-1] & c[:-2, 1:-1] & c[2:, 1:-1] & c[1:-1, :-2] & c[1:-1, 2:])
    edge = c & ~inner
    edge[0, :] = edge[-1, :] = edge[:, 0] = edge[:, -1] = False
    return edge


def _browser_or_skip():
    why = None
    try:
        import selenium  # noqa: F401
    except ImportError:
        why = "selenium is not installed (pip install '.[test]')"
    chromium = shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")
    driver = shutil.which("chromedriver")
    if why is None and (chromium is None or driver is None):
        why = "no headless browser: apt-get install chromium chromium-driver"
    if why is not None:
        if os.environ.get("TBUFFER_REQUIRE_BROWSER") == "1":
            pytest.fail(f"TBUFFER_REQUIRE_BROWSER=1 but {why}")
        pytest.skip(why)
    return chromium, driver


# WebGL2 on SwiftShader (ANGLE's Vulkan on the CPU: test_opengl.py, test_view_webgl.py).
# With --disable-gpu too, Chromium composites the page in software, as it does on a machine
# without a GPU (cheaper for the streamed page's frames), and WebGL2 stays SwiftShader's.
WEBGL2_ARGS = ("--use-angle=swiftshader", "--enable-unsafe-swiftshader")
BROWSER_ARGS = ("--disable-gpu", "--hide-scrollbars", *WEBGL2_ARGS)


def chromium_driver(*args: str):
    """Headless Chromium through selenium, with `args` after the common ones (skips, or
    fails under TBUFFER_REQUIRE_BROWSER=1, as _browser_or_skip)."""
    chromium, driver = _browser_or_skip()
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service
    opts = webdriver.ChromeOptions()
    opts.binary_location = chromium
    for a in ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage", *args):
        opts.add_argument(a)
    return webdriver.Chrome(service=Service(driver), options=opts)


@pytest.fixture(scope="session")
def chromium_session():
    """One headless Chromium a test process for every page test (test_view.py,
    test_view_webgl.py, test_opengl.py, test_report_page.py, test_cross_origin.py): a start
    costs 1-3 CPU-seconds, and its GPU process keeps what SwiftShader compiled for the
    WebGL2 programs (the same programs in test_opengl.py and test_view_webgl.py)."""
    d = chromium_driver(*BROWSER_ARGS)
    yield d
    d.quit()


@pytest.fixture
def browser(chromium_session, request):
    """The session's headless Chromium, as each test finds a browser of its own: a 1200 x
    900 window, a 300 s script timeout (SwiftShader compiles a page's programs: slow at
    load), and no console messages from earlier tests (get_log reads those since it was
    last called). A viewer's page is not left open past the page tests that follow one
    another (each loads its own page): its socket would retry once a second."""
    d = chromium_session
    d.set_window_size(1200, 900)
    d.set_script_timeout(300)
    d.get_log("browser")
    yield d
    after = getattr(request.node, "next_item", None)
    if (after is None or "browser" not in after.fixturenames) and d.current_url.startswith("http"):
        d.get("about:blank")


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_teardown(item, nextitem):
    item.next_item = nextitem                   # (for the browser fixture's teardown)


ENGINE_PAGE = "tbuffer webgl"
ENGINE_NAMES = ("TBufferGL", "tbufferBase64", "tbufferSetupRows", "tbufferMesh",
                "tbufferTrimRows", "tbufferFrameSetup", "ROW_FLOATS")


def engine_page(driver):
    """A blank page with the page's T-Buffer (tbuffer/opengl/tbuffer_webgl.js) and the
    functions the tests call on window. Loaded once and kept between tests (a load costs
    ~0.3-0.5 CPU-seconds); each test makes engines, so WebGL2 contexts, of its own."""
    if driver.title != ENGINE_PAGE or not driver.execute_script("return !!window.TBufferGL"):
        from tbuffer.opengl.webgl import engine_source
        driver.get(f"data:text/html,<title>{ENGINE_PAGE}</title>")
        driver.execute_script(engine_source() + "\n" + " ".join(
            f"window.{name} = {name};" for name in ENGINE_NAMES))
    return driver


KEPT_PAYLOADS = 4          # the payloads an engine page keeps (a teapot's: ~2 MB of JSON)


def engine_script(driver, script: str, payload: dict, *args):
    """`script` run on the engine page (engine_page) with arguments[0] a copy of `payload`
    of its own and `args` after it. WebDriver takes ~0.25 s to send a scene's payload (its
    records: megabytes); the page keeps the JSON of the last few, by digest, so that the
    tests of one scene send it once (a copy parsed in the page: ~15 ms)."""
    import hashlib
    import json
    text = json.dumps(payload)
    key = hashlib.sha1(text.encode()).hexdigest()
    run = ("const kept = window.tbPayloads || (window.tbPayloads = new Map());"
           "const [key, text, ...rest] = arguments;"
           "if (text !== null) {"
           f"  if (kept.size >= {KEPT_PAYLOADS}) kept.delete(kept.keys().next().value);"
           "  kept.set(key, text);"
           "} else if (!kept.has(key)) return {tbPayloadMissing: true};"
           "return (function () {\n" + script + "\n}).apply(null, [JSON.parse(kept.get(key)), ...rest]);")
    d = engine_page(driver)
    out = d.execute_script(run, key, None, *args)
    if isinstance(out, dict) and out.get("tbPayloadMissing"):
        out = d.execute_script(run, key, text, *args)
    return out
