"""Compare two rendered images: `tbuffer diff A.exr B.exr` and the `compare()` API.

The metrics (all in the dict `compare()` returns, and in the JSON report):

- coverage: a pixel is *covered* when either image sees something there (ID or OBJ not
  background 2^32-1). `prim_agreement` / `obj_agreement` are the fractions of covered pixels
  whose ID / OBJ are equal in both images (1.0 exactly when the images agree, and also when
  neither covers anything). `prim_mismatch` = mismatching / covered, the number the
  `--max-mismatch` threshold tests.
- geometry: on *agreeing* pixels (covered, same ID) the absolute differences |dT| of the
  emission time and |dZ| of the distance: max, 99th percentile (numpy's linear
  interpolation), mean. None when no pixel agrees. Equal values, infinities included, differ
  by 0; a finite value against a non-finite one differs by +inf.
- colour: PSNR, SSIM and FLIP on the sRGB previews (exposure 0, clipped to [0, 1], sRGB
  transfer curve, kept as float: the PNG preview before 8-bit rounding, except that +inf
  counts as white here). PSNR has peak 1
  (inf for equal images); SSIM is scikit-image's (7x7 window, channel_axis=-1); FLIP is
  NVIDIA's LDR-FLIP (flip-evaluator, 67 pixels per degree, A as the reference), mean over
  the image. LDR-FLIP on the preview was chosen over HDR-FLIP on the linear data so the
  numbers describe the image people look at and do not depend on FLIP's exposure search.

JSON is strict: non-finite floats are written as the strings "inf", "-inf", "nan".
"""
from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import click
import numpy as np

from ..errors import TBufferError
from ..image import BACKGROUND_ID, Image, atomic_output, preview_rgb8, read_exr, srgb_encode

REQUIRED_CHANNELS = ("ID", "T")         # diff refuses files without these
# OBJ and Z are optional: without them their metrics are None.
COLOUR_SPACE = "sRGB preview (exposure 0, clipped to [0,1]); FLIP: LDR-FLIP, 67 ppd, A as reference"
METRICS = ("flip", "id", "obj", "dt", "dz", "rgb")
METRIC_HELP = {
    "flip": "per-pixel LDR-FLIP error of the sRGB previews",
    "id": "primitive (ID) agreement",
    "obj": "object (OBJ) agreement",
    "dt": "|dT| on pixels whose ID agree (log scale)",
    "dz": "|dZ| on pixels whose ID agree (log scale)",
    "rgb": "max |dR|,|dG|,|dB| of the linear colours",
}


# ----------------------------------------------------------------------------- loading

def load_for_diff(path, label: str = "") -> Image:
    """read_exr, plus the checks diff needs: the ID and T channels must be in the file."""
    img = read_exr(path)
    have = set(img.info.get("channels", []))
    missing = [c for c in REQUIRED_CHANNELS if c not in have]
    if missing:
        raise TBufferError(f"{path}: missing channel(s) {', '.join(missing)}; diff needs "
                           f"{', '.join(REQUIRED_CHANNELS)} (files from `tbuffer render` or "
                           "`tbuffer raytrace` have them)")
    return img


def _has(img: Image, channel: str) -> bool:
    """Whether `img` really carries `channel` (images read from files may lack OBJ or Z)."""
    channels = img.info.get("channels") if isinstance(img.info, dict) else None
    return channels is None or channel in channels


def check_same_size(a: Image, b: Image, name_a: str = "A", name_b: str = "B") -> None:
    if a.rgb.shape != b.rgb.shape:
        raise TBufferError(f"images differ in size: {name_a} is {a.width}x{a.height}, "
                           f"{name_b} is {b.width}x{b.height}")
    for what in ("t", "z", "prim_id", "obj_id"):
        for img, name in ((a, name_a), (b, name_b)):
            if getattr(img, what).shape != img.rgb.shape[:2]:
                raise TBufferError(f"{name}: channel {what} is {getattr(img, what).shape}, "
                                   f"RGB is {img.rgb.shape[:2]}")


# ----------------------------------------------------------------------------- metrics

def abs_difference(x, y) -> np.ndarray:
    """|x - y| in float64; equal values (infinities too) give 0, finite vs non-finite +inf."""
    x = np.asarray(x, np.float64)
    y = np.asarray(y, np.float64)
    with np.errstate(invalid="ignore", over="ignore"):
        d = np.abs(x - y)
    d[x == y] = 0.0
    d[np.isnan(d)] = np.inf
    return d


def _stats(d: np.ndarray) -> dict:
    if d.size == 0:
        return {"max_abs": None, "p99_abs": None, "mean_abs": None}
    return {"max_abs": float(d.max()), "p99_abs": float(np.percentile(d, 99)),
            "mean_abs": float(d.mean())}


def srgb_preview(rgb: np.ndarray) -> np.ndarray:
    """Linear RGB (H, W, 3) -> float32 sRGB in [0, 1] (exposure 0, clipped, NaN -> 0)."""
    rgb = np.nan_to_num(np.asarray(rgb, np.float64), nan=0.0, posinf=1.0, neginf=0.0)
    return srgb_encode(rgb).astype(np.float32)


def psnr(x: np.ndarray, y: np.ndarray) -> float:
    """PSNR in dB of arrays in [0, 1] (peak 1); inf when they are equal."""
    mse = float(np.mean((np.asarray(x, np.float64) - np.asarray(y, np.float64)) ** 2))
    return math.inf if mse == 0.0 else 10.0 * math.log10(1.0 / mse)


def ssim(x: np.ndarray, y: np.ndarray) -> float | None:
    """scikit-image SSIM of (H, W, 3) arrays in [0, 1]; None for images under 3x3 pixels."""
    if np.array_equal(x, y):
        return 1.0
    side = min(x.shape[0], x.shape[1])
    if side < 3:
        return None
    from skimage.metrics import structural_similarity
    win = min(7, side if side % 2 else side - 1)
    return float(structural_similarity(x, y, channel_axis=-1, data_range=1.0, win_size=win))


def flip_map(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Per-pixel LDR-FLIP error (H, W) float32 in [0, 1] of sRGB arrays, x the reference."""
    if np.array_equal(x, y):
        return np.zeros(x.shape[:2], np.float32)
    import flip_evaluator
    err, _, _ = flip_evaluator.evaluate(np.ascontiguousarray(x, np.float32),
                                        np.ascontiguousarray(y, np.float32), "LDR",
                                        inputsRGB=True, applyMagma=False, computeMeanError=False)
    return np.asarray(err, np.float32).reshape(x.shape[:2])


def compare(a: Image, b: Image, colour: bool = True) -> dict:
    """All metrics of B against A (A is FLIP's reference). See the module docstring.

    Returns a flat dict of plain Python numbers (JSON-ready except for inf/nan; see
    `to_json`). Raises TBufferError when the images differ in size. colour=False skips
    PSNR/SSIM/FLIP (their keys are then None), e.g. for images without meaningful RGB.
    """
    check_same_size(a, b)
    H, W = a.height, a.width
    have_obj = _has(a, "OBJ") and _has(b, "OBJ")
    have_z = _has(a, "Z") and _has(b, "Z")
    cov_a = (a.prim_id != BACKGROUND_ID) | (a.obj_id != BACKGROUND_ID)
    cov_b = (b.prim_id != BACKGROUND_ID) | (b.obj_id != BACKGROUND_ID)
    covered = cov_a | cov_b
    n_cov = int(covered.sum())
    prim_same = a.prim_id == b.prim_id
    n_prim_diff = int((covered & ~prim_same).sum())
    agree = covered & prim_same
    n_agree = n_cov - n_prim_diff
    r: dict = {
        "width": W, "height": H,
        "size_a": [a.width, a.height], "size_b": [b.width, b.height],
        "pixels": H * W,
        "covered_a": int(cov_a.sum()), "covered_b": int(cov_b.sum()),
        "covered_pixels": n_cov,
        "prim_agreement": 1.0 if n_cov == 0 else n_agree / n_cov,
        "prim_mismatch": 0.0 if n_cov == 0 else n_prim_diff / n_cov,
        "prim_mismatch_pixels": n_prim_diff,
        "agreeing_pixels": n_agree,
    }
    if have_obj:
        n_obj_diff = int((covered & (a.obj_id != b.obj_id)).sum())
        r["obj_agreement"] = 1.0 if n_cov == 0 else (n_cov - n_obj_diff) / n_cov
        r["obj_mismatch_pixels"] = n_obj_diff
    else:
        r["obj_agreement"] = r["obj_mismatch_pixels"] = None
    for key, x, y, ok in (("t", a.t, b.t, True), ("z", a.z, b.z, have_z)):
        s = _stats(abs_difference(x[agree], y[agree])) if ok else _stats(np.zeros(0))
        for k, v in s.items():
            r[f"{key}_{k}"] = v
    if colour:
        pa, pb = srgb_preview(a.rgb), srgb_preview(b.rgb)
        r["psnr"] = psnr(pa, pb)
        r["ssim"] = ssim(pa, pb)
        r["flip_mean"] = float(flip_map(pa, pb).mean(dtype=np.float64))
        r["rgb_max_abs"] = float(abs_difference(a.rgb, b.rgb).max()) if a.rgb.size else 0.0
    else:
        r["psnr"] = r["ssim"] = r["flip_mean"] = r["rgb_max_abs"] = None
    r["colour_space"] = COLOUR_SPACE
    r["missing_channels"] = [c for c, ok in (("OBJ", have_obj), ("Z", have_z)) if not ok]
    return r


# ----------------------------------------------------------------------------- maps

def error_map(a: Image, b: Image, metric: str) -> tuple[np.ndarray, dict]:
    """Per-pixel map (H, W) float64 of `metric` (one of METRICS); NaN where it has no value
    (drawn grey). Returns (values, style) with style keys label, cmap, log, vmin, vmax,
    ticks (categorical maps)."""
    check_same_size(a, b)
    covered = ((a.prim_id != BACKGROUND_ID) | (a.obj_id != BACKGROUND_ID)
               | (b.prim_id != BACKGROUND_ID) | (b.obj_id != BACKGROUND_ID))
    if metric == "flip":
        v = flip_map(srgb_preview(a.rgb), srgb_preview(b.rgb)).astype(np.float64)
        return v, {"label": "LDR-FLIP error", "cmap": "magma", "vmin": 0.0, "vmax": 1.0}
    if metric in ("id", "obj"):
        ia, ib = (a.prim_id, b.prim_id) if metric == "id" else (a.obj_id, b.obj_id)
        v = np.where(covered, np.where(ia == ib, 1.0, 2.0), 0.0)
        name = "ID" if metric == "id" else "OBJ"
        return v, {"label": f"{name}: background / agree / differ", "cmap": "categorical",
                   "vmin": 0.0, "vmax": 2.0, "ticks": ["background", "agree", "differ"]}
    if metric in ("dt", "dz"):
        x, y = (a.t, b.t) if metric == "dt" else (a.z, b.z)
        agree = covered & (a.prim_id == b.prim_id)
        v = np.full(a.t.shape, np.nan)
        v[agree] = abs_difference(x[agree], y[agree])
        finite = v[np.isfinite(v) & (v > 0)]
        vmax = float(finite.max()) if finite.size else 1e-6
        vmin = max(min(float(finite.min()) if finite.size else 1e-9, vmax / 10), vmax * 1e-6)
        name = "T" if metric == "dt" else "Z"
        return v, {"label": f"|d{name}| on agreeing IDs (grey: IDs differ)", "cmap": "viridis",
                   "log": True, "vmin": vmin, "vmax": vmax, "covered": covered}
    if metric == "rgb":
        v = abs_difference(a.rgb, b.rgb).max(axis=-1)
        vmax = float(v[np.isfinite(v)].max()) if np.isfinite(v).any() else 0.0
        return v, {"label": "max |d(R,G,B)| (linear)", "cmap": "inferno", "vmin": 0.0,
                   "vmax": vmax if vmax > 0 else 1.0}
    raise TBufferError(f"unknown metric {metric!r} (one of {', '.join(METRICS)})")


def _draw_map(fig, ax, values, style, title=None):
    from matplotlib import colormaps, colors
    if style["cmap"] == "categorical":
        cmap = colors.ListedColormap(["#000000", "#3b9c48", "#e8222a"])
        im = ax.imshow(values, cmap=cmap, vmin=-0.5, vmax=2.5, interpolation="nearest")
        bar = fig.colorbar(im, ax=ax, ticks=[0, 1, 2], fraction=0.046, pad=0.04)
        bar.ax.set_yticklabels(style["ticks"])
    else:
        if "covered" in style:
            # Black background, grey where the map has no value; the map drawn over both.
            ax.imshow(np.where(style["covered"], 0.55, 0.0), cmap="gray", vmin=0.0, vmax=1.0,
                      interpolation="nearest")
            cmap = colormaps[style["cmap"]].with_extremes(bad=(0, 0, 0, 0))
        else:
            cmap = colormaps[style["cmap"]].with_extremes(bad="0.55")
        if style.get("log"):
            shown = np.where(values > 0, values, np.where(np.isnan(values), np.nan, style["vmin"]))
            shown = np.where(np.isinf(shown), style["vmax"], shown)
            norm = colors.LogNorm(vmin=style["vmin"], vmax=style["vmax"], clip=True)
        else:
            shown = np.where(np.isinf(values), style["vmax"], values)
            norm = colors.Normalize(vmin=style["vmin"], vmax=style["vmax"], clip=True)
        im = ax.imshow(np.ma.masked_invalid(shown), cmap=cmap, norm=norm,
                       interpolation="nearest")
        fig.colorbar(im, ax=ax, fraction=0.046, pad=0.04)
    ax.set_title(title or style["label"], fontsize=9)
    ax.set_axis_off()


def _figure(panels: int, width: int, height: int):
    from matplotlib.figure import Figure
    scale = max(256, min(width, 1024)) / 100.0 / width      # inches per image pixel
    fig = Figure(figsize=(panels * width * scale * 1.3 + 0.3, height * scale + 0.7), dpi=100)
    return fig, fig.subplots(1, panels, squeeze=False)[0]


def _save_figure(fig, path: Path) -> None:
    with atomic_output(path) as tmp:
        fig.savefig(tmp, format="png", bbox_inches="tight")


def write_heatmap(path, a: Image, b: Image, metric: str = "flip", title: str | None = None) -> Path:
    """PNG of error_map(a, b, metric) with a colour bar, written atomically."""
    values, style = error_map(a, b, metric)
    fig, (ax,) = _figure(1, a.width, a.height)
    _draw_map(fig, ax, values, style, title)
    _save_figure(fig, Path(path))
    return Path(path)


def write_strip(path, a: Image, b: Image, metric: str = "flip", names=("A", "B")) -> Path:
    """Side-by-side PNG: preview of A | preview of B | error map of `metric`."""
    values, style = error_map(a, b, metric)
    fig, axes = _figure(3, a.width, a.height)
    for ax, img, name in zip(axes[:2], (a, b), names):
        ax.imshow(preview_rgb8(img.rgb), interpolation="nearest")
        ax.set_title(str(name), fontsize=9)
        ax.set_axis_off()
    _draw_map(fig, axes[2], values, style)
    _save_figure(fig, Path(path))
    return Path(path)


# ----------------------------------------------------------------------------- reports

def _plain(v):
    if isinstance(v, float) and not math.isfinite(v):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf")
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if isinstance(v, np.generic):
        return _plain(v.item())
    return v


def to_json(report: dict) -> str:
    """Strict JSON (non-finite floats as the strings "inf", "-inf", "nan")."""
    return json.dumps(_plain(report), indent=2, allow_nan=False) + "\n"


def write_json(path, report: dict) -> Path:
    with atomic_output(Path(path)) as tmp:
        tmp.write_text(to_json(report))
    return Path(path)


def _num(v, fmt="{:.4g}", unit=""):
    if v is None:
        return "n/a"
    if isinstance(v, float) and math.isinf(v):
        return "inf" + unit
    return fmt.format(v) + unit


def _pct(v):
    if v is None:
        return "n/a"
    if v == 1.0:
        return "100%"
    return f"{v * 100:.4f}%".rstrip("0").rstrip(".") if v > 0.9999 else f"{v * 100:.3f}%"


def summary(r: dict, name_a: str = "A", name_b: str = "B") -> str:
    """The human summary table of a compare() report."""
    rows = [
        ("A", name_a),
        ("B", name_b),
        ("size", f"{r['width']}x{r['height']}"),
        ("covered pixels", f"{r['covered_pixels']} (A {r['covered_a']}, B {r['covered_b']})"),
        ("prim agreement", f"{_pct(r['prim_agreement'])}  ({r['prim_mismatch_pixels']} differ)"),
        ("obj agreement", "n/a (no OBJ channel)" if r["obj_agreement"] is None else
         f"{_pct(r['obj_agreement'])}  ({r['obj_mismatch_pixels']} differ)"),
        ("|dT| max / p99", f"{_num(r['t_max_abs'])} / {_num(r['t_p99_abs'])}"
                           f"  (on {r['agreeing_pixels']} agreeing pixels)"),
        ("|dZ| max / p99", f"{_num(r['z_max_abs'])} / {_num(r['z_p99_abs'])}"),
        ("PSNR", _num(r["psnr"], "{:.2f}", " dB")),
        ("SSIM", _num(r["ssim"], "{:.5f}")),
        ("FLIP mean", _num(r["flip_mean"], "{:.5f}")),
    ]
    w = max(len(k) for k, _ in rows)
    return "\n".join(f"{k:<{w}}  {v}" for k, v in rows)


# ----------------------------------------------------------------------------- command

def _check_output(path: Path | None, option: str, inputs, suffix: str | None = None):
    if path is None:
        return
    if path.is_dir():
        raise TBufferError(f"{option} {path}: is a folder")
    if not path.parent.exists():
        raise TBufferError(f"{option} {path}: folder {path.parent} does not exist")
    if suffix and path.suffix.lower() != suffix:
        raise TBufferError(f"{option} {path}: must end in {suffix}")
    for p in inputs:
        if path.resolve() == Path(p).resolve():
            raise TBufferError(f"{option} {path}: would overwrite an input image")


@click.command("diff")
@click.argument("a", type=click.Path(path_type=Path))
@click.argument("b", type=click.Path(path_type=Path))
@click.option("--json", "json_path", type=click.Path(path_type=Path),
              help="Write the metrics as JSON (strict; inf as \"inf\").")
@click.option("--heatmap", type=click.Path(path_type=Path),
              help="Write a heat-map PNG of --metric with a colour bar.")
@click.option("--strip", type=click.Path(path_type=Path),
              help="Write a side-by-side PNG: A | B | --metric map.")
@click.option("--metric", type=click.Choice(METRICS), default="flip", show_default=True,
              help="What the heat map shows: " + "; ".join(f"{k}: {v}" for k, v in METRIC_HELP.items()))
@click.option("--max-mismatch", type=click.FloatRange(0.0, 1.0), default=0.01, show_default=True,
              help="Exit 1 when the fraction of covered pixels whose ID differ "
                   "(1 - prim_agreement) exceeds this. 1 never fails.")
def diff_command(a, b, json_path, heatmap, strip, metric, max_mismatch):
    """Compare two EXR images A and B (B against A, the reference).

    Prints primitive/object agreement, |dT| and |dZ| on agreeing pixels, PSNR, SSIM and
    FLIP. Exit status: 0 within --max-mismatch, 1 beyond it, 2 for bad input (missing or
    corrupt files, no ID/T channel, different sizes).
    """
    for path, option, suffix in ((json_path, "--json", None), (heatmap, "--heatmap", ".png"),
                                 (strip, "--strip", ".png")):
        _check_output(path, option, (a, b), suffix)
    img_a, img_b = load_for_diff(a), load_for_diff(b)
    check_same_size(img_a, img_b, str(a), str(b))
    report = compare(img_a, img_b)
    report["a"], report["b"] = str(a), str(b)
    report["max_mismatch"] = max_mismatch
    report["passed"] = report["prim_mismatch"] <= max_mismatch
    if heatmap:
        write_heatmap(heatmap, img_a, img_b, metric)
    if strip:
        write_strip(strip, img_a, img_b, metric, names=(f"A: {a.name}", f"B: {b.name}"))
    if json_path:
        write_json(json_path, report)
    click.echo(summary(report, str(a), str(b)))
    for c in report["missing_channels"]:
        click.echo(f"note: channel {c} missing in A or B; its metrics are n/a", err=True)
    verdict = "PASS" if report["passed"] else "FAIL"
    click.echo(f"{verdict}: {report['prim_mismatch'] * 100:.4g}% of covered pixels differ in ID "
               f"(limit --max-mismatch {max_mismatch:g} = {max_mismatch * 100:.4g}%)")
    if not report["passed"]:
        sys.exit(1)   # cli.main runs click with standalone_mode=False: ctx.exit codes are lost


command = diff_command
