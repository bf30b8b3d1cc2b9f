"""The benchmark harness and `tbuffer paper`: schema, table layout, outputs, errors.

No timing assertions here: the speed goals are recorded by `tbuffer bench`, not tested.
"""
from __future__ import annotations

import json
import re

import pytest

from tbuffer.tools import bench
from tbuffer.tools.bench import BenchConfig, TABLES

CASE_KEYS = {"scene", "beta", "shadows", "renderer", "triangles", "polygons", "width", "height",
             "seconds", "polygons_per_second", "peak_memory_bytes", "device"}


@pytest.fixture(scope="module")
def tiny_results():
    return bench.run_bench(BenchConfig.tiny(), progress=False)


@pytest.mark.slow
def test_tiny_run_has_schema_keys(tiny_results):
    r = tiny_results
    assert r["schema"] == bench.SCHEMA
    assert {"cpu", "logical_cores", "memory_bytes", "device", "python"} <= set(r["machine"])
    assert r["compile"] and all("renderer_seconds" in v for v in r["compile"].values())
    json.loads(json.dumps(r, default=bench._json_default))   # serialisable
    for c in r["cases"]:
        assert CASE_KEYS <= set(c), CASE_KEYS - set(c)
        assert {"scan", "tbuffer", "shading", "total"} <= set(c["seconds"])
        assert c["width"] == c["height"] == 32
    ok = [c for c in r["cases"] if c["renderer"] == "tbuffer"]
    assert all(c["status"] == "ok" and c["seconds"]["total"] > 0 for c in ok)
    assert all(c["triangles"] > 0 and c["polygons"] > 0 and c["peak_memory_bytes"] > 0 for c in ok)
    assert all(c["device_buffer_bytes"] > 0 and c["polygons_per_second"] > 0 for c in ok)


@pytest.mark.slow
def test_every_table_row_with_both_renderers(tiny_results):
    cases = tiny_results["cases"]
    for table, scene, beta in TABLES:
        for shadows in (False, True):
            for renderer in bench.RENDERERS:
                c = bench.find_case(cases, table=table, renderer=renderer, shadows=shadows)
                assert c is not None, (table, renderer, shadows)
                assert c["scene"] == scene and c["beta"] == pytest.approx(beta)
                if c["status"] != "ok":
                    assert c["note"]          # a missing ray tracer says why
                if renderer == "raytrace" and tiny_results["raytracer"]["available"]:
                    assert c["status"] == "ok" and c["seconds"]["total"] > 0


@pytest.mark.slow
def test_sweeps_and_goals_present(tiny_results):
    sw = tiny_results["sweeps"]
    assert [c["triangles"] for c in sw["triangles"] if c["renderer"] == "tbuffer"] == [320, 1280]
    assert {c["tile_height"] for c in sw["tile_height"]} == {8, 16}
    assert {c["beta"] for c in sw["beta"]} == {0.0, 0.9}
    ids = [g["id"] for g in tiny_results["goals"]]
    assert ids == ["frame_10ms", "beta_ratio", "speedup_noshadows", "speedup_shadows",
                   "1m_time", "1m_memory", "tracer_floor", "floor_teapot", "floor_1_31m",
                   "floor_sweep", "shadow_speed", "shadow_error",
                   "anchor_teapot_packets", "anchor_teapot_llvmpipe", "anchor_dense_packets",
                   "anchor_dense_llvmpipe"]
    # 32x32 is not the goals' 512x512: nothing is judged.
    assert all(g["passed"] is None for g in tiny_results["goals"])


@pytest.mark.slow
def test_markdown_layout(tiny_results):
    md = bench.to_markdown(tiny_results)
    for n in (1, 2, 3):
        assert f"## Table {n}:" in md
    header = next(line for line in md.splitlines() if line.startswith("| renderer |"))
    cols = [h.strip() for h in header.strip("|").split("|")]
    assert {"paper total s", "paper polygons", "paper speed-up", "total ms", "polygons/s"} <= set(cols)
    # Every table row has as many cells as its header.
    for block in md.split("\n\n"):
        lines = [ln for ln in block.splitlines() if ln.startswith("|")]
        if lines:
            assert len({ln.count("|") for ln in lines}) == 1, block
    assert "12.4" in md and "18.9" in md and "9,121" in md and "n/a" in md
    assert "## Speed goals" in md and "## Sweep: triangles" in md


def _fake(table, renderer, shadows, total, status="ok"):
    return {"table": table, "renderer": renderer, "shadows": shadows, "status": status,
            "seconds": {"total": total}}


def test_beta_ratio_is_judged_from_the_alternating_pair_where_it_ran():
    """beta_ratio: from beta_pair (0.0c and 0.9c frames alternating) where the bench ran it,
    else from Tables 1 and 2's rows; a failed pair case falls back to the rows."""
    rows = [_fake(1, "tbuffer", False, 0.002), _fake(2, "tbuffer", False, 0.004)]   # 2x: fails
    pair = [dict(_fake(1, "tbuffer", False, 0.002), frames=30),
            dict(_fake(2, "tbuffer", False, 0.0021), frames=30)]
    def beta(results):
        goals = {g["id"]: g for g in bench.check_goals(dict(results, config={"size": 512}))}
        return goals["beta_ratio"]
    g = beta({"cases": rows, "beta_pair": pair})
    assert g["measured"] == pytest.approx(1.05) and g["passed"] is True
    assert "30 frames each" in g["note"]
    g = beta({"cases": rows})
    assert g["measured"] == pytest.approx(2.0) and g["passed"] is False
    assert "Tables 1 and 2" in g["note"]
    g = beta({"cases": rows, "beta_pair": [pair[0], dict(pair[1], status="error")]})
    assert g["measured"] == pytest.approx(2.0)


def test_goal_logic_on_synthetic_results():
    cases = []
    for table, _, _ in TABLES:
        for sh in (False, True):
            tb = {1: 0.008, 2: 0.009, 3: 0.002}[table] * (2 if sh else 1)
            cases += [_fake(table, "tbuffer", sh, tb), _fake(table, "raytrace", sh, tb * 12)]
    cases[-1]["seconds"]["total"] = 0.004 * 5            # bars with shadows: only 5x
    g1 = {"goal": "1m_triangles", "status": "ok", "seconds": {"total": 0.5}, "triangles": 1_064_960,
          "width": 1920, "height": 1080, "peak_memory_bytes": 3 * 2**30}
    goals = {g["id"]: g for g in bench.check_goals(
        {"cases": cases, "config": {"size": 512}, "goal_cases": [g1]})}
    assert goals["frame_10ms"]["passed"] is True
    assert goals["beta_ratio"]["passed"] is True and goals["beta_ratio"]["measured"] == pytest.approx(1.125)
    # The paper's 6x on every row (issue 27): 12x everywhere passes; bars with shadows at 5x fails
    assert goals["speedup_noshadows"]["passed"] is True
    assert goals["speedup_noshadows"]["measured"] == pytest.approx(12)
    assert goals["speedup_shadows"]["passed"] is False
    assert goals["speedup_shadows"]["measured"] == pytest.approx(5)
    assert "table 3" in goals["speedup_shadows"]["note"]
    assert goals["1m_time"]["passed"] is True and goals["1m_memory"]["passed"] is False
    # A missing ray tracer leaves the speed-up goals unjudged rather than failed.
    cases = [c for c in cases if c["renderer"] == "tbuffer"]
    goals = {g["id"]: g for g in bench.check_goals({"cases": cases, "config": {"size": 512}})}
    assert goals["speedup_shadows"]["measured"] is None and goals["1m_time"]["passed"] is None
    assert goals["tracer_floor"]["passed"] is None and goals["shadow_speed"]["passed"] is None


def test_tracer_and_shadow_goals_on_synthetic_results():
    """Issue 17: the ray tracer's teapot 0.9c row against the Embree floor; issue 13: the
    worst scene's T-Buffer / ray tracer ratio and fraction of pixels > 5% off."""
    rt = dict(_fake(2, "raytrace", False, 0.02), floor_ratio=2.5)
    shadow = [{"scene": "shadow_box", "width": 384, "height": 256, "tbuffer_seconds": 0.01,
               "raytrace_seconds": 0.04, "tbuffer_over_raytrace": 0.25, "off_fraction": 0.0001},
              {"scene": "shadow_sphere", "width": 384, "height": 256, "tbuffer_seconds": 0.03,
               "raytrace_seconds": 0.05, "tbuffer_over_raytrace": 0.6, "off_fraction": 0.0}]
    goals = {g["id"]: g for g in bench.check_goals(
        {"cases": [rt], "config": {"size": 512}, "shadow_cases": shadow})}
    assert goals["tracer_floor"]["passed"] is True and goals["tracer_floor"]["measured"] == 2.5
    assert goals["shadow_speed"]["passed"] is False and "shadow_sphere" in goals["shadow_speed"]["note"]
    assert goals["shadow_error"]["passed"] is True
    assert goals["shadow_error"]["measured"] == pytest.approx(0.0001)
    assert "0.010%" in bench.goal_summary({"goals": [goals["shadow_error"]]})
    # A scene at another size is measured, not judged.
    shadow[1]["width"] = 48
    goals = {g["id"]: g for g in bench.check_goals(
        {"cases": [rt], "config": {"size": 512}, "shadow_cases": shadow})}
    assert goals["shadow_speed"]["passed"] is None and "not judged" in goals["shadow_speed"]["note"]


@pytest.mark.slow
def test_bench_cli_writes_outputs(tmp_path):
    from click.testing import CliRunner
    runner = CliRunner()
    # (the tables alone: the floor, OpenGL and anchor columns are tiny_results' claims)
    res = runner.invoke(bench.command, ["--tiny", "--no-sweeps", "--no-floor", "--no-opengl",
                                        "--no-anchors", "--no-dense",
                                        "--json", str(tmp_path / "r.json"),
                                        "--markdown", str(tmp_path / "r.md"),
                                        "--plots", str(tmp_path / "plots")])
    assert res.exit_code == 0, res.output
    data = json.loads((tmp_path / "r.json").read_text())
    assert len(data["cases"]) == len(TABLES) * 2 * 2
    assert "| renderer |" in (tmp_path / "r.md").read_text()
    assert not list(tmp_path.glob(".*part*"))       # no temporary files left behind


@pytest.mark.slow
def test_plots_written(tiny_results, tmp_path):
    paths = bench.write_plots(tiny_results, tmp_path / "plots")
    names = sorted(p.name for p in paths)
    assert names == ["beta.png", "resolution.png", "tile_height.png", "triangles.png"]
    assert all(p.read_bytes()[:4] == b"\x89PNG" for p in paths)


@pytest.mark.slow
@pytest.mark.xdist_group("paper_quick")
def test_paper_quick_writes_index(paper_quick):
    from tbuffer.tools import paper
    out, res = paper_quick
    assert res.exit_code == 0, res.output
    html = (out / "index.html").read_text()
    srcs = re.findall(r'<img src="([^"]+)"', html)
    assert len(srcs) >= len(paper.FIGURES) + 4          # figures + 4 plots
    for s in srcs:
        assert (out / s).is_file(), s
    for f in paper.FIGURES:
        assert (out / "figures" / f"{f.id}_tbuffer.exr").is_file()
    assert "Table 1" in html and "Measured ratios" in html
    # The pass/fail goals stay in `tbuffer bench`: the paper greets nobody with [FAIL].
    assert "Speed goals" not in html and "FAIL" not in html and "PASS" not in html
    assert "[FAIL]" not in res.output and "[PASS]" not in res.output
    assert "T-Buffer / floor" in res.output and "ray tracer / T-Buffer" in res.output
    assert "Measured in this run: T-Buffer on" in res.output
    doc = json.loads((out / "paper.json").read_text())
    assert "goals" not in doc and "goals" not in json.loads((out / "bench" / "results.json").read_text())
    teapot = [r for r in doc["ratios"] if r.get("scene") == "teapot"]
    assert len(teapot) == 4 and all(r["tbuffer_over_floor"] > 0 for r in teapot)
    assert [f["id"] for f in doc["figures"]] == [f.id for f in paper.FIGURES]
    assert (out / "bench" / "results.json").is_file() and (out / "diffs.json").is_file()
    fig5 = next(f for f in doc["figures"] if f["id"] == "fig5")
    assert fig5["info"]["samples"] > 1                   # the 0.05 shutter really blurs
    assert fig5["shutter"][0] == pytest.approx(0.05)


@pytest.mark.parametrize("kind", ["file", "no_parent"])
def test_bad_output_folder(tmp_path, capsys, kind):
    from tbuffer.tools.cli import main
    if kind == "file":
        target = tmp_path / "taken"
        target.write_text("x")
    else:
        target = tmp_path / "missing" / "out"
    with pytest.raises(SystemExit) as e:
        main(["paper", "--out", str(target), "--quick"])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: --out") and len(err.splitlines()) == 1
    assert ("not a folder" in err) if kind == "file" else ("does not exist" in err)


def test_bench_bad_json_path(tmp_path, capsys):
    from tbuffer.tools.cli import main
    with pytest.raises(SystemExit) as e:
        main(["bench", "--tiny", "--json", str(tmp_path / "nope" / "r.json")])
    assert e.value.code == 2
    assert "does not exist" in capsys.readouterr().err


class _FakeRayTracer:
    """Stands in for raytrace_ref.RayTracer: the T-Buffer image, total time only, 3x slower."""

    def __init__(self, threads=None):
        import tbuffer
        self.r = tbuffer.Renderer()
        self.scenes = self.r.scenes             # the prepared flow (bench.measure.animation)

    def render(self, scene):
        return self._slower(lambda: self.r.render(scene))

    def render_frame(self, prepared, imaging_time):
        return self._slower(lambda: self.r.render_frame(prepared, imaging_time))

    @staticmethod
    def _slower(render):
        import time
        t0 = time.perf_counter()
        img = render()
        time.sleep(4 * img.timings["total"])    # a tracer clearly slower, even on a loaded machine
        img.timings = {"total": time.perf_counter() - t0}
        img.info = {"renderer": "raytrace", "rays_per_second": 1e6}
        return img


def _fake_compare(a, b):
    import numpy as np
    return {"prim_agreement": float(np.mean(a.prim_id == b.prim_id)), "psnr": float("inf"),
            "ssim": 1.0}


@pytest.fixture
def fake_renderers(monkeypatch):
    from tbuffer.tools import paper
    fake = lambda threads=None: (_FakeRayTracer(threads), "")   # noqa: E731
    monkeypatch.setattr(bench.measure, "load_raytracer", fake)   # (where run_bench looks it up)
    monkeypatch.setattr(paper, "load_raytracer", fake)
    monkeypatch.setattr(paper, "load_compare", lambda: _fake_compare)


@pytest.mark.slow
def test_integration_with_a_ray_tracer(fake_renderers):
    """The tables' ray-tracer rows, their speed-ups and goals, with the stand-in tracer; the
    run's other parts (floor, anchors, OpenGL, features, shadow scenes, the dense case) are
    tiny_results' and left out here (they were 90 % of this run's time)."""
    r = bench.run_bench(BenchConfig.tiny(sphere_subdivisions=[0], resolutions=[], betas=[],
                                         tile_heights=[], floor=False, anchors=False,
                                         opengl=False, features=False, shadow_scenes=False,
                                         dense=False), progress=False)
    rt = [c for c in r["cases"] if c["renderer"] == "raytrace"]
    assert len(rt) == 6 and all(c["status"] == "ok" for c in rt)
    assert all(c["seconds"]["total"] > 0 and c["seconds"]["scan"] is None for c in rt)
    assert all(c["rays_per_second"] == 1e6 and c["triangles"] > 0 for c in rt)
    md = bench.to_markdown(r)
    assert re.search(r"\| T-Buffer \| off \|.*\| \d+\.\dx \|", md)   # a measured speed-up
    goals = {g["id"]: g for g in r["goals"]}
    assert goals["speedup_noshadows"]["measured"] > 1      # measured, though not judged at 32x32


@pytest.mark.slow
def test_paper_with_a_ray_tracer_and_diff(fake_renderers, tmp_path):
    from tbuffer.tools import paper
    doc = paper.run_paper(tmp_path / "p", size=48, rt_size=32, tables="none", progress=False)
    for f in doc["figures"]:
        assert f["diff"]["prim_agreement"] == 1.0 and f["diff"]["psnr"] == "inf"
        for key in ("raytrace_png", "raytrace_exr", "diff_png", "tbuffer_pair_exr"):
            assert (tmp_path / "p" / f["files"][key]).is_file()
    html = (tmp_path / "p" / "index.html").read_text()
    assert "prim_agreement" in html and "fig7_raytrace.png" in html
    diffs = json.loads((tmp_path / "p" / "diffs.json").read_text())
    assert set(diffs) == {f.id for f in paper.FIGURES}


# ----------------------------------------------------------------------------- Embree floor

def _floored(cases):
    return [c for c in cases if c.get("floor") is not None]


@pytest.mark.slow
def test_floor_column_beside_every_row(tiny_results):
    r = tiny_results
    rows = r["cases"] + [c for pts in r["sweeps"].values() for c in pts]
    tb_rows = [c for c in rows if c["renderer"] == "tbuffer"]
    assert tb_rows and len(_floored(tb_rows)) == len(tb_rows)        # every T-Buffer row
    assert len(_floored(r["cases"])) == len(r["cases"])               # every table row
    for c in rows:
        fl = c["floor"]
        assert fl["status"] == "ok" and fl["seconds"] > 0 and fl["build_seconds"] > 0
        assert fl["frame_seconds"] and fl["rays"] == c["width"] * c["height"]
        assert fl["rays_per_second"] > 0 and fl["threads"] >= 1
        assert c["floor_seconds"] == fl["seconds"]
        if c["status"] == "ok":
            assert c["floor_ratio"] == pytest.approx(c["seconds"]["total"] / fl["seconds"])
        else:
            assert c["floor_ratio"] is None
    # The table's T-Buffer row and ray-tracer row share one floor measurement.
    for table, _, _ in TABLES:
        tb = bench.find_case(r["cases"], table=table, renderer="tbuffer", shadows=False)
        rt = bench.find_case(r["cases"], table=table, renderer="raytrace", shadows=False)
        assert tb["floor"] is rt["floor"]
    big = bench.find_case(r["goal_cases"], goal="floor_big")
    assert big["triangles"] == 1280 and (big["width"], big["height"]) == (64, 36)
    assert big["floor_ratio"] == pytest.approx(big["seconds"]["total"] / big["floor_seconds"])


@pytest.mark.slow
def test_floor_in_markdown_and_goals(tiny_results):
    md = bench.to_markdown(tiny_results)
    header = next(line for line in md.splitlines() if line.startswith("| renderer |"))
    assert "| Embree floor ms | total / floor |" in header
    sweep = next(line for line in md.splitlines() if line.startswith("| triangles |"))
    assert "Embree floor ms" in sweep and "total / floor" in sweep
    assert "## Goal cases against the Embree floor" in md
    goals = {g["id"]: g for g in tiny_results["goals"]}
    tb = bench.find_case(tiny_results["cases"], table=2, renderer="tbuffer", shadows=False)
    assert goals["floor_teapot"]["measured"] == tb["floor_ratio"]
    assert goals["floor_teapot"]["threshold"] == 0.5 and goals["floor_teapot"]["passed"] is None
    worst = max(c["floor_ratio"] for c in tiny_results["sweeps"]["triangles"]
                if c["renderer"] == "tbuffer")
    assert goals["floor_sweep"]["measured"] == worst
    assert goals["floor_1_31m"]["measured"] > 0 and "stand-in" in goals["floor_1_31m"]["note"]
    lines = bench.ratio_lines(tiny_results)
    assert "T-Buffer / floor" in lines and tiny_results["machine"]["device"] in lines


def test_floor_goals_on_synthetic_results():
    def case(table, renderer, total, floor):
        return {"table": table, "renderer": renderer, "shadows": False, "status": "ok",
                "seconds": {"total": total}, "floor_seconds": floor, "floor": {"status": "ok"},
                "floor_ratio": total / floor, "width": 512, "height": 512}
    cases = [case(2, "tbuffer", 0.004, 0.010), case(2, "raytrace", 0.2, 0.010)]
    sweep = [dict(case(None, "tbuffer", t, 0.01), triangles=n, sweep="triangles")
             for n, t in ((1280, 0.002), (1_310_720, 0.006))]
    big = dict(case(None, "tbuffer", 0.03, 0.05), goal="floor_big", triangles=1_310_720,
               width=1920, height=1080)
    goals = {g["id"]: g for g in bench.check_goals(
        {"cases": cases, "config": {"size": 512}, "sweeps": {"triangles": sweep},
         "goal_cases": [big]})}
    assert goals["floor_teapot"]["passed"] is True
    assert goals["floor_teapot"]["measured"] == pytest.approx(0.4)
    assert goals["floor_1_31m"]["passed"] is False            # 0.6x
    assert goals["floor_sweep"]["passed"] is False and "1,310,720" in goals["floor_sweep"]["note"]
    # A sweep point without its floor leaves the sweep goal unjudged, not passed.
    sweep[1].update(floor_ratio=None, floor_seconds=None, floor={"status": "unavailable",
                                                                   "note": "no embreex"})
    goals = {g["id"]: g for g in bench.check_goals(
        {"cases": cases, "config": {"size": 512}, "sweeps": {"triangles": sweep}})}
    assert goals["floor_sweep"]["passed"] is None and "no embreex" in goals["floor_sweep"]["note"]
    assert goals["floor_1_31m"]["passed"] is None
    ratios = bench.measured_ratios({"cases": cases})
    assert ratios[0]["tbuffer_over_floor"] == pytest.approx(0.4)
    assert ratios[0]["speedup_vs_raytrace"] == pytest.approx(50)
    assert ratios[0]["raytrace_over_floor"] == pytest.approx(20)


def test_embree_floor_pass():
    pytest.importorskip("embreex")
    from tbuffer.tools import floor
    scene = bench.sphere_grid_scene(1, 40, 30, 0.9)
    r = floor.measure_floor(scene, repeats=3, warmup=1, threads=2)
    assert r["status"] == "ok" and r["triangles"] == 1280 and r["rays"] == 1200
    assert len(r["frame_seconds"]) == 3 and r["seconds"] > 0 and r["build_seconds"] > 0
    assert 0 < r["hits"] < r["rays"]                  # the spheres cover part of the screen
    # Same hits with one thread and with several (row chunks cover every pixel once).
    assert floor.measure_floor(scene, repeats=1, warmup=0, threads=1)["hits"] == r["hits"]


def test_warmup_lasts_at_least_the_minimum_time():
    """measure_case warms up for `warmup` frames and then until warmup_min_seconds have
    passed after the first frame (the steady state after a new scene: a slow first frame,
    which builds the scene, does not count); no warmup frames when warmup is 0."""
    import time

    from tbuffer.image import Image
    import numpy as np
    scene = bench.sphere_grid_scene(1, 8, 8, 0.9)
    calls = []

    def render(_scene):
        calls.append(time.perf_counter())
        time.sleep(0.01)
        z = np.zeros((8, 8), np.float32)
        return Image(rgb=np.zeros((8, 8, 3), np.float32), t=z, z=z, prim_id=z.astype(np.uint32),
                     obj_id=z.astype(np.uint32), timings={"total": 0.01}, info={})

    case = bench.measure_case(render, scene, "raytrace", repeats=2, warmup=1,
                              warmup_min_seconds=0.08)
    # (frames of at least 10 ms: about 9 warm-up frames on an idle machine, fewer when a
    # loaded one sleeps longer; the spans below hold either way)
    done = case["warmup_frames"]
    assert done >= 2 and case["warmup_seconds"] >= 0.08
    assert len(calls) == done + 2
    # after the first frame, until the first timed one (the warmup's last frame ends just
    # before it starts: a frame slower than its 10 ms sleep, under load, shortens no span)
    assert calls[done] - calls[1] >= 0.07
    calls.clear()
    slow_first = []

    def render_slow_first(_scene):                # the first frame alone outlasts the minimum
        if not slow_first:
            slow_first.append(1)
            time.sleep(0.1)
        return render(_scene)

    case = bench.measure_case(render_slow_first, scene, "raytrace", repeats=2, warmup=1,
                              warmup_min_seconds=0.05)
    done = case["warmup_frames"]
    assert done >= 2 and case["warmup_seconds"] >= 0.15
    assert calls[done] - calls[1] >= 0.045
    calls.clear()
    case = bench.measure_case(render, scene, "raytrace", repeats=2, warmup=3)
    assert case["warmup_frames"] == 3 and len(calls) == 5
    calls.clear()
    case = bench.measure_case(render, scene, "raytrace", repeats=1, warmup=0,
                              warmup_min_seconds=1.0)
    assert case["warmup_frames"] == 0 and len(calls) == 1


def test_every_timed_frame_is_a_new_imaging_time():
    """As in a user's animation: per-event caches and uploads are not skipped (issue 27);
    the scene's own time is put back afterwards."""
    from tbuffer.image import Image
    import numpy as np
    scene = bench.sphere_grid_scene(1, 8, 8, 0.9)
    t0 = scene.camera.time
    times = []

    def render(s):
        times.append(s.camera.time)
        z = np.zeros((8, 8), np.float32)
        return Image(rgb=np.zeros((8, 8, 3), np.float32), t=z, z=z, prim_id=z.astype(np.uint32),
                     obj_id=z.astype(np.uint32), timings={"total": 0.01}, info={})

    bench.measure_case(render, scene, "raytrace", repeats=5, warmup=2)
    assert len(times) == 7 and len(set(times)) == 7 and all(t != t0 for t in times)
    assert max(times) - t0 < 1e-2 and scene.camera.time == t0


@pytest.mark.slow
def test_anchor_cases(tiny_results):
    """Issue 27: the anchors beside the T-Buffer and the floor, ratios from one run; a
    missing part says why; the T-Buffer's stage times name the host time."""
    ac = tiny_results["anchor_cases"]
    assert [a["scene"] for a in ac] == ["teapot", "dense_9600"]
    for a in ac:
        tb = a["tbuffer"]
        assert tb["status"] == "ok" and tb["frames"] >= 2          # both halves
        host = tb["seconds"]["host"]
        named = sum(v for k, v in tb["seconds"].items()
                    if v is not None and k not in ("total", "host"))
        assert host == pytest.approx(max(tb["seconds"]["total"] - named, 0.0), abs=2e-3)
        for part in ("packets", "llvmpipe"):
            p = a[part]
            if p["status"] == "ok":
                assert p["seconds"] > 0 and a[f"tbuffer_over_{part}"] == pytest.approx(
                    a["tbuffer_seconds"] / p["seconds"])
                assert p["threads"] == 2 and p["triangles"] == tb["triangles"]
            else:
                assert p["note"] and a[f"tbuffer_over_{part}"] is None
    md = bench.to_markdown(tiny_results)
    assert "## Anchors: Embree packets and Mesa llvmpipe" in md and "host ms" in md


def test_anchor_unavailable_says_why(monkeypatch):
    from tbuffer.tools import anchors
    from tbuffer.tools.anchors import embree_packets, llvmpipe
    from tbuffer.tools.bench.measure import anchor_record
    from tbuffer.tools.bench.tables import anchor_tables
    monkeypatch.setattr(embree_packets, "packets_available", lambda: (False, "no numba here"))
    monkeypatch.setattr(llvmpipe, "llvmpipe_available", lambda threads=2: (False, "no EGL here"))
    scene = bench.sphere_grid_scene(0, 8, 8)
    p, g = anchors.measure_packets(scene), anchors.measure_llvmpipe(scene)
    assert (p["status"], p["note"]) == ("unavailable", "no numba here")
    assert (g["status"], g["note"]) == ("unavailable", "no EGL here")
    tb = {"scene": "s", "beta": 0.9, "width": 8, "height": 8, "triangles": 320,
          "status": "ok", "seconds": {"total": 0.01, "host": 0.002}}
    a = anchor_record("s 8x8", tb, p, g)
    assert a["tbuffer_over_packets"] is None and a["tbuffer_over_llvmpipe"] is None
    row = anchor_tables({"anchor_cases": [a]})[0].rows[0]
    assert "unavailable: no numba here" in row and "unavailable: no EGL here" in row
    goals = {g["id"]: g for g in bench.check_goals({"anchor_cases": [a]})}
    assert goals["anchor_dense_packets"]["passed"] is None     # 'not measured in this mode'
    assert goals["anchor_dense_packets"]["note"] == "not measured in this mode"


@pytest.mark.slow
def test_opengl_beside_every_table_row(tiny_results):
    """Issue 28: the OpenGL back end on every Tables 1-3 row, between the halves of the
    OpenCL T-Buffer's frames; the rows with shadows say the back end lacks them; without
    moderngl or EGL each row says why."""
    oc = tiny_results["opengl_cases"]
    assert [(o["table"], o["shadows"]) for o in oc] == [
        (t, s) for t, _, _ in TABLES for s in (False, True)]
    for o in oc:
        g = o["opengl"]
        assert g["renderer"] == "opengl" and g["scene"] == o["tbuffer"]["scene"]
        if o["shadows"]:
            assert g["status"] == "unsupported" and "shadows" in g["note"]
        elif g["status"] == "ok":
            assert g["seconds"]["total"] > 0 and g["device"]
            assert o["opengl_over_opencl"] == pytest.approx(
                g["seconds"]["total"] / o["tbuffer"]["seconds"]["total"])
        else:
            assert g["status"] == "unavailable" and g["note"] and o["opengl_over_opencl"] is None
    md = bench.to_markdown(tiny_results)
    assert "## OpenGL back end beside the OpenCL T-Buffer (issue 28)" in md
    assert "OpenGL / OpenCL" in md and "unsupported: the opengl backend does not support shadows" in md


def test_opengl_unavailable_says_why(monkeypatch):
    """With EGL hidden (the context cannot be made), the OpenGL column says
    'unavailable: <why>' and no ratio, as the anchors do."""
    from tbuffer.errors import DeviceError
    from tbuffer.opengl import renderer as gl_renderer
    from tbuffer.tools.bench import measure
    from tbuffer.tools.bench.tables import opengl_tables

    def no_egl():
        raise DeviceError("the opengl backend could not create an EGL context (no EGL here)")
    monkeypatch.setattr(gl_renderer, "create_context", no_egl)
    monkeypatch.setenv("LP_NUM_THREADS", "2")
    b = measure._Bench(BenchConfig.tiny(raytrace=False), progress=False)
    try:
        scene = bench.table_scene("teapot", 0.9, 16, False)
        tb = b.run_tbuffer(scene, step=False, table=2)
        g = b.run_opengl(scene, table=2)
    finally:
        b.close()
    assert (g["status"], g["note"]) == (
        "unavailable", "the opengl backend could not create an EGL context (no EGL here)")
    record = measure.opengl_record(2, tb, g)
    assert record["opengl_over_opencl"] is None and record["tbuffer_seconds"] > 0
    row = opengl_tables({"opengl_cases": [record]})[0].rows[0]
    assert "unavailable: the opengl backend could not create an EGL context (no EGL here)" in row
    assert "n/a" in row


def test_anchors_flags_contradict():
    from conftest import run_main
    assert run_main("bench", "--anchors", "--no-anchors") != 0
