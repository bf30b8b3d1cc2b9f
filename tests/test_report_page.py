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


def _page(tmp_path):
    """A report page with the real template: big figures, a wide diff table, tables."""
    figdir = tmp_path / "figures"
    figdir.mkdir()
    rgb = np.random.default_rng(0).random((1024, 1024, 3)).astype(np.float32)
    write_png(figdir / "big.png", preview_rgb8(rgb))
    diff = {f"metric_with_a_long_name_{i}": 123456.789 * i for i in range(30)}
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


def test_captions_give_steady_state_and_warm_up_apart(tmp_path):
    html = _page(tmp_path).read_text()
    assert "4.0 ms a frame (steady state, median of 2; first frame 50.0 ms with warm-up)" in html
    assert "15.0 ms a frame (steady state, median of 1; first frame 200.0 ms" in html
    assert 'class="scroll"' in html and "commit " in html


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
def test_real_quick_report_fits_800_px(browser, tmp_path):
    paper.run_paper(tmp_path / "p", size=96, rt_size=48, tables="tiny", progress=False)
    browser.set_window_size(800, 1000)
    browser.get((tmp_path / "p" / "index.html").as_uri())
    inner = browser.execute_script("return window.innerWidth")
    assert browser.execute_script("return document.body.scrollWidth") <= inner
    assert browser.execute_script("return document.documentElement.scrollWidth") <= inner
    assert browser.execute_script("return document.querySelectorAll('.scroll table').length") >= 3
