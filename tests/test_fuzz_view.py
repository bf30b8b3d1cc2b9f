"""Fuzzing `tbuffer view`'s /frame queries and WebSocket messages (issue 29, item 1;
tests/view_fuzzing.py): each gives the frame the same settings render in process, or one
clear error (a 400, an {"error"} message, or the protocol's close code), never a 500, a
logged traceback, a numpy warning or NaN/inf. Seeded: the same cases every run."""
from __future__ import annotations

import pytest

import view_fuzzing


def run(n, renderer, tracer) -> list[str]:
    seen = []
    view_fuzzing.fuzz_view(n, {"tbuffer": renderer, "raytrace": tracer},
                           on_case=lambda case, outcome: seen.append(outcome))
    return seen


def test_fuzz_view_quick_seeded_run(renderer, tracer):
    """60 cases (a few seconds): frames and errors on both surfaces."""
    seen = run(60, renderer, tracer)
    assert {"frame image", "frame error", "ws image", "ws error"} <= set(seen), set(seen)


@pytest.mark.slow
def test_fuzz_view_long_seeded_run(renderer, tracer):
    seen = run(600, renderer, tracer)
    assert {"frame image", "frame error", "ws image", "ws error", "ws refused"} <= set(seen)


def test_extreme_times_are_a_400_naming_the_range(renderer, tracer):
    """/frame?time=1e308 (was a 200 with numpy overflow warnings in the log): a 400 that
    names the parameter and the range; the edge itself renders."""
    import urllib.error
    import urllib.request
    with view_fuzzing.serving({"tbuffer": renderer, "raytrace": tracer}) as served:
        for q in ("1e308", "-1e31", "1.0000001e30"):
            with pytest.raises(urllib.error.HTTPError) as e:
                urllib.request.urlopen(served.url + "frame?time=" + q)
            assert e.value.code == 400
            assert e.value.read().decode() == (f"time must be within +-1e+30 (docs/conventions"
                                               f".md, Numeric range), got '{q}'")
        assert view_fuzzing.check_frame(served, [("time", "-1e30")]) == "image"
        view_fuzzing._check_log(served, "extreme times")


def test_the_view_property_catches_what_it_should(renderer, tracer, monkeypatch):
    """The checker fails a 500, a PNG that is not the in-process render, and a log record."""
    from tbuffer.tools import view as V
    with view_fuzzing.serving({"tbuffer": renderer, "raytrace": tracer}) as served:
        assert view_fuzzing.check_frame(served, [("time", "1")]) == "image"
        monkeypatch.setattr(V, "encode", lambda rgb8, fmt, e=V.encode: e(rgb8[::-1], fmt))
        with pytest.raises(view_fuzzing.FuzzFailure, match="differs"):
            view_fuzzing.check_frame(served, [("time", "2")])
        monkeypatch.setattr(V, "parse_query", lambda *a: 1 / 0)
        with pytest.raises(view_fuzzing.FuzzFailure, match="logged"):
            view_fuzzing.check_frame(served, [("time", "3")])


@pytest.mark.slow
def test_fuzz_script_runs_the_viewer_surface(capsys):
    import runpy
    from pathlib import Path
    main = runpy.run_path(str(Path(__file__).resolve().parents[1] / "bench" / "fuzz.py"))["main"]
    res = main(["15", "--surface", "view"])
    out = capsys.readouterr().out
    assert out.startswith("fuzz: 15 cases in ") and res["failures"] == [], out
    assert "  frame " in out and "  ws " in out
