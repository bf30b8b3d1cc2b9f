"""The result tables (result_tables) and their Markdown, the machine lines and the
measured ratios."""
from __future__ import annotations

from dataclasses import dataclass, field
from .config import GIB, PAPER_POLYGONS, PAPER_SECONDS, PAPER_SPEEDUP_TEXT, STAGES, TABLES
from .goals import case_total, find_case




# ----------------------------------------------------------------------------- tables

def _ms(v):
    return "n/a" if v is None else f"{v * 1000:.1f}"


def _sec(v):
    return "n/a" if v is None else f"{v:g}"


def _int(v):
    return "n/a" if v is None else f"{int(v):,}"


def _rate(v):
    if v is None:
        return "n/a"
    for unit, f in (("G", 1e9), ("M", 1e6), ("k", 1e3)):
        if v >= f:
            return f"{v / f:.2f} {unit}"
    return f"{v:.0f}"


def _ratio(v):
    return "n/a" if v is None else f"{v:.2f}x"


FLOOR_NOTE = ("Embree floor: a bare Embree primary-visibility pass over the same triangles at "
              "rest (one closest-hit primID query per pixel centre, every core, BVH built "
              "apart), measured in this run next to the row; the floor of any ray tracer on "
              "this machine. total / floor = the row's total / that floor (T-Buffer rows: "
              "goal <= 0.5x).")


def warm_up_note(results: dict) -> str:
    """How the frames were warmed up: the run's warm-up (before its first case) and each
    case's own, the same for every renderer."""
    c = results.get("config", {})
    run = (results.get("run_warmup") or {}).get("seconds")
    case = (f"each case of every renderer warmed up by a count of frames ({c.get('warmup', '?')}; "
            f"ray tracer: {c.get('rt_warmup', '?')}) and at least "
            f"{c.get('warmup_min_seconds', 0):g} s after its first")
    if not run:
        return case
    return (f"{case}, and before the run's first case the T-Buffer and the ray tracer each "
            f"rendered Table 1's scene for {run:g} s, untimed (a process's first frames are "
            "slower on this VM)")


def _mib(v):
    return "n/a" if v is None else f"{v / 2**20:,.0f}"


def _stage_keys(cases) -> list[str]:
    """The T-Buffer's stage columns (the ray tracer's own stages go in a text column)."""
    keys = ["scan", "tbuffer", "shading"]
    for c in cases:
        if c.get("renderer") != "tbuffer":
            continue
        for k in (c.get("seconds") or {}):
            if k not in keys and k not in ("total", "host"):
                keys.append(k)
    return keys + ["host", "total"]


def _own_stages(case) -> str:
    """A ray-tracer row's own stage times as text ('build 64 / trace 137'); '' otherwise."""
    if case.get("renderer") == "tbuffer" or case.get("status") != "ok":
        return ""
    parts = [f"{k} {v * 1000:.0f}" for k, v in (case.get("seconds") or {}).items()
             if v is not None and k not in STAGES]
    return " / ".join(parts)


@dataclass
class Table:
    title: str
    headers: list
    rows: list
    notes: list = field(default_factory=list)
    left: int = 2            # leading text columns (left-aligned); the rest are numbers


def result_tables(results: dict) -> list[Table]:
    """Tables 1-3 (ours beside the paper's), the goals, the sweeps: shared by Markdown and HTML."""
    cases = results.get("cases", [])
    tables = []
    stage_keys = _stage_keys(cases)
    for table, name, beta in TABLES:
        rows = []
        for c in [c for c in cases if c.get("table") == table]:
            tb = find_case(cases, table=table, renderer="tbuffer", shadows=c["shadows"])
            rt = find_case(cases, table=table, renderer="raytrace", shadows=c["shadows"])
            speed = None
            if c["renderer"] == "tbuffer" and case_total(tb) and case_total(rt):
                speed = f"{case_total(rt) / case_total(tb):.1f}x"
            status = "" if c.get("status") == "ok" else f" ({c.get('status')})"
            paper_s = PAPER_SECONDS.get((table, c["renderer"], c["shadows"]))
            paper_speed = PAPER_SPEEDUP_TEXT.get(table) if c["renderer"] == "tbuffer" else None
            rows.append([
                ("T-Buffer" if c["renderer"] == "tbuffer" else "ray tracer") + status,
                "on" if c["shadows"] else "off",
                _int(c.get("polygons")), _int(c.get("triangles")), f"{c['width']}x{c['height']}",
                *[_ms((c.get("seconds") or {}).get(k)) for k in stage_keys],
                _rate(c.get("polygons_per_second")), _mib(c.get("peak_memory_bytes")),
                speed or "n/a", _ms(c.get("floor_seconds")), _ratio(c.get("floor_ratio")),
                _own_stages(c),
                _int(PAPER_POLYGONS.get(name)), _sec(paper_s), paper_speed or "n/a"])
        notes = [f"Stage times in ms: medians over {results.get('config', {}).get('repeats', '?')} "
                 "steady-state T-Buffer frames (ray tracer: "
                 f"{results.get('config', {}).get('rt_repeats', '?')}), {warm_up_note(results)}; "
                 "scan = setup + binning, "
                 "tbuffer = raster + compare/replace (device times, OpenCL marker events); "
                 "host = the frame's wall time minus those device stages (host-side checks "
                 "and setup, uploads, enqueueing, read-back); every timed frame is a new "
                 "imaging time, as in an animation; "
                 "the ray tracer's own stages are listed apart.",
                 FLOOR_NOTE,
                 "Paper columns: Hsiung, Thibadeau & Wu (1990) on 1990 hardware, in seconds; "
                 "n/a = no exact figure known to us."]
        if table in PAPER_SPEEDUP_TEXT:
            notes.append("Paper speed-up: the paper's stated range for Tables 2-3, not a per-row figure.")
        rt_note = (results.get("raytracer") or {}).get("note")
        if rt_note:
            notes.append(f"Ray tracer: {rt_note}.")
        st_note = next((c["info"]["stage_timings_note"] for c in cases
                        if c.get("table") == table and "stage_timings_note" in (c.get("info") or {})),
                       None)
        if st_note:
            notes.append(f"Ray-tracer stages: {st_note}.")
        if not rows:                 # a run of the anchors or the scaling sweeps alone
            continue
        tables.append(Table(
            f"Table {table}: {name} at {beta:.1f}c",
            ["renderer", "shadows", "polygons", "triangles", "resolution",
             *[f"{k} ms" for k in stage_keys], "polygons/s", "peak RSS MiB",
             "speed-up vs ray tracer", "Embree floor ms", "total / floor",
             "ray-tracer stages ms", "paper polygons",
             "paper total s", "paper speed-up"],
            rows, notes))
    goals = results.get("goals") or []
    if goals:
        def fmt(g):
            v = g["measured"]
            if v is None:
                return "n/a"
            if g["unit"] == "s":
                return f"{v * 1000:.1f} ms"
            if g["unit"] == "bytes":
                return f"{v / 2**20:,.0f} MiB"
            return f"{v:.3f}x" if v < 10 else f"{v:.1f}x"
        def thr(g):
            return {"s": lambda v: f"{v * 1000:g} ms", "bytes": lambda v: f"{v / GIB:g} GiB"}.get(
                g["unit"], lambda v: f"{v:g}x")(g["threshold"])
        tables.append(Table("Speed goals", ["goal", "measured", "target", "result", "note"],
                            [[g["goal"], fmt(g), thr(g),
                              {True: "PASS", False: "FAIL", None: "not measured"}[g["passed"]],
                              g.get("note") or ""] for g in goals], left=1))
    sweeps = results.get("sweeps") or {}
    axis = {"triangles": ("triangles", lambda c: _int(c.get("triangles"))),
            "resolution": ("resolution", lambda c: f"{c['width']}x{c['height']}"),
            "beta": ("beta", lambda c: f"{c['beta']:g}c"),
            "tile_height": ("tile height", lambda c: str(c.get("tile_height"))),
            "features": ("feature (teapot 0.9c)", lambda c: c.get("feature"))}
    for name, pts in sweeps.items():
        if not pts:
            continue
        label, key = axis[name]
        keys = _stage_keys(pts)
        rows = []
        for c in pts:
            status = "" if c.get("status") == "ok" else f" ({c.get('status')})"
            rows.append([key(c), ("T-Buffer" if c["renderer"] == "tbuffer" else "ray tracer") + status,
                         *[_ms((c.get("seconds") or {}).get(k)) for k in keys],
                         _ms(c.get("floor_seconds")), _ratio(c.get("floor_ratio")),
                         _rate(c.get("triangles_per_second")), _mib(c.get("peak_memory_bytes")),
                         _mib(c.get("device_buffer_bytes"))])
        tables.append(Table(f"Sweep: {label}", [label, "renderer", *[f"{k} ms" for k in keys],
                                                 "Embree floor ms", "total / floor",
                                                 "triangles/s", "peak RSS MiB", "device MiB"], rows,
                            [FLOOR_NOTE]))
    sc = results.get("shadow_cases") or []
    if sc:
        rows = [[c["scene"], f"{c['width']}x{c['height']}", _ms(c["tbuffer_seconds"]),
                 _ms(c["raytrace_seconds"]), _ratio(c["tbuffer_over_raytrace"]),
                 "n/a" if c["off_fraction"] is None else f"{c['off_fraction']:.3%}"] for c in sc]
        tables.append(Table("Exact moving-occluder shadows (issue 13 scenes)",
                            ["scene", "size", "T-Buffer ms", "ray tracer ms",
                             "T-Buffer / ray tracer", "pixels > 5% off"], rows,
                            ["Both renderers in one run; pixels > 5% off: of the pixels covered "
                             "in either image, those whose RGB differs from the ray tracer's by "
                             "more than 5%."]))
    rc = results.get("runtime_cases")
    if rc is not None and results.get("config", {}).get("runtimes", True):
        main_name = (results.get("machine") or {}).get("device")
        rows = [[main_name, _ms(case_total(rc[0]["main"])) if rc else "", "1.00x", "(the bench's)"]]
        rows += [[c["device"], _ms(case_total(c["other"])), _ratio(c["other_over_main"]),
                  f"{c['build_seconds']:.1f} s"] for c in rc]
        notes = ["Teapot 0.9c, visibility + Lambert, median frame; each device's frames "
                 "between two halves of the bench device's, in one run. Devices whose probe "
                 "fails are not run ('tbuffer info' says why)."]
        if not rc:
            notes.append("No other OpenCL device on this machine passes the probe.")
        tables.append(Table("OpenCL runtimes on this machine", [
            "device", "teapot 0.9c ms", "/ bench device", "kernel build"], rows, notes, left=1))
    gc = [c for c in results.get("goal_cases", []) if c.get("floor") is not None]
    if gc:
        rows = [[c.get("goal"), f"{_int(c.get('triangles'))} triangles {c['width']}x{c['height']}",
                 _ms(case_total(c)), _ms(c.get("floor_seconds")), _ratio(c.get("floor_ratio")),
                 _ms((c.get("floor") or {}).get("build_seconds"))] for c in gc]
        tables.append(Table("Goal cases against the Embree floor",
                            ["case", "scene", "T-Buffer total ms", "Embree floor ms",
                             "total / floor", "floor BVH build ms"], rows, [FLOOR_NOTE]))
    return tables + opengl_tables(results) + anchor_tables(results)


OPENGL_NOTE = ("The T-Buffer's OpenGL back end (tbuffer/opengl: the same exact visibility on "
               "the graphics rasterizer, docs/opengl.md) on the OpenGL driver shown, here "
               "headless through EGL: Mesa llvmpipe, a CPU rasterizer, on this machine's CPU "
               "unless a GPU's driver is installed; its frames between the two halves of the "
               "OpenCL T-Buffer's, in one run, each a new imaging time. Goal (issue 28): "
               "OpenGL / OpenCL <= 2x on llvmpipe.")


def opengl_tables(results: dict) -> list[Table]:
    """The OpenGL back end beside the OpenCL T-Buffer on every Tables 1-3 row (issue 28)."""
    oc = results.get("opengl_cases") or []
    if not oc:
        return []
    rows = []
    for o in oc:
        g = o["opengl"]
        gl_ms = _ms(o["opengl_seconds"]) if g.get("status") == "ok" else _anchor_ms(g)
        rows.append([f"Table {o['table']}", f"{o['scene']} {o['beta']:g}c",
                     "on" if o["shadows"] else "off", f"{o['width']}x{o['height']}",
                     _ms(o["tbuffer_seconds"]), gl_ms, _ratio(o["opengl_over_opencl"]),
                     g.get("device") or "n/a", str(g.get("threads") or "n/a")])
    return [Table("OpenGL back end beside the OpenCL T-Buffer (issue 28)",
                  ["row", "scene", "shadows", "resolution", "OpenCL T-Buffer ms",
                   "OpenGL T-Buffer ms", "OpenGL / OpenCL", "OpenGL device",
                   "llvmpipe threads"], rows, [OPENGL_NOTE], left=4)]


ANCHOR_NOTE = ("Anchors (issue 27), measured in this run between the two halves of the "
               "T-Buffer's frames: the same triangles at rest (the classical picture), camera "
               "and pixels. Embree packets: our ctypes + numba binding to Embree 4, "
               "rtcIntersect8/16 (the widest native packet) with the coherent flag, rays made "
               "in compiled code every frame, a BVH of high build quality, primary hits (t, "
               "primID) only. llvmpipe: Mesa's OpenGL rasterizer through EGL and moderngl, "
               "depth test, back faces culled on closed surfaces, draw + glFinish. Both on "
               "the threads shown. T-Buffer ms: its relativistic frame at the case's beta.")


SCALING_NOTE = ("Each point: the T-Buffer's frames (a new imaging time each), then Embree's "
                "coherent packets and llvmpipe on the same triangles at rest, camera and "
                "pixels (as in the anchors table). A point past the device's memory shows the "
                "T-Buffer's error instead of a time.")


def _anchor_ms(a) -> str:
    if not a:
        return "n/a"
    if a.get("status") != "ok":
        return f"{a.get('status', 'n/a')}: {a.get('note', '')}".rstrip(": ")
    return _ms(a.get("seconds"))


def anchor_tables(results: dict) -> list[Table]:
    """The anchors table (issue 27) and the scaling sweeps (goal 6)."""
    tables = []
    ac = results.get("anchor_cases") or []
    if ac:
        rows = []
        for a in ac:
            tb, p, g = a["tbuffer"], a["packets"], a["llvmpipe"]
            status = "" if tb.get("status") == "ok" else f" ({tb.get('status')}: {tb.get('note')})"
            sec = tb.get("seconds") or {}
            rows.append([a["case"], _int(a.get("triangles")), _ms(a["tbuffer_seconds"]) + status,
                         _ms(sec.get("host")), _anchor_ms(p), _anchor_ms(g),
                         _ms(a.get("floor_seconds")), _ratio(a["tbuffer_over_packets"]),
                         _ratio(a["tbuffer_over_llvmpipe"]), _ratio(a.get("tbuffer_over_floor")),
                         f"{p.get('threads', '?')} / {g.get('threads', '?')}"
                         + (f", packets of {p['packet']}" if p.get("packet") else "")])
        tables.append(Table("Anchors: Embree packets and Mesa llvmpipe (issue 27)",
                            ["case", "triangles", "T-Buffer ms", "T-Buffer host ms",
                             "Embree packets ms", "llvmpipe ms", "Embree floor ms",
                             "T-Buffer / packets", "T-Buffer / llvmpipe", "T-Buffer / floor",
                             "anchor threads"], rows,
                            [ANCHOR_NOTE, "Goal (issue 27): T-Buffer / packets <= 0.5x and "
                             "T-Buffer / llvmpipe <= 0.5x.", FLOOR_NOTE], left=1))
    for axis, pts in (results.get("scaling") or {}).items():
        if not pts:
            continue
        rows = []
        for a in pts:
            tb = a["tbuffer"]
            sec = tb.get("seconds") or {}
            status = "" if tb.get("status") == "ok" else f" ({tb.get('status')}: {tb.get('note')})"
            rows.append([_int(a.get("triangles")), f"{a['width']}x{a['height']}",
                         _ms(a["tbuffer_seconds"]) + status, _ms(sec.get("host")),
                         _mib(tb.get("device_buffer_bytes")), _mib(tb.get("peak_memory_bytes")),
                         _anchor_ms(a["packets"]), _anchor_ms(a["llvmpipe"]),
                         _ratio(a["tbuffer_over_packets"]), _ratio(a["tbuffer_over_llvmpipe"])])
        what = ("sphere grids at 0.9c" if axis == "triangles" else "the dense case at 0.9c")
        tables.append(Table(f"Scaling: frame time against {axis} ({what})",
                            ["triangles", "resolution", "T-Buffer ms", "T-Buffer host ms",
                             "device MiB", "peak RSS MiB", "Embree packets ms", "llvmpipe ms",
                             "T-Buffer / packets", "T-Buffer / llvmpipe"], rows,
                            [SCALING_NOTE], left=2))
    return tables


def machine_lines(results: dict, mode: str | None = None) -> list[str]:
    """The machine and run, one line each; `mode` replaces the bench preset's name (the
    paper says what its whole run was)."""
    m = results.get("machine") or {}
    la = m.get("load_average_start")
    lines = [f"CPU: {m.get('cpu')} ({m.get('logical_cores')} logical / "
             f"{m.get('physical_cores')} physical cores), "
             f"{(m.get('memory_bytes') or 0) / GIB:.1f} GiB RAM",
             f"OpenCL device: {m.get('device')} [{m.get('opencl_platform_version')}]",
             f"OS: {m.get('os')}; Python {m.get('python')}, numpy {m.get('numpy')}, "
             f"pyopencl {m.get('pyopencl')}, embreex {m.get('embreex')}",
             f"tbuffer {m.get('tbuffer')} at commit {m.get('git_commit')}; "
             f"{mode or 'mode ' + str(results.get('mode'))}; "
             f"{results.get('created')}"]
    if la:
        end = m.get("load_average_end") or []
        lines.append("Load average (1/5/15 min) at start: " + "/".join(f"{x:.2f}" for x in la)
                     + ("; at end: " + "/".join(f"{x:.2f}" for x in end) if end else "")
                     + " (a load above 0.5 on this machine means the timings are noisy)")
    comp = results.get("compile") or {}
    for k, v in comp.items():
        lines.append(f"Kernel build ({k}): {v['renderer_seconds'] * 1000:.0f} ms "
                     "(PoCL cache warm after the first run; reported apart from frame times)")
    return lines


def to_markdown(results: dict) -> str:
    out = ["# T-Buffer benchmark", ""]
    out += [f"- {line}" for line in machine_lines(results)] + [""]
    for t in result_tables(results):
        out += [f"## {t.title}", ""]
        out.append("| " + " | ".join(t.headers) + " |")
        out.append("|" + "|".join("---" if i < t.left else "---:"
                                  for i in range(len(t.headers))) + "|")
        for r in t.rows:
            out.append("| " + " | ".join(str(x).replace("|", "/") for x in r) + " |")
        out.append("")
        out += [f"*{n}*" for n in t.notes]
        if t.notes:
            out.append("")
    return "\n".join(out).rstrip() + "\n"


def goal_summary(results: dict) -> str:
    lines = []
    for g in results.get("goals", []):
        mark = {True: "PASS", False: "FAIL", None: "----"}[g["passed"]]
        v = g["measured"]
        if v is None:
            vs = "n/a"
        elif g["unit"] == "s":
            vs = f"{v * 1000:.1f} ms"
        elif g["unit"] == "bytes":
            vs = f"{v / 2**20:.0f} MiB"
        elif g["unit"] == "fraction":
            vs = f"{v:.3%}"
        else:
            vs = f"{v:.3f}x" if v < 10 else f"{v:.1f}x"
        lines.append(f"[{mark}] {g['goal']}: {vs}" + (f" ({g['note']})" if g.get("note") else ""))
    return "\n".join(lines)


def measured_ratios(results: dict) -> list[dict]:
    """The ratios this run measured, no pass/fail: per Tables 1-3 row (T-Buffer), its total
    against the ray tracer's and against the Embree floor; then the goal cases with a floor.
    Each entry: what, tbuffer_seconds, raytrace_seconds, floor_seconds, speedup_vs_raytrace
    (ray tracer / T-Buffer), tbuffer_over_floor, raytrace_over_floor (None where unmeasured)."""
    cases = results.get("cases", [])
    out = []
    for table, name, beta in TABLES:
        for shadows in (False, True):
            tb = find_case(cases, table=table, renderer="tbuffer", shadows=shadows)
            if tb is None:
                continue
            rt = find_case(cases, table=table, renderer="raytrace", shadows=shadows)
            t, r = case_total(tb), case_total(rt)
            out.append({"what": f"Table {table}: {name} {beta:.1f}c {tb['width']}x{tb['height']}, "
                                f"shadows {'on' if shadows else 'off'}",
                        "table": table, "scene": name, "beta": beta, "shadows": shadows,
                        "tbuffer_seconds": t, "raytrace_seconds": r,
                        "floor_seconds": tb.get("floor_seconds"),
                        "speedup_vs_raytrace": (r / t) if (r and t) else None,
                        "tbuffer_over_floor": tb.get("floor_ratio"),
                        "raytrace_over_floor": (rt or {}).get("floor_ratio")})
    for c in results.get("goal_cases", []):
        if c.get("floor") is None:
            continue
        out.append({"what": f"{_int(c.get('triangles'))} triangles {c['width']}x{c['height']} "
                            f"{c.get('beta', 0):.1f}c", "goal": c.get("goal"),
                    "tbuffer_seconds": case_total(c), "raytrace_seconds": None,
                    "floor_seconds": c.get("floor_seconds"), "speedup_vs_raytrace": None,
                    "tbuffer_over_floor": c.get("floor_ratio"), "raytrace_over_floor": None})
    return out


def ratio_table(results: dict) -> Table:
    """measured_ratios as a table (no pass/fail column)."""
    rows = [[r["what"], _ms(r["tbuffer_seconds"]), _ms(r["raytrace_seconds"]),
             _ratio(r["speedup_vs_raytrace"]), _ms(r["floor_seconds"]),
             _ratio(r["tbuffer_over_floor"]), _ratio(r["raytrace_over_floor"])]
            for r in measured_ratios(results)]
    return Table("Measured ratios (this run)",
                 ["case", "T-Buffer ms", "ray tracer ms", "ray tracer / T-Buffer",
                  "Embree floor ms", "T-Buffer / floor", "ray tracer / floor"], rows,
                 [ratio_lines(results).splitlines()[0] + ".", FLOOR_NOTE], left=1)


def ratio_lines(results: dict, ratios: list[dict] | None = None) -> str:
    """The measured ratios as text, the devices named (what `tbuffer paper` prints)."""
    m = results.get("machine") or {}
    threads = (results.get("config") or {}).get("threads") or m.get("logical_cores")
    lines = [f"Measured in this run: T-Buffer on {m.get('device')}; ray tracer and Embree floor "
             f"on {threads} CPU threads of {m.get('cpu')} (timings depend on the machine and "
             "its load)"]
    for r in measured_ratios(results) if ratios is None else ratios:
        parts = [f"T-Buffer {_ms(r['tbuffer_seconds'])} ms"]
        if r.get("raytrace_seconds") is not None:
            parts.append(f"ray tracer {_ms(r['raytrace_seconds'])} ms "
                         f"(ray tracer / T-Buffer {_ratio(r['speedup_vs_raytrace'])})")
        elif "table" in r:
            parts.append("ray tracer n/a")
        parts.append(f"Embree floor {_ms(r['floor_seconds'])} ms "
                     f"(T-Buffer / floor {_ratio(r['tbuffer_over_floor'])})")
        lines.append(f"  {r['what']}: " + "; ".join(parts))
    return "\n".join(lines)
