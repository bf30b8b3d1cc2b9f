"""The paper's report page (tbuffer paper -> index.html) in a real browser: headless
Chromium through selenium, at 800 and 1920 px. Nothing may stick out sideways (wide tables
scroll inside their wrapper, images scale down).

The `browser` fixture (conftest.py) skips, saying why, where selenium, chromium or
chromedriver is missing; TBUFFER_REQUIRE_BROWSER=1 (set by .ci/run) turns that skip into a
failure.
"""
from __future__ import annotations

import numpy as np
import pytest

from tbuffer.image import preview_rgb8, write_png
from tbuffer.tools import paper


_BIG_PNG: list = []          # the figure's bytes, made once a process (~0.5 CPU-seconds)


def _write_big_png(path) -> None:
    """A 1024 x 1024 figure (wider than the window: it must scale down), of gradients: its
    size is the point, and noise (3 MiB of PNG) costs more to encode and for the browser to
    decode."""
    if not _BIG_PNG:
        y, x = np.mgrid[0:1024, 0:1024].astype(np.float32) / 1024
        rgb = np.stack([x, y, 0.5 * (x + y)], axis=-1)
        write_png(path, preview_rgb8(rgb))
        _BIG_PNG.append(path.read_bytes())
    else:
        path.write_bytes(_BIG_PNG[0])


def _page(tmp_path, flip_mean=None):
    """A report page with the real template: big figures, a wide diff table, tables."""
    figdir = tmp_path / "figures"
    figdir.mkdir()
    _write_big_png(figdir / "big.png")
    diff = {f"metric_with_a_long_name_{i}": 123456.789 * i for i in range(30)}
    if flip_mean is not None:
        diff["flip_mean"] = flip_mean
    fig = {"id": "fig3", "title": "Figure 3: bars at rest", "caption": "caption " * 40,
           "scene": "bars", "size": [1024, 1024], "rt_size": [1024, 1024],
           "files": {"tbuffer_png": "figures/big.png", "tbuffer_exr": "figures/x.exr",
                     "raytrace_png": "figures/big.png", "raytrace_exr": "figures/y.exr",
                     "diff_png": "figures/big.png"},
           "timings": {"tbuffer": {"total": 0.05}, "raytrace": {"total": 0.2}},
           "frame_seconds": {"tbuffer": {"first": 0.05, "steady": 0.004, "repeats": 2},
                             "raytrace": {"first": 0.2, "steady": 0.015, "repeats": 1}},
           "diff": diff, "diff_image": "FLIP", "notes": ["n" * 300]}
    meta = {"device": "test device", "raytracer": {"available": True, "note": None},
            "diff_available": True}
    return paper.write_index(tmp_path, [fig], meta, None, ["figures/big.png"], 1.0)


def _wide_page(tmp_path, monkeypatch):
    """The page with tables shaped like Tables 1-3 of a full run: 20 columns, one of them
    the ray tracer's long stage list (what overflowed at 1000 and 1400 px)."""
    from tbuffer.tools.bench import Table
    headers = ["renderer", "shadows", "polygons", "triangles", "resolution", "scan ms",
               "tbuffer ms", "shading ms", "shadows ms", "other ms", "total ms", "polygons/s",
               "peak RSS MiB", "speed-up vs ray tracer", "Embree floor ms", "total / floor",
               "ray-tracer stages ms", "paper polygons", "paper total s", "paper speed-up"]
    stages = "build 1 / bvh_build 0 / jit_compile 0 / trace 14 / intersect 5 / shade 20 / shadow 0"
    rows = [["T-Buffer", "off", "9,248", "18,360", "512x512"] + ["1.9"] * 11 + ["", "9,121", "12.4", "n/a"],
            ["ray tracer", "off", "9,248", "18,360", "512x512"] + ["556.98 k"] * 11 + [stages, "9,121", "n/a", "n/a"]]
    tables = [Table(f"Table {i}: teapot", headers, rows, ["note"], left=2) for i in (1, 2, 3)]
    monkeypatch.setattr(paper, "ratio_table", lambda r: Table("ratios", ["a"], [["1"]], [], left=1))
    monkeypatch.setattr(paper, "result_tables", lambda r: tables)
    monkeypatch.setattr(paper, "machine_lines", lambda r, mode=None: ["machine", mode])
    meta = {"device": "d", "raytracer": {"available": True, "note": None}, "diff_available": True,
            "mode": paper.paper_mode("full", 512, 512, "quick")}
    return paper.write_index(tmp_path, [], meta, {"fake": True}, [], 1.0)


def test_header_says_which_run(tmp_path, monkeypatch):
    """A full run's header said "mode quick" (the bench preset's name)."""
    html = _wide_page(tmp_path, monkeypatch).read_text()
    assert "paper full run: figures 512 px, ray tracer 512 px, benchmark tables: the " \
           "&#39;quick&#39; preset of tbuffer bench" in html
    assert "mode quick" not in html
    assert paper.paper_mode("quick", 96, 48, "tiny").startswith("paper --quick: figures 96 px")


def test_flip_caption_explains_a_black_map():
    assert "all-black map means the renderers agree" in paper.flip_note(3.2e-6)
    assert "mean error 3.2e-06" in paper.flip_note(3.2e-6)
    assert "all-black" not in paper.flip_note(0.05) and "0 (black: no error) to 1" in paper.flip_note(0.05)


def test_flip_caption_on_the_page(tmp_path):
    import re
    html = _page(tmp_path, flip_mean=3e-6).read_text()
    caption = re.search(r'alt="fig3 difference"><figcaption>(.*?)</figcaption>', html, re.S).group(1)
    assert "FLIP" in caption and "mean error 3e-06" in caption and "renderers agree" in caption


@pytest.mark.xdist_group("browser")            # (the page tests' worker: test_view.py)
@pytest.mark.parametrize("width", [1000, 1400])
def test_wide_tables_scroll_in_their_own_box(browser, tmp_path, monkeypatch, width):
    path = _wide_page(tmp_path, monkeypatch)
    browser.set_window_size(width, 1000)
    browser.get(path.as_uri())
    inner = browser.execute_script("return window.innerWidth")
    assert browser.execute_script("return document.documentElement.scrollWidth") <= inner
    boxes = browser.execute_script("""return [...document.querySelectorAll('table.wide')].map(t => {
        const w = t.parentElement, r = w.getBoundingClientRect();
        return [w.className, getComputedStyle(w).overflowX, w.scrollWidth, w.clientWidth, r.right];
    })""")
    assert len(boxes) == 3
    for cls, overflow, scroll_w, client_w, right in boxes:
        assert cls == "scroll" and overflow == "auto" and right <= inner
        assert scroll_w > client_w            # 20 columns: it scrolls, inside its box
    # the long stage list wraps instead of widening its column
    long_h = browser.execute_script("return document.querySelector('td.long').offsetHeight")
    num_h = browser.execute_script("return document.querySelector('td.num').offsetHeight")
    assert long_h > num_h


def test_captions_give_steady_state_and_warm_up_apart(tmp_path):
    html = _page(tmp_path).read_text()
    assert "4.0 ms a frame (steady state, median of 2; first frame 50.0 ms with warm-up)" in html
    assert "15.0 ms a frame (steady state, median of 1; first frame 200.0 ms" in html
    assert 'class="scroll"' in html and "commit " in html


@pytest.mark.xdist_group("browser")            # (the page tests' worker: test_view.py)
@pytest.mark.parametrize("width", [800, 1920])
def test_report_page_fits_the_window(browser, tmp_path, width):
    path = _page(tmp_path)
    browser.set_window_size(width, 1000)
    browser.get(path.as_uri())
    inner = browser.execute_script("return window.innerWidth")
    assert abs(inner - width) <= 32, inner
    scroll = browser.execute_script("return document.body.scrollWidth")
    doc_scroll = browser.execute_script("return document.documentElement.scrollWidth")
    assert scroll <= inner and doc_scroll <= inner, (scroll, doc_scroll, inner)
    # The wide table scrolls inside its wrapper rather than the page.
    wrapped = browser.execute_script(
        "const w = document.querySelector('.scroll'); return [w.scrollWidth, w.clientWidth]")
    assert wrapped[0] > wrapped[1] if width == 800 else True
    imgs = browser.execute_script(
        "return [...document.images].map(i => i.getBoundingClientRect().right)")
    assert imgs and max(imgs) <= inner


@pytest.mark.slow
@pytest.mark.xdist_group("paper_quick")        # (test_bench.py's paper test's worker: one paper run)
def test_real_quick_report_fits_800_px(browser, paper_quick):
    out, res = paper_quick
    assert res.exit_code == 0, res.output
    browser.set_window_size(800, 1000)
    browser.get((out / "index.html").as_uri())
    inner = browser.execute_script("return window.innerWidth")
    assert browser.execute_script("return document.body.scrollWidth") <= inner
    assert browser.execute_script("return document.documentElement.scrollWidth") <= inner
    assert browser.execute_script("return document.querySelectorAll('.scroll table').length") >= 3
