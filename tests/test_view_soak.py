"""The viewer's soak and backpressure (issue 29, item 4), shortened: bench/view_soak.py's
run with 8 WebSocket clients (7 orbiting, 1 reading slowly) for 12 s, a stream of /frame
requests (a quarter malformed) and hostile WebSocket messages, against a real `tbuffer view`
subprocess on loopback. Each requirement is one verdict: no crash, RSS growth < 100 MB,
the slow client's frames dropped (not queued), the others at >= half the solo rate (one
orbiting client's, measured alone in the same run), every PNG served equal to /frame's.
(The bench script does the issue's 60 s run.)"""
from __future__ import annotations

import runpy
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "bench"


RATE = "other clients keep >= half the solo rate"


# Its own xdist group: handed out with the first tests of a run (conftest.py sorts grouped
# slow tests first), not last, where its ~20 s of mostly paced waiting left the other worker
# idle at the end of the run
@pytest.mark.slow
@pytest.mark.xdist_group("view-soak")
def test_view_soak_8_clients_12_seconds():
    """At 5 requests per second per client, the slow one reading one message a second (the
    bench's 10 and 2 leave no headroom on a shared 2-core machine). The solo rate is one
    orbiting client's, alone for 0.6 s (3 paced requests; the bench's default is 2 s), after
    a 0.5 s warm-up (the server's first frame): the orbiting clients differ only in their
    orbit's phase, so one solo run stands for the 7 (7 runs and a 1 s warm-up took 5.2 s
    before the loaded phase, now 1.1 s). A client that paces itself at 5 per second
    measures 5 frames/s in any window while the server keeps up (frames over the seconds up
    to the end of its last pacing interval), and 1/render time when it does not, so the
    short window measures the same rate. The frame-rate verdict alone is a timing: when
    only it fails, the run is repeated once (load from other work can land on the loaded
    phase alone)."""
    soak = runpy.run_path(str(BENCH / "view_soak.py"))["soak"]
    for attempt in range(2):
        report = soak(clients=8, seconds=12.0, solo=0.6, rate=5.0, slow_read=1.0)
        failed = [name for name, ok in report["verdicts"].items() if not ok]
        if failed != [RATE]:
            break
    summary = {k: v for k, v in report.items() if k not in ("rss_mb", "server_log")}
    assert not failed, (failed, summary)
    assert len(report["loaded_fps"]) == 7 and sum(report["hostile_survived"].values()) >= 8


def test_the_soak_verdicts_can_fail():
    """A queueing server, a starved client, memory growth and a wrong PNG each fail."""
    verdicts = runpy.run_path(str(BENCH / "view_soak.py"))["verdicts"]
    good = {"rss_mb": [100, 150], "slow": {"sent": 100, "received": 20, "backlog": 10,
                                           "last": 100},
            "loaded_fps": [5.0, 6.0], "solo_fps": 9.0,
            "frame_statuses": {200: 5, 400: 2},
            "hostile_survived": {"oversized": 1, "binary": 1}, "pngs_checked": 3,
            "png_mismatches": 0}
    assert all(verdicts(good).values())
    bad = [("rss_mb", [100, 201]), ("slow", good["slow"] | {"backlog": 70}),
           ("loaded_fps", [4.4, 6.0]), ("frame_statuses", {200: 5, 400: 1, 500: 1}),
           ("hostile_survived", {"oversized": 0, "binary": 1}), ("png_mismatches", 1)]
    for key, value in bad:
        assert not all(verdicts(good | {key: value}).values()), key
