"""The speed goals: each a measured number against its threshold (check_goals)."""
from __future__ import annotations
from .config import ANCHOR_RATIO, DENSE_SIZE, FLOOR_BIG_SIZE, FLOOR_BIG_TRIANGLES, FLOOR_RATIO, GIB, GOAL_SIZE, PAPER_SLOWDOWN_09, PAPER_SPEEDUP, SHADOW_OFF_FRACTION, SHADOW_SCENES, SHADOW_SPEED_RATIO, TABLES, TRACER_FLOOR_RATIO





# ----------------------------------------------------------------------------- goals

def find_case(cases, **match):
    for c in cases:
        if all(c.get(k) == v for k, v in match.items()):
            return c
    return None


def case_total(case):
    if case is None or case.get("status") != "ok":
        return None
    return (case.get("seconds") or {}).get("total")


def _goal(gid, text, measured, threshold, unit, op, note="", applies=True):
    if not applies:
        passed = None
    elif measured is None:
        passed = None
    else:
        passed = bool(measured <= threshold) if op == "<=" else bool(measured >= threshold)
    return {"id": gid, "goal": text, "measured": measured, "threshold": threshold, "unit": unit,
            "passed": passed, "note": note}


def check_goals(results: dict) -> list[dict]:
    """The speed goals of issue 6, each passed True/False, or None where not measured."""
    cases = results.get("cases", [])
    size = (results.get("config") or {}).get("size", 512)
    res = f"{size}x{size}"
    at512 = size == GOAL_SIZE
    off = "" if at512 else f"goal defined at {GOAL_SIZE}x{GOAL_SIZE}, measured at {res}: not judged"
    goals = []
    t09 = case_total(find_case(cases, table=2, renderer="tbuffer", shadows=False))
    t00 = case_total(find_case(cases, table=1, renderer="tbuffer", shadows=False))
    goals.append(_goal("frame_10ms", f"teapot 0.9c {res}, visibility + Lambert: frame <= 10 ms",
                       t09, 0.010, "s", "<=", off, at512))
    pair = results.get("beta_pair") or []
    p00, p09 = (case_total(c) for c in pair) if len(pair) == 2 else (None, None)
    if p00 and p09:          # (measured alternating, in rounds: the same spells of noise)
        ratio, how = p09 / p00, f"{pair[0]['frames']} frames each, the two alternating"
    else:
        ratio, how = ((t09 / t00) if (t09 and t00) else None), "Tables 1 and 2's rows"
    goals.append(_goal("beta_ratio", "teapot frame at 0.9c <= 1.15x the 0.0c frame "
                                     f"(paper: {PAPER_SLOWDOWN_09:.2f}x)", ratio, 1.15, "x", "<=",
                       off or how, at512))
    for shadows in (False, True):
        speedups = []
        for table, name, beta in TABLES:
            tb = case_total(find_case(cases, table=table, renderer="tbuffer", shadows=shadows))
            rt = case_total(find_case(cases, table=table, renderer="raytrace", shadows=shadows))
            if tb and rt:
                speedups.append((rt / tb, f"table {table} {name} {beta}c"))
        worst = min(speedups) if speedups else None
        rt_case = find_case(cases, renderer="raytrace", shadows=shadows)
        note = f"slowest pair: {worst[1]}" if worst else \
            (rt_case or {}).get("note", "ray tracer not measured")
        if not any(c.get("shadows") == shadows for c in cases):
            note = "not measured"
        goals.append(_goal(f"speedup_{'shadows' if shadows else 'noshadows'}",
                           f"T-Buffer >= {PAPER_SPEEDUP:g}x faster than the ray tracer as it "
                           f"is (all cores), {'with' if shadows else 'without'} shadows, every "
                           "table row (the paper's 6-7x)", worst[0] if worst else None,
                           PAPER_SPEEDUP, "x", ">=", note if at512 else off, at512))
    g1 = find_case(results.get("goal_cases", []), goal="1m_triangles")
    t1 = case_total(g1)
    tri = (g1 or {}).get("triangles")
    size1 = f"{g1['width']}x{g1['height']}" if g1 else "1920x1080"
    note = f"{tri:,} triangles" if tri else ("not measured in this mode" if g1 is None else g1.get("note", ""))
    goals.append(_goal("1m_time", f"1M triangles at {size1}: frame < 1 s", t1, 1.0, "s", "<=", note))
    mem = (g1 or {}).get("peak_memory_bytes") if t1 is not None else None
    goals.append(_goal("1m_memory", f"1M triangles at {size1}: peak memory < 2 GiB "
                       "(process peak RSS, device buffers included on PoCL)",
                       mem, 2 * GIB, "bytes", "<=", note))
    rt09 = find_case(cases, table=2, renderer="raytrace", shadows=False)
    goals.append(_goal("tracer_floor", f"teapot 0.9c {res}: ray tracer frame <= "
                       f"{TRACER_FLOOR_RATIO:g}x the Embree floor",
                       (rt09 or {}).get("floor_ratio"), TRACER_FLOOR_RATIO, "x", "<=",
                       _floor_note(rt09) if at512 else off, at512))
    goals += floor_goals(results) + shadow_goals(results) + anchor_goals(results)
    return goals


def shadow_goals(results: dict) -> list[dict]:
    """Issue 13 on its two scenes at 384x256: the worst T-Buffer / ray tracer ratio and the
    worst fraction of pixels more than 5% off."""
    sc = results.get("shadow_cases") or []
    judged = bool(sc) and all((c["width"], c["height"]) == (384, 256) for c in sc)
    note = "not measured" if not sc else ("" if judged else "goal defined at 384x256: not judged")
    out = []
    for gid, key, threshold, text in (
            ("shadow_speed", "tbuffer_over_raytrace", SHADOW_SPEED_RATIO,
             f"exact shadows ({', '.join(SHADOW_SCENES)}): T-Buffer frame <= "
             f"{SHADOW_SPEED_RATIO:g}x the ray tracer's (worst scene)"),
            ("shadow_error", "off_fraction", SHADOW_OFF_FRACTION,
             f"exact shadows: at most {SHADOW_OFF_FRACTION:.1%} of the covered pixels more "
             "than 5% off the ray tracer (worst scene)")):
        values = [c.get(key) for c in sc]
        worst = max(values) if values and None not in values else None
        where = ""
        if worst is not None and judged:
            where = f"worst: {sc[values.index(worst)]['scene']}"
        out.append(_goal(gid, text, worst, threshold,
                         "fraction" if key == "off_fraction" else "x", "<=", note or where, judged))
    return out


def _floor_note(case) -> str:
    """Why a case has no floor ratio ('' when it has one)."""
    if case is None:
        return "not measured"
    if case.get("floor_ratio") is not None:
        return ""
    if case.get("status") != "ok":
        return case.get("note") or f"T-Buffer case {case.get('status')}"
    return (case.get("floor") or {}).get("note") or "Embree floor not measured"


def floor_goals(results: dict) -> list[dict]:
    """Issue 12: the T-Buffer frame at most FLOOR_RATIO x the bare Embree pass (the floor of
    any ray tracer on this machine): teapot 512x512 0.9c, 1.31M triangles at 1920x1080 0.9c,
    and every point of the triangle sweep."""
    cases = results.get("cases", [])
    size = (results.get("config") or {}).get("size", 512)
    at512 = size == GOAL_SIZE
    off = f"goal defined at {GOAL_SIZE}x{GOAL_SIZE}, measured at {size}x{size}: not judged"
    goals = []
    tb = find_case(cases, table=2, renderer="tbuffer", shadows=False)
    goals.append(_goal("floor_teapot", f"teapot 0.9c {size}x{size}: T-Buffer frame <= "
                       f"{FLOOR_RATIO:g}x the Embree floor", (tb or {}).get("floor_ratio"),
                       FLOOR_RATIO, "x", "<=", _floor_note(tb) if at512 else off, at512))
    gb = find_case(results.get("goal_cases", []), goal="floor_big")
    if gb is None:
        big_note, big_text, judged = "not measured in this mode", \
            f"{FLOOR_BIG_TRIANGLES:,} triangles {FLOOR_BIG_SIZE[0]}x{FLOOR_BIG_SIZE[1]}", False
    else:
        big_text = f"{gb.get('triangles') or 0:,} triangles {gb['width']}x{gb['height']}"
        judged = (gb.get("triangles") == FLOOR_BIG_TRIANGLES
                  and (gb["width"], gb["height"]) == tuple(FLOOR_BIG_SIZE))
        big_note = _floor_note(gb) if judged else (
            f"goal defined at {FLOOR_BIG_TRIANGLES:,} triangles {FLOOR_BIG_SIZE[0]}x"
            f"{FLOOR_BIG_SIZE[1]}: a small stand-in, not judged")
    goals.append(_goal("floor_1_31m", f"{big_text} 0.9c: T-Buffer frame <= {FLOOR_RATIO:g}x "
                       "the Embree floor", (gb or {}).get("floor_ratio"), FLOOR_RATIO, "x", "<=",
                       big_note, judged))
    pts = [c for c in (results.get("sweeps") or {}).get("triangles", [])
           if c.get("renderer") == "tbuffer"]
    rated = [c for c in pts if c.get("floor_ratio") is not None]
    worst = max(rated, key=lambda c: c["floor_ratio"]) if rated else None
    tris = [c.get("triangles") or 0 for c in pts]
    span = f"{min(tris):,}-{max(tris):,} triangles" if tris else "no sweep"
    if not pts:
        note = "triangle sweep not run"
    elif len(rated) < len(pts):
        note = f"{len(pts) - len(rated)} of {len(pts)} points without a floor ratio " \
               f"({_floor_note(next(c for c in pts if c.get('floor_ratio') is None))})"
    else:
        note = f"worst point: {worst['triangles']:,} triangles"
    if pts and not at512:
        note = off
    # Every point must have its ratio: a missing one leaves the goal unjudged, not passed.
    measured = worst["floor_ratio"] if (worst and len(rated) == len(pts)) else None
    goals.append(_goal("floor_sweep", f"triangle sweep ({span}, {size}x{size}, 0.9c): T-Buffer "
                       f"frame <= {FLOOR_RATIO:g}x the Embree floor at every point (worst point)",
                       measured, FLOOR_RATIO, "x", "<=", note, at512))
    return goals


def anchor_goals(results: dict) -> list[dict]:
    """Issue 27's goals: at the teapot (512x512, 0.9c) and at the dense case (over 1M
    triangles at 1920x1080, 0.9c), the T-Buffer's frame <= 0.5x Embree's coherent-packet
    pass and <= 0.5x llvmpipe's classical frame, all measured in one run (anchor_cases)."""
    out = []
    cases = results.get("anchor_cases") or []
    teapot = next((a for a in cases if a["scene"] == "teapot"), None)
    dense = next((a for a in cases if a["scene"].startswith("dense")), None)
    for gid, what, a, judged in (
            ("teapot", f"teapot {GOAL_SIZE}x{GOAL_SIZE} 0.9c", teapot,
             teapot is not None and teapot["width"] == teapot["height"] == GOAL_SIZE),
            ("dense", "dense case (> 1M triangles, 1920x1080, 0.9c)", dense,
             dense is not None and (dense["width"], dense["height"]) == DENSE_SIZE
             and (dense.get("triangles") or 0) > 1_000_000)):
        for anchor, name in (("packets", "Embree's coherent packets"), ("llvmpipe", "llvmpipe")):
            measured = a.get(f"tbuffer_over_{anchor}") if a else None
            if a is None:
                note = "not measured in this mode"
            elif measured is None:
                part = a[anchor] if a[anchor].get("status") != "ok" else a["tbuffer"]
                note = f"{part.get('status')}: {part.get('note')}"
            else:
                note = f"{a['case']}" + ("" if judged else ": not the goal's case, not judged")
            out.append(_goal(f"anchor_{gid}_{anchor}",
                             f"{what}: T-Buffer frame <= {ANCHOR_RATIO:g}x {name}",
                             measured, ANCHOR_RATIO, "x", "<=", note, judged))
    return out
