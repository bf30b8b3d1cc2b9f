"""No orphans (issue 29, item 3), with real signals: `tbuffer view` dying by SIGTERM or
SIGKILL leaves no process behind (it renders on threads of its own process: nothing to
orphan), and a Dask batch whose submitter is SIGKILLed leaves no work on the cluster and,
once the process that owns the LocalCluster is SIGKILLed too, no worker or nanny process.
(The batch's own process pool: tests/test_batch.py.)"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
import urllib.request
from pathlib import Path

import pytest

from tbuffer.tools import view as V

REPO = Path(__file__).resolve().parents[1]
SCENE = """
[camera]
width = 64
height = 48
[[objects]]
shape = "sphere"
center = [0.0, 0.0, -5.0]
[[lights]]
position = [0.0, 5.0, 0.0]
intensity = [40.0, 40.0, 40.0]
"""


def _env() -> dict:
    return dict(os.environ, PYTHONPATH=os.pathsep.join(
        p for p in (str(REPO), os.environ.get("PYTHONPATH")) if p))


def descendants(pid: int) -> list:
    import psutil
    return psutil.Process(pid).children(recursive=True)


def threads_of(pid: int) -> int:
    import psutil
    return psutil.Process(pid).num_threads()


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL])
def test_view_killed_mid_render_leaves_no_process(tmp_path, sig):
    """Both renderers loaded and a ray-traced 2048 x 2048 frame in flight: the signal ends
    the process (render thread included) at once, and no child process ever existed."""
    import psutil
    scene = tmp_path / "s.toml"
    # 16 samples a pixel: the 2048 x 2048 frame takes seconds however fast the tracer is
    scene.write_text(SCENE + "[render]\nspp = 16\n")
    proc, url, lines, reader = V.launch(scene, "--port", "0", timeout=120)
    try:
        assert url, "".join(lines)
        with urllib.request.urlopen(url + "frame?renderer=raytrace&width=8&height=8") as r:
            assert r.status == 200
        assert threads_of(proc.pid) > 2 and descendants(proc.pid) == []   # threads only
        server = psutil.Process(proc.pid)
        cpu0 = sum(server.cpu_times()[:2])
        fetch = subprocess.Popen([sys.executable, "-c", "import urllib.request, sys; "
                                  "urllib.request.urlopen(sys.argv[1])",
                                  url + "frame?renderer=raytrace&width=2048&height=2048"],
                                 stderr=subprocess.DEVNULL)
        deadline = time.monotonic() + 30  # the render is under way: the server's CPU time
        while sum(server.cpu_times()[:2]) - cpu0 < 0.3 and time.monotonic() < deadline:
            time.sleep(0.02)              # grows (by more than a request's parsing)
        assert fetch.poll() is None, "the 2048 x 2048 frame came back before the signal"
        t0 = time.monotonic()
        proc.send_signal(sig)
        proc.wait(timeout=10)
        assert time.monotonic() - t0 < 5
        assert proc.returncode == -sig
        assert not psutil.pid_exists(proc.pid) or psutil.Process(proc.pid).status() == "zombie"
        fetch.wait(timeout=30)
        assert fetch.returncode != 0      # the request in flight got no frame
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        reader.join(10)


CLUSTER = """
import sys, time
import distributed
cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                   host="127.0.0.1", scheduler_port=0, dashboard_address=None)
print(cluster.scheduler_address, flush=True)
while True:
    time.sleep(60)
"""


@pytest.mark.slow
def test_dask_submitter_and_cluster_owner_sigkilled_leave_nothing(tmp_path):
    """`tbuffer batch --scheduler` SIGKILLed mid-job: within seconds the scheduler has
    forgotten all of its frames (nothing more is rendered for nobody; the cluster's workers
    stay, serving other clients). Then the process owning the LocalCluster is SIGKILLed:
    its nanny and worker processes exit within seconds (they watch their parent)."""
    import distributed
    import psutil
    owner = subprocess.Popen([sys.executable, "-c", CLUSTER], stdout=subprocess.PIPE,
                             stderr=subprocess.DEVNULL, text=True, env=_env())
    batch = None
    try:
        address = owner.stdout.readline().strip()
        assert address.startswith("tcp://127.0.0.1:"), address
        (tmp_path / "job.toml").write_text(textwrap.dedent("""
            scene = "bars"
            output = "d/frame_{index:04d}.exr"
            width = 64
            height = 48
            [sweep]
            time = { start = 10.0, stop = 20.0, count = 400 }
            """))
        batch = subprocess.Popen([sys.executable, "-m", "tbuffer.tools.cli", "batch", "job.toml",
                                  "--scheduler", address, "--connect-timeout", "30", "-q"],
                                 cwd=tmp_path, env=_env(), stdout=subprocess.DEVNULL,
                                 stderr=subprocess.DEVNULL)
        deadline = time.monotonic() + 120
        while len(list((tmp_path / "d").glob("frame_*.exr"))) < 3:
            assert batch.poll() is None and time.monotonic() < deadline, "no frames came"
            time.sleep(0.05)
        workers = descendants(owner.pid)
        assert len(workers) >= 2, "no worker processes to orphan"
        with distributed.Client(address, timeout=30) as client:
            def frame_tasks(dask_scheduler=None):
                return sum(str(k).startswith("tbuffer-frame-") for k in dask_scheduler.tasks)
            assert client.run_on_scheduler(frame_tasks) > 10
            batch.kill()
            batch.wait(timeout=10)
            deadline = time.monotonic() + 10
            while client.run_on_scheduler(frame_tasks) and time.monotonic() < deadline:
                time.sleep(0.1)
            assert client.run_on_scheduler(frame_tasks) == 0, "the dead submitter's frames stayed"
            assert len(client.scheduler_info()["workers"]) == 2
        done = len(list((tmp_path / "d").glob("frame_*.exr")))
        assert 3 <= done < 400
        owner.kill()
        owner.wait(timeout=10)
        gone, alive = psutil.wait_procs(workers, timeout=10)
        for p in alive:
            p.kill()
        assert not alive, [p.cmdline() for p in alive]
    finally:
        for p in (batch, owner):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait()
