"""tbuffer diff: metrics on constructed images (exact expected values), files, CLI exit codes."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from tbuffer.tools.diff import abs_difference, compare, error_map, to_json, write_heatmap, write_strip
from tbuffer.errors import TBufferError
from tbuffer.image import BACKGROUND_ID, Image, read_exr, write_exr

from conftest import run_main

H, W = 64, 64
N_COVERED = 32 * 40          # the block of rows 16:48, columns 12:52 below


def make_image(seed: int = 0, h: int = H, w: int = W) -> Image:
    """A covered block (rows 16:48, cols 12:52) of distinct IDs in two objects, on background."""
    rng = np.random.default_rng(seed)
    prim = np.full((h, w), BACKGROUND_ID, np.uint32)
    obj = np.full((h, w), BACKGROUND_ID, np.uint32)
    block = (slice(16, 48), slice(12, 52))
    prim[block] = np.arange(N_COVERED, dtype=np.uint32).reshape(32, 40)
    obj[block] = 0
    obj[16:48, 32:52] = 1
    t = np.full((h, w), -np.inf, np.float32)
    z = np.full((h, w), np.inf, np.float32)
    t[block] = rng.uniform(5, 6, (32, 40)).astype(np.float32)
    z[block] = 10.0 - t[block]
    rgb = np.zeros((h, w, 3), np.float32)
    rgb[block] = rng.uniform(0.05, 0.9, (32, 40, 3)).astype(np.float32)
    return Image(rgb=rgb, t=t, z=z, prim_id=prim, obj_id=obj)


def copy_image(img: Image) -> Image:
    return Image(rgb=img.rgb.copy(), t=img.t.copy(), z=img.z.copy(),
                 prim_id=img.prim_id.copy(), obj_id=img.obj_id.copy())


def save(img: Image, path, drop=()):
    ch = {k: v for k, v in img.channels().items() if k not in drop}
    write_exr(path, ch)
    return path


# ----------------------------------------------------------------------------- metrics

def test_identical_images_agree_exactly():
    a = make_image()
    r = compare(a, copy_image(a))
    assert r["prim_agreement"] == 1.0 and r["obj_agreement"] == 1.0
    assert r["prim_mismatch"] == 0.0 and r["prim_mismatch_pixels"] == 0
    assert r["covered_pixels"] == N_COVERED == r["agreeing_pixels"]
    assert r["t_max_abs"] == 0.0 and r["t_p99_abs"] == 0.0 and r["z_max_abs"] == 0.0
    assert r["psnr"] == math.inf
    assert r["ssim"] == 1.0 and r["flip_mean"] == 0.0
    assert r["size_a"] == [W, H] == r["size_b"]


@pytest.mark.parametrize("k", [1, 7, 64, 200])
def test_changed_ids_give_exact_agreement(k):
    a = make_image()
    b = copy_image(a)
    rows, cols = np.nonzero(a.covered)
    b.prim_id[rows[:k], cols[:k]] += np.uint32(100_000)      # k covered pixels, new IDs
    r = compare(a, b)
    assert r["prim_agreement"] == (N_COVERED - k) / N_COVERED
    assert r["prim_mismatch"] == k / N_COVERED
    assert r["prim_mismatch_pixels"] == k and r["agreeing_pixels"] == N_COVERED - k
    assert r["obj_agreement"] == 1.0


def test_coverage_counts_pixels_covered_in_either_image():
    a = make_image()
    b = copy_image(a)
    b.prim_id[16:18, 12:22] = BACKGROUND_ID           # 20 pixels B does not see
    b.obj_id[16:18, 12:22] = BACKGROUND_ID
    b.prim_id[0:3, 0:5] = 7                           # 15 pixels only B sees
    b.obj_id[0:3, 0:5] = 0
    r = compare(a, b)
    n = N_COVERED + 15
    assert r["covered_pixels"] == n
    assert r["covered_a"] == N_COVERED and r["covered_b"] == N_COVERED - 20 + 15
    assert r["prim_agreement"] == (n - 35) / n
    assert r["obj_agreement"] == (n - 35) / n


def test_object_agreement_separate_from_primitives():
    a = make_image()
    b = copy_image(a)
    b.obj_id[20:22, 12:17] = 5                        # 10 pixels: object differs, ID equal
    r = compare(a, b)
    assert r["prim_agreement"] == 1.0
    assert r["obj_agreement"] == (N_COVERED - 10) / N_COVERED
    assert r["obj_mismatch_pixels"] == 10


def test_both_empty_is_vacuous_agreement():
    a = make_image()
    for img in (a,):
        img.prim_id[:] = BACKGROUND_ID
        img.obj_id[:] = BACKGROUND_ID
    r = compare(a, copy_image(a))
    assert r["covered_pixels"] == 0
    assert r["prim_agreement"] == 1.0 and r["obj_agreement"] == 1.0
    assert r["t_max_abs"] is None and r["t_p99_abs"] is None


def test_dt_statistics_on_agreeing_pixels_only():
    a = make_image()
    b = copy_image(a)
    a.t[:] = -np.inf
    b.t[:] = -np.inf
    rows, cols = np.nonzero(a.covered)
    rows, cols = rows[:100], cols[:100]
    a.t[rows, cols] = 0.0
    step = 2.0 ** -12                                  # exact in float32
    b.t[rows, cols] = np.arange(100) * step
    a.t[a.covered & (a.t == -np.inf)] = 1.0            # the other covered pixels: dT = 0
    b.t[b.covered & (b.t == -np.inf)] = 1.0
    # A mismatching pixel with a huge dT must not count.
    b.prim_id[40, 40] += np.uint32(100_000)
    b.t[40, 40] = 1000.0
    r = compare(a, b)
    d = np.zeros(N_COVERED - 1)
    d[:100] = np.arange(100) * step
    assert r["t_max_abs"] == 99 * step
    assert r["t_p99_abs"] == pytest.approx(float(np.percentile(d, 99)), rel=1e-12)
    assert r["t_mean_abs"] == pytest.approx(d.mean(), rel=1e-12)
    assert r["agreeing_pixels"] == N_COVERED - 1


def test_dt_percentile_of_a_known_ramp():
    a = make_image()
    b = copy_image(a)
    rows, cols = np.nonzero(a.covered)
    a.t[a.covered] = 0.0
    b.t[a.covered] = 0.0
    b.t[rows[:101], cols[:101]] = np.arange(101) * 2.0 ** -8     # 0 .. 100 steps
    covered = a.covered
    a.prim_id[covered] = BACKGROUND_ID
    a.obj_id[covered] = BACKGROUND_ID
    a.prim_id[rows[:101], cols[:101]] = b.prim_id[rows[:101], cols[:101]]
    a.obj_id[rows[:101], cols[:101]] = b.obj_id[rows[:101], cols[:101]]
    b.prim_id[:] = a.prim_id
    b.obj_id[:] = a.obj_id
    r = compare(a, b)
    assert r["agreeing_pixels"] == 101
    assert r["t_max_abs"] == 100 * 2.0 ** -8
    assert r["t_p99_abs"] == 99 * 2.0 ** -8                    # percentile 99 of 0..100


def test_abs_difference_handles_infinities():
    d = abs_difference([np.inf, -np.inf, 1.0, np.inf, np.nan], [np.inf, -np.inf, np.inf, -np.inf, 1.0])
    assert d.tolist() == [0.0, 0.0, np.inf, np.inf, np.inf]


def test_non_finite_time_on_agreeing_pixel_is_infinite_difference():
    a = make_image()
    b = copy_image(a)
    b.t[20, 20] = -np.inf
    assert compare(a, b)["t_max_abs"] == math.inf


def test_colour_difference_lowers_psnr_ssim_flip():
    a = make_image()
    b = copy_image(a)
    b.rgb[20:30, 20:30] = 0.0
    r = compare(a, b)
    assert r["prim_agreement"] == 1.0
    assert 0 < r["psnr"] < 60 and r["ssim"] < 1.0 and r["flip_mean"] > 0.0
    assert r["rgb_max_abs"] > 0.0


def test_size_mismatch_is_an_error():
    with pytest.raises(TBufferError, match="differ in size"):
        compare(make_image(), make_image(h=80))


def test_json_is_strict():
    a = make_image()
    text = to_json(compare(a, copy_image(a)))
    def no_constants(name):
        raise AssertionError(f"non-standard JSON constant {name}")
    r = json.loads(text, parse_constant=no_constants)
    assert r["psnr"] == "inf"
    for key in ("prim_agreement", "obj_agreement", "t_max_abs", "t_p99_abs", "z_max_abs",
                "z_p99_abs", "psnr", "ssim", "flip_mean", "size_a", "size_b"):
        assert key in r


@pytest.mark.parametrize("metric", ["flip", "id", "obj", "dt", "dz", "rgb"])
def test_error_maps(metric):
    a = make_image()
    b = copy_image(a)
    b.prim_id[20:22, 20:30] += np.uint32(100_000)
    b.t[30, 30] += 0.01
    v, style = error_map(a, b, metric)
    assert v.shape == (H, W) and "label" in style
    if metric == "id":
        assert (v == 2).sum() == 20 and (v == 0).sum() == H * W - N_COVERED


def test_heatmap_and_strip_written(tmp_path):
    from PIL import Image as PILImage
    a = make_image()
    b = copy_image(a)
    b.rgb[20:30, 20:30] = 0.0
    write_heatmap(tmp_path / "h.png", a, b, "flip")
    write_strip(tmp_path / "s.png", a, b, "dt")
    for name in ("h.png", "s.png"):
        with PILImage.open(tmp_path / name) as im:
            assert im.format == "PNG" and im.width > 100
    assert sorted(p.name for p in tmp_path.iterdir()) == ["h.png", "s.png"]


# ----------------------------------------------------------------------------- command line

@pytest.fixture
def exr_pair(tmp_path):
    a = make_image()
    b = copy_image(a)
    rows, cols = np.nonzero(a.covered)
    b.prim_id[rows[:64], cols[:64]] += np.uint32(100_000)       # 64 / 1280 = 5% differ
    return save(a, tmp_path / "a.exr"), save(b, tmp_path / "b.exr")


def test_cli_identical_exit_0_and_outputs(tmp_path, exr_pair, capsys):
    a, _ = exr_pair
    rc = run_main("diff", a, a, "--json", tmp_path / "r.json", "--heatmap", tmp_path / "h.png",
                 "--strip", tmp_path / "s.png", "--metric", "id")
    out = capsys.readouterr().out
    assert rc == 0
    assert "prim agreement" in out and "100%" in out and "PASS" in out
    r = json.loads((tmp_path / "r.json").read_text())
    assert r["prim_agreement"] == 1.0 and r["psnr"] == "inf" and r["passed"] is True
    assert r["size_a"] == [W, H]
    assert (tmp_path / "h.png").stat().st_size > 0 and (tmp_path / "s.png").stat().st_size > 0


def test_cli_mismatch_threshold(tmp_path, exr_pair, capsys):
    a, b = exr_pair
    assert run_main("diff", a, b, "--json", tmp_path / "r.json") == 1        # 5% > 1% default
    assert "FAIL" in capsys.readouterr().out
    r = json.loads((tmp_path / "r.json").read_text())                      # report still written
    assert r["prim_mismatch"] == 64 / N_COVERED and r["passed"] is False
    assert run_main("diff", a, b, "--max-mismatch", "0.05") == 0             # 5% is not > 5%
    assert run_main("diff", a, b, "--max-mismatch", "0.049") == 1
    assert run_main("diff", a, b, "--max-mismatch", "1") == 0


def _no_outputs(tmp_path, inputs):
    left = sorted(p.name for p in tmp_path.iterdir() if p.name not in inputs)
    assert left == [], f"files left behind: {left}"


def _bad_case(tmp_path, exr_pair, capsys, a, b, message, extra=()):
    outs = ["--json", tmp_path / "r.json", "--heatmap", tmp_path / "h.png",
            "--strip", tmp_path / "s.png"]
    rc = run_main("diff", a, b, *outs, *extra)
    err = capsys.readouterr().err
    assert rc == 2
    lines = [l for l in err.splitlines() if l.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0], err
    _no_outputs(tmp_path, {"a.exr", "b.exr", "bad.exr", "small.exr", "text.exr", "empty.exr",
                           "nochan.exr"})


def test_cli_not_an_exr(tmp_path, exr_pair, capsys):
    (tmp_path / "text.exr").write_text("hello\n")
    _bad_case(tmp_path, exr_pair, capsys, exr_pair[0], tmp_path / "text.exr", "not an OpenEXR file")


def test_cli_empty_file(tmp_path, exr_pair, capsys):
    (tmp_path / "empty.exr").write_bytes(b"")
    _bad_case(tmp_path, exr_pair, capsys, tmp_path / "empty.exr", exr_pair[1], "empty file")


@pytest.mark.parametrize("cut", [40, 0.5, -20])
def test_cli_truncated_exr(tmp_path, exr_pair, capsys, cut):
    data = exr_pair[1].read_bytes()
    n = cut if isinstance(cut, int) and cut > 0 else (int(len(data) * cut) if cut < 1 and cut > 0
                                                      else len(data) + cut)
    (tmp_path / "bad.exr").write_bytes(data[:n])
    _bad_case(tmp_path, exr_pair, capsys, exr_pair[0], tmp_path / "bad.exr", "truncated or corrupt")


def test_cli_corrupt_exr(tmp_path, exr_pair, capsys):
    data = bytearray(exr_pair[1].read_bytes())
    mid = len(data) // 2
    data[mid:mid + 64] = b"\xff" * 64
    (tmp_path / "bad.exr").write_bytes(bytes(data))
    _bad_case(tmp_path, exr_pair, capsys, exr_pair[0], tmp_path / "bad.exr", "truncated or corrupt")


def test_cli_missing_file(tmp_path, exr_pair, capsys):
    _bad_case(tmp_path, exr_pair, capsys, exr_pair[0], tmp_path / "nope.exr", "no such file")


def test_cli_size_mismatch(tmp_path, exr_pair, capsys):
    save(make_image(h=80), tmp_path / "small.exr")
    _bad_case(tmp_path, exr_pair, capsys, exr_pair[0], tmp_path / "small.exr", "differ in size")


@pytest.mark.parametrize("channel", ["ID", "T"])
def test_cli_missing_channel(tmp_path, exr_pair, capsys, channel):
    save(make_image(), tmp_path / "nochan.exr", drop=(channel,))
    _bad_case(tmp_path, exr_pair, capsys, exr_pair[0], tmp_path / "nochan.exr",
              f"missing channel(s) {channel}")


def test_cli_missing_rgb(tmp_path, exr_pair, capsys):
    save(make_image(), tmp_path / "nochan.exr", drop=("G",))
    _bad_case(tmp_path, exr_pair, capsys, tmp_path / "nochan.exr", exr_pair[0], "missing channel(s) G")


def test_cli_output_folder_missing_writes_nothing(tmp_path, exr_pair, capsys):
    a, b = exr_pair
    rc = run_main("diff", a, b, "--json", tmp_path / "r.json", "--heatmap", tmp_path / "no" / "h.png")
    assert rc == 2 and "does not exist" in capsys.readouterr().err
    _no_outputs(tmp_path, {"a.exr", "b.exr"})


def test_cli_refuses_to_overwrite_input(tmp_path, exr_pair, capsys):
    a, b = exr_pair
    assert run_main("diff", a, b, "--json", b) == 2
    assert read_exr(b).width == W


def test_cli_optional_channels_missing(tmp_path, exr_pair, capsys):
    a = make_image()
    save(a, tmp_path / "nochan.exr", drop=("OBJ", "Z"))
    rc = run_main("diff", exr_pair[0], tmp_path / "nochan.exr", "--json", tmp_path / "r.json")
    assert rc == 0
    r = json.loads((tmp_path / "r.json").read_text())
    assert r["obj_agreement"] is None and r["z_max_abs"] is None and r["prim_agreement"] == 1.0
    assert "OBJ" in capsys.readouterr().err


def test_read_exr_folder(tmp_path):
    with pytest.raises(TBufferError, match="is a folder"):
        read_exr(tmp_path)
