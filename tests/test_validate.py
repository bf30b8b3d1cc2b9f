"""The cross-check suite (tbuffer.tools.validate) as tests.

Every case is rendered at 64x64 (TBUFFER_FULL=1: the scenes' own 512x512) and checked:
- T-Buffer against the reference ray tracer;
- T-Buffer against a second T-Buffer renderer (a fresh OpenCL context): bit-identical;
- sphere cases against the closed-form spheres.
A failing case writes what it rendered (EXRs, previews, heat maps, metrics.json) to
tests/_failures/<test name>/.
"""
from __future__ import annotations

import json
import os
import sys

import numpy as np
import pytest

from tbuffer.image import BACKGROUND_ID, Image
from tbuffer.tools import reference
from tbuffer.tools import validate as V

import conftest
from conftest import failure_dir, run_main

FULL = os.environ.get("TBUFFER_FULL", "") not in ("", "0")
SIZE = None if FULL else 64
CASE_NAMES = [c.name for c in V.CASES]

# Known T-Buffer defect, found by this suite: objects approaching at 0.99c get emission times
# off by up to ~4e-3 (bars, 128x128) and ~2.6e-2 (one silhouette pixel of the sphere,
# 512x512) from the exact float64 plane of the very triangle the T-Buffer reports, while the
# ray tracer stays within 3e-4. Plausibly float32 cancellation in the hit distance: the
# object-frame ray D' has |D'| = 1/Doppler ~ 0.07, so s = n.(v0 - x'_from) / n.D' divides by
# a small difference. Not strict: at 64x64 only bars_0.99c_approach exceeds 1e-3.
@pytest.fixture(scope="module")
def tbuffer_pair():
    """Two T-Buffer renderers with their own OpenCL contexts."""
    return V.make_renderer("tbuffer"), V.make_renderer("tbuffer")


@pytest.fixture(scope="module")
def raytracer():
    return V.make_renderer("raytrace")


def _check(result: V.CaseResult, request):
    """Assert the case passed; on failure save what was rendered and say where."""
    if result.passed:
        return
    folder = failure_dir(request.node.name)
    V.save_case(result, folder, exr=True)
    pytest.fail(f"{result.case.name} ({result.case.description}):\n  "
                + "\n  ".join(result.failures) + f"\nrendered images and maps: {folder}")


def _case(name):
    return next(c for c in V.CASES if c.name == name)


# ----------------------------------------------------------------------------- the suite

@pytest.mark.parametrize("name", CASE_NAMES)
def test_tbuffer_vs_raytrace(name, tbuffer_pair, raytracer, request):
    _check(V.run_case(_case(name), [tbuffer_pair[0], raytracer], SIZE), request)


@pytest.mark.parametrize("name", CASE_NAMES)
def test_tbuffer_repeatable_and_analytic(name, tbuffer_pair, request):
    result = V.run_case(_case(name), list(tbuffer_pair), SIZE)
    m = result.metrics                      # two contexts, one device: bit-identical
    assert m["prim_agreement"] == 1.0 and m["obj_agreement"] == 1.0
    assert m["t_max_abs"] == 0.0 and m["z_max_abs"] == 0.0 and m["psnr"] == float("inf")
    assert m["covered_a"] > 0
    against = [ref.against for ref in result.references]
    assert against.count("exact planes") == 1
    assert against.count("closed-form spheres") == int(_case(name).analytic)
    _check(result, request)                 # and the closed-form checks


# ----------------------------------------------------------------------------- closed forms

def test_seen_at_rest_time_puts_the_centre_at_its_rest_position():
    for beta in ((0, 0, 0), (0.9, 0, 0), (0, 0, 0.99), (0.3, -0.2, 0.5)):
        scene = V.sphere_scene(beta, center=(0.5, 1.6, -8.0))
        t_from = scene.camera.time
        center = np.array([0.5, 1.6, -8.0])
        distance = np.linalg.norm(center - scene.camera.position)
        t_emit = t_from - distance / scene.c
        # The centre's worldline in S at t_emit: find its object time, then its S position.
        x0, t0 = reference.unboost(center, 0.0, beta)
        velocity = np.asarray(beta, float)
        x_emit = x0 + velocity * (t_emit - t0)
        np.testing.assert_allclose(x_emit, center, atol=1e-9)


def test_analytic_sphere_at_rest_is_the_classical_disc():
    scene = V.sphere_scene((0, 0, 0), center=(0.0, 0.0, -8.0)).with_overrides(width=96, height=96)
    ref = V.analytic_spheres(scene)
    cam = scene.camera
    d = reference.camera_rays(cam)
    angle = np.arccos(np.clip(-d[..., 2], -1, 1))
    inside = angle < np.arcsin(1.0 / 8.0)
    assert ((ref.obj_id == 0) == inside).mean() > 0.998
    assert ref.obj_id[48, 48] == 0 and ref.obj_id[0, 0] == BACKGROUND_ID
    # Centre pixel: s = 8 - 1 (nearly: the pixel centre is half a pixel off axis).
    assert abs(ref.z[48, 48] - 7.0) < 1e-3
    assert abs(ref.t[48, 48] - (cam.time - ref.z[48, 48])) < 1e-6
    assert np.all(ref.extra["S_FAR"][ref.obj_id == 0] >= ref.z[ref.obj_id == 0])


def test_inscribed_radius_of_icosphere():
    r = V.inscribed_radius({"center": np.zeros(3), "radius": 1.0, "subdivisions": 5})
    assert 0.9997 < r < 1.0


def test_bracket_check_catches_wrong_times(tbuffer_pair):
    scene = _case("sphere_0.9c").scene(64)
    img = tbuffer_pair[0].render(scene)
    ref = V.analytic_spheres(scene)
    ok = V.bracket_check(img, ref, scene)
    assert ok["bracket_pixels"] > 100 and ok["bracket_violations"] == 0
    later = Image(rgb=img.rgb, t=img.t + np.float32(0.01), z=img.z, prim_id=img.prim_id,
                  obj_id=img.obj_id)
    assert V.bracket_check(later, ref, scene)["bracket_violation_fraction"] == 1.0
    earlier = Image(rgb=img.rgb, t=img.t - np.float32(0.5), z=img.z, prim_id=img.prim_id,
                    obj_id=img.obj_id)
    assert V.bracket_check(earlier, ref, scene)["bracket_violation_fraction"] == 1.0


# ----------------------------------------------------------------------------- the machinery

class Perturbed:
    """A renderer that gives 5% of the covered pixels wrong IDs and objects."""
    def __init__(self, inner):
        self.inner = inner

    def render(self, scene):
        img = self.inner.render(scene)
        rows, cols = np.nonzero(img.covered)
        k = max(1, len(rows) // 20)
        img.prim_id[rows[:k], cols[:k]] += np.uint32(1)
        img.obj_id[rows[:k], cols[:k]] = np.uint32(7)
        return img


def test_checks():
    assert V.Check("x", ">=", 0.99, 0.99).ok and not V.Check("x", ">=", 0.99, 0.98).ok
    assert V.Check("t", "<=", 1e-3, 1e-3).ok and not V.Check("t", "<=", 1e-3, float("inf")).ok
    assert not V.Check("t", "<=", 1e-3, None).ok


def test_suite_reports_a_failing_case(tbuffer_pair, tmp_path):
    renderers = [tbuffer_pair[0], V.NamedRenderer("perturbed", Perturbed(tbuffer_pair[1]))]
    results = V.run_suite(tmp_path, 64, renderers, [_case("bars_0.9c"), _case("spheres")])
    assert [r.passed for r in results] == [False, False]
    assert any("prim_agreement" in f for f in results[0].failures)
    assert any("perturbed vs closed-form spheres" in f for f in results[1].failures)
    md = (tmp_path / "report.md").read_text()
    assert "2 of 2 cases FAIL" in md and "bars_0.9c/strip.png" in md
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["passed"] is False and len(report["cases"]) == 2
    assert (tmp_path / "bars_0.9c" / "a.exr").exists()            # failed: EXRs kept
    assert "<html" in (tmp_path / "report.html").read_text()


@pytest.mark.slow
def test_cli_validate_passes_and_writes_report(tmp_path, capsys):
    out = tmp_path / "v"
    rc = run_main("validate", "--renderers", "tbuffer,tbuffer", "--cases", "bars_rest,sphere_0.9c",
                 "--size", "48", "--out", out)
    text = capsys.readouterr().out
    assert rc == 0, text
    assert "2 of 2 cases pass" in text
    for name in ("report.md", "report.html", "report.json", "bars_rest/strip.png",
                 "bars_rest/id.png", "bars_rest/dt.png", "sphere_0.9c/analytic_obj.png",
                 "sphere_0.9c/metrics.json"):
        assert (out / name).is_file(), name
    assert not (out / "bars_rest" / "a.exr").exists()              # passed: no EXRs by default
    assert not list(out.rglob("*.part*"))


@pytest.mark.slow
def test_cli_validate_fails_on_threshold(tmp_path, capsys, monkeypatch):
    real = V.make_renderer

    def fake(spec):
        if spec == "perturbed":
            return V.NamedRenderer("perturbed", Perturbed(real("tbuffer")))
        return real(spec)
    monkeypatch.setattr(V, "make_renderer", fake)
    rc = run_main("validate", "--renderers", "tbuffer,perturbed", "--cases", "bars_rest",
                 "--size", "48", "--out", tmp_path)
    assert rc == 1
    assert "FAIL" in capsys.readouterr().out


@pytest.mark.parametrize("args, message", [
    (["--renderers", "tbuffer"], "two renderers"),
    (["--renderers", "tbuffer,blender"], "unknown renderer"),
    (["--cases", "nope*"], "no case matches"),
])
def test_cli_validate_bad_options(tmp_path, capsys, args, message):
    assert run_main("validate", "--out", tmp_path / "v", *args) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "v").exists()


def test_cli_validate_out_is_a_file(tmp_path, capsys):
    (tmp_path / "f").write_text("x")
    assert run_main("validate", "--renderers", "tbuffer,tbuffer", "--cases", "bars_rest",
                   "--out", tmp_path / "f") == 2


def test_cli_validate_without_ray_tracer(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "raytrace_ref", None)   # `import raytrace_ref` fails
    assert run_main("validate", "--cases", "bars_rest", "--out", tmp_path / "v") == 2
    assert "tbuffer,tbuffer" in capsys.readouterr().err


def test_cli_validate_list(capsys):
    assert run_main("validate", "--list") == 0
    out = capsys.readouterr().out
    assert all(name in out for name in CASE_NAMES)


def test_failing_case_saves_what_it_rendered(tbuffer_pair, tmp_path, monkeypatch, request):
    monkeypatch.setattr(conftest, "FAILURES", tmp_path)
    renderers = [tbuffer_pair[0], V.NamedRenderer("perturbed", Perturbed(tbuffer_pair[1]))]
    result = V.run_case(_case("bars_rest"), renderers, 48)
    with pytest.raises(pytest.fail.Exception, match="prim_agreement"):
        _check(result, request)
    (folder,) = tmp_path.iterdir()
    for name in ("a.exr", "b.exr", "a.png", "b.png", "strip.png", "id.png", "metrics.json"):
        assert (folder / name).is_file(), name
