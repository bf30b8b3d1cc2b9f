"""The sweep plots (PNG, matplotlib)."""
from __future__ import annotations

from pathlib import Path


from ...image import atomic_output
from .config import FLOOR_RATIO
from .output import prepare_folder


# ----------------------------------------------------------------------------- plots

def _xy(pts, renderer, xkey, stage="total"):
    xs, ys = [], []
    for c in pts:
        if c.get("renderer") != renderer or c.get("status") != "ok":
            continue
        y = (c.get("seconds") or {}).get(stage)
        if y is None:
            continue
        xs.append(xkey(c))
        ys.append(y * 1000)
    return xs, ys


def _floor_xy(pts, xkey):
    """The Embree floor beside each T-Buffer point of a sweep, in ms."""
    xs, ys = [], []
    for c in pts:
        if c.get("renderer") == "tbuffer" and c.get("floor_seconds"):
            xs.append(xkey(c))
            ys.append(c["floor_seconds"] * 1000)
    return xs, ys


def write_plots(results: dict, folder) -> list[Path]:
    """One PNG per sweep in `folder` (created if its parent exists); returns the paths."""
    import matplotlib
    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt
    folder = prepare_folder(folder, "--plots")
    sweeps = results.get("sweeps") or {}
    specs = {
        "triangles": ("triangles", lambda c: c["triangles"], True, True,
                      "Cost against triangle count (4x4 sphere grid, 0.9c)"),
        "resolution": ("pixels", lambda c: c["width"] * c["height"], True, True,
                       "Cost against resolution (teapot, 0.9c)"),
        "beta": ("beta (v/c)", lambda c: c["beta"], False, True, "Cost against velocity (teapot)"),
        "tile_height": ("tile height (pixels)", lambda c: c["tile_height"], True, True,
                        "T-Buffer cost against tile height (teapot, 0.9c)"),
    }
    written = []
    for name, pts in sweeps.items():
        if not pts or name not in specs:
            continue
        xlabel, xkey, logx, logy, title = specs[name]
        fig, ax = plt.subplots(figsize=(6.4, 4.4), dpi=110)
        any_line = False
        for renderer, style, label in (("tbuffer", "o-", "T-Buffer total"),
                                       ("raytrace", "s-", "ray tracer total")):
            xs, ys = _xy(pts, renderer, xkey)
            if xs:
                ax.plot(xs, ys, style, label=label, linewidth=2)
                any_line = True
        fx, fy = _floor_xy(pts, xkey)
        if fx:
            ax.plot(fx, fy, "k^-", label="Embree floor (bare primary pass)", linewidth=1.5)
            ax.plot(fx, [y * FLOOR_RATIO for y in fy], color="0.45", linewidth=1.2,
                    linestyle=(0, (6, 2, 1, 2, 1, 2)),
                    label=f"{FLOOR_RATIO:g}x Embree floor (T-Buffer goal)")
        for stage, style in (("scan", ":"), ("tbuffer", "--"), ("shading", "-.")):
            xs, ys = _xy(pts, "tbuffer", xkey, stage)
            if xs and any(y > 0 for y in ys):
                ax.plot(xs, ys, style, label=f"T-Buffer {stage}", linewidth=1, alpha=0.8)
        if not any_line:
            plt.close(fig)
            continue
        if logx:
            ax.set_xscale("log", base=2 if name == "tile_height" else 10)
        if logy:
            ax.set_yscale("log")
        written.append(_save(plt, fig, ax, xlabel, title, folder / f"{name}.png"))
    return written + _scaling_plots(results, folder, plt)


def _save(plt, fig, ax, xlabel: str, title: str, path: Path) -> Path:
    """Label a plot of milliseconds per frame and write it to `path` (atomically)."""
    ax.set_xlabel(xlabel)
    ax.set_ylabel("milliseconds per frame (median)")
    ax.set_title(title, fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    with atomic_output(path) as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)
    return path


def _anchor_ms(a):
    return a["seconds"] * 1000 if a and a.get("status") == "ok" and a.get("seconds") else None


def _scaling_plots(results: dict, folder: Path, plt) -> list[Path]:
    """Goal 6: scaling_triangles.png and scaling_resolution.png, log-log, the T-Buffer's
    frame and host time beside Embree's packets and llvmpipe."""
    written = []
    specs = {"triangles": ("triangles", lambda a: a["triangles"],
                           "Frame time against triangle count (sphere grids, 0.9c, {size})"),
             "resolution": ("pixels", lambda a: a["width"] * a["height"],
                            "Frame time against resolution (dense case, {tri} triangles, 0.9c)")}
    for axis, pts in (results.get("scaling") or {}).items():
        pts = [a for a in pts if a.get("triangles")]
        if not pts or axis not in specs:
            continue
        xlabel, xkey, title = specs[axis]
        lines = [("T-Buffer frame (0.9c)", "o-", lambda a: (a["tbuffer_seconds"] or 0) * 1000 or None),
                 ("T-Buffer host time", "o:", lambda a: 1000 * ((a["tbuffer"].get("seconds") or {})
                                                               .get("host") or 0) or None),
                 ("Embree coherent packets", "s-", lambda a: _anchor_ms(a["packets"])),
                 ("Mesa llvmpipe", "^-", lambda a: _anchor_ms(a["llvmpipe"]))]
        fig, ax = plt.subplots(figsize=(6.4, 4.4), dpi=110)
        drawn = False
        for label, style, value in lines:
            xy = [(xkey(a), value(a)) for a in pts if value(a)]
            if xy:
                ax.plot(*zip(*xy), style, label=label, linewidth=1.8)
                drawn = True
        for a in pts:                             # points past the memory limit, named
            if a["tbuffer"].get("status") == "error":
                ax.annotate("T-Buffer: error", (xkey(a), ax.get_ylim()[0]), fontsize=7,
                            rotation=90, va="bottom")
        if not drawn:
            plt.close(fig)
            continue
        ax.set_xscale("log")
        ax.set_yscale("log")
        size = f"{pts[0]['width']}x{pts[0]['height']}"
        written.append(_save(plt, fig, ax, xlabel,
                             title.format(size=size, tri=f"{pts[0]['triangles']:,}"),
                             folder / f"scaling_{axis}.png"))
    return written
