"""Every script in bench/ runs (tiny sizes): bench/ is the benchmark's home, not a drawer."""
from __future__ import annotations

import runpy
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "bench"


@pytest.mark.slow
def test_doppler_cost_script_reports_both_light_setups(capsys):
    main = runpy.run_path(str(BENCH / "doppler_cost.py"))["main"]
    main(["--frames", "1", "--size", "32"])
    out = capsys.readouterr().out
    assert "lights at rest with the objects" in out and "lights at rest in the camera frame" in out
    assert out.count("Doppler cost") == 2


@pytest.mark.slow
def test_doppler_texture_cost_script_reports_every_variant(capsys):
    main = runpy.run_path(str(BENCH / "doppler_texture_cost.py"))["main"]
    main(["--frames", "1", "--size", "32", "--tracer-size", "16"])
    out = capsys.readouterr().out
    for name in ("untextured", "textured (checker, globe)", "photo-like globe",
                 "textured, kernel without palettes"):
        assert f"  {name}" in out, out
    assert out.count("ray tracer") == 3 and out.count("tables") == 3


@pytest.mark.slow
def test_startup_script_reports_floor_and_one_shot_render(capsys):
    # Times are printed, never asserted: they depend on the machine and its load.
    main = runpy.run_path(str(BENCH / "startup.py"))["main"]
    res = main(["--repeats", "1", "--size", "16"])
    out = capsys.readouterr().out
    assert "floor (python + numpy + pyopencl + PoCL context and queue)" in out
    assert "one-shot `tbuffer render teapot` at 16x16" in out and "x the floor" in out
    assert res["floor_s"] > 0 and res["render_s"] > 0


@pytest.mark.slow
def test_view_latency_script_reports_in_process_and_served_medians(capsys):
    main = runpy.run_path(str(BENCH / "view_latency.py"))["main"]
    res = main(["--repeats", "1", "--size", "16", "--scene", "bars"])
    out = capsys.readouterr().out
    assert "in-process render (tbuffer, bars 16x16)" in out and "GET /frame round trip" in out
    assert "compile/start-up (apart)" in out and "x the in-process render" in out
    assert res["render_s"] > 0 and res["get_s"] > 0


@pytest.mark.slow
def test_fuzz_script_reports_the_case_count_and_failures(capsys):
    main = runpy.run_path(str(BENCH / "fuzz.py"))["main"]
    res = main(["20"])
    out = capsys.readouterr().out
    assert out.startswith(f"fuzz: {res['cases']} cases in ") and res["cases"] == 20, out
    assert "seconds by kind" in out and res["failures"] == []


@pytest.mark.slow
def test_opengl_speed_script_reports_both_backends(capsys, gl):
    main = runpy.run_path(str(BENCH / "opengl_speed.py"))["main"]
    res = main(["--frames", "1", "--size", "32"])
    out = capsys.readouterr().out
    assert "OpenCL" in out and "OpenGL" in out and "(goal <= 2x)" in out
    assert res["opencl_ms"] > 0 and res["opengl_ms"] > 0 and res["id_agreement"] > 0.99


@pytest.mark.slow
def test_batch_rate_script_reports_both_rates_and_the_ratio(capsys):
    main = runpy.run_path(str(BENCH / "batch_rate.py"))["main"]
    # one worker process a batch run (each costs ~1 CPU-second to start)
    res = main(["--frames", "4", "--size", "16", "--rounds", "1", "--scene", "bars",
                "--workers", "1",
                "--baseline", str(BENCH.parent)])        # this checkout as its own baseline
    out = capsys.readouterr().out
    assert "renderer's own rate" in out and "batch, steady" in out and "goal >= 0.5x" in out
    assert f"baseline {BENCH.parent}, steady" in out
    assert "encoder alone (EXR, zstd level 1 in 8-row strips):" in out
    assert res["render_fps"] > 0 and res["batch_steady_fps"] > 0 and res["ratio"] > 0
    assert res["encode_cpu_ms"] > 0 and 0 < res["cpu_bound_ratio"] < 1
    assert res["baseline_batch_steady_fps"] > 0 and len(res["baseline_round_ratios"]) == 1


@pytest.mark.slow
def test_shadow_cost_script_reports_both_frames_and_the_first(capsys):
    main = runpy.run_path(str(BENCH / "shadow_cost.py"))["main"]
    res = main(["--frames", "2"])
    out = capsys.readouterr().out
    assert "first frame with shadows" in out and "ratio:" in out and "goal <= 2x" in out
    assert res["with_s"] > 0 and res["without_s"] > 0 and res["exact"]["exact_pairs"] > 0


@pytest.mark.parametrize("window", ["800", "800x", "axb", "50x600", "800x600x2"])
def test_view_fps_script_refuses_a_bad_window(capsys, window):
    """--window is WIDTHxHEIGHT, each at least 100: anything else is a usage error (exit 2)
    before any server or browser starts."""
    main = runpy.run_path(str(BENCH / "view_fps.py"))["main"]
    with pytest.raises(SystemExit) as e:
        main(["--window", window])
    assert e.value.code == 2 and "--window takes WIDTHxHEIGHT" in capsys.readouterr().err


@pytest.mark.slow
def test_view_fps_script_reports_the_shown_rate(capsys):
    """Short runs (0.2 s of orbiting into the steady state, 0.5 s measured: a rate above 0
    is all that is asserted), both engines in one run (one server: a server start costs
    ~2 CPU-seconds); the page refusing webgl ends the run before its reference render."""
    from conftest import _browser_or_skip
    _browser_or_skip()
    main = runpy.run_path(str(BENCH / "view_fps.py"))["main"]
    short = ["--size", "32", "--seconds", "0.5", "--warmup", "0.2", "--window", "640x480"]
    res = main([*short, "--scene", "bars", "--engine", "stream,webgl"])
    out = capsys.readouterr().out
    assert "orbiting for" in out and "goal >= 30" in out and res["engine"] == "stream"
    assert "(640x480 window)" in out, out
    assert res["fps"] > 0 and res["render_s"] > 0
    assert [r["engine"] for r in res["runs"]] == ["stream", "webgl"], res
    assert [r["compositor"] for r in res["runs"]] == ["software", "swiftshader"], res
    assert out.count("orbiting for") == 2 and "webgl (swiftshader compositing)" in out, out
    assert res["runs"][1]["fps"] > 0, res
    with pytest.raises(SystemExit, match="engine stream, not webgl: .*shadows"):
        main([*short, "--scene", "shadow_box", "--engine", "webgl"])


def test_every_bench_script_is_tested():
    tested = {"batch_rate.py", "doppler_cost.py", "doppler_texture_cost.py", "fuzz.py",
              "kernel_profile.py", "opengl_speed.py", "shadow_cost.py", "startup.py",
              "view_fps.py", "view_latency.py", "view_soak.py"}     # view_soak.py: tests/test_view_soak.py
    assert {p.name for p in BENCH.glob("*.py")} == tested


@pytest.mark.slow
def test_kernel_profile_script_lists_stages_and_kernels(capsys):
    main = runpy.run_path(str(BENCH / "kernel_profile.py"))["main"]
    assert main(["--frames", "2", "--width", "48", "--height", "27", "--subdivisions", "1"]) == 0
    out = capsys.readouterr().out
    assert "dense_9600 48x27 0.9c, 9,600 triangles" in out
    for line in ("scan", "tbuffer", "shading", "host", "total", "setup_triangles", "raster_tiles",
                 "resolve_shade"):
        assert f"\n{line} " in out, (line, out)
