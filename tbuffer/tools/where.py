"""`tbuffer where SCENE`: per object, where the camera sees it at the imaging time, as a table
or JSON (the computation: tbuffer/apparent.py).
"""
from __future__ import annotations

import json

import click
import numpy as np

from ..apparent import where


def table(rows: list[dict], scene) -> str:
    cam = scene.camera
    head = ["object", "frame", "direction", "emitted at", "pixel", "in view"]
    body = [[r["name"], r["frame"],
             "({:+.4f}, {:+.4f}, {:+.4f})".format(*r["direction"]),
             f"{r['emission_time']:.6g}",
             "-" if r["pixel"] is None else f"{r['pixel'][0]}, {r['pixel'][1]}",
             "yes" if r["in_view"] else f"no ({r['status']})"] for r in rows]
    widths = [max(len(x) for x in col) for col in zip(head, *body)]
    lines = [f"{scene.name}: camera at {np.asarray(cam.position).tolist()}, time {cam.time:g}, "
             f"{cam.width}x{cam.height}"]
    for row in [head, *body]:
        lines.append("  ".join(x.ljust(w) for x, w in zip(row, widths)).rstrip())
    return "\n".join(lines)


@click.command("where")
@click.argument("scene")
@click.option("--time", "time_", type=float, help="Imaging time in the camera frame.")
@click.option("--beta", help="Velocity bx,by,bz (units of c) for every moving frame.")
@click.option("--width", type=int, help="Image width in pixels.")
@click.option("--height", type=int, help="Image height in pixels.")
@click.option("--json", "as_json", is_flag=True, help="Machine-readable output.")
def command(scene, time_, beta, width, height, as_json):
    """Where each object of SCENE appears at the camera time: the apparent direction of its
    centre (the retarded event), its emission time, its pixel, and whether it is in view."""
    from .cli import load_cli_scene
    sc = load_cli_scene(scene, width, height, beta, time_)
    rows = where(sc)
    if as_json:
        click.echo(json.dumps({"scene": sc.name, "time": sc.camera.time,
                               "camera": np.asarray(sc.camera.position).tolist(),
                               "width": sc.camera.width, "height": sc.camera.height,
                               "objects": rows}, indent=2))
    else:
        click.echo(table(rows, sc))
