"""`tbuffer batch`: job expansion, frames equal to single renders, resume, Dask, kills, bad input.

Jobs are tiny (a few frames of 32x32 .. 64x64) so the file stays well under a minute on two
cores. Every Dask cluster binds to 127.0.0.1 and is closed by the test that started it.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

import tbuffer
from tbuffer.tools.batch_job import expand_job, load_job
from tbuffer.image import read_exr, write_exr
from conftest import frozen_at_frames, run_main

REPO = Path(__file__).resolve().parents[1]


def _env(**extra) -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO)] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
    env.update(extra)
    return env


def write_job(folder: Path, text: str, name: str = "job.toml") -> Path:
    path = folder / name
    path.write_text(textwrap.dedent(text))
    return path


def batch(args, cwd: Path, timeout=120, **env) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "tbuffer.tools.cli", "batch", *map(str, args)],
                          cwd=cwd, env=_env(**env), capture_output=True, text=True,
                          timeout=timeout)


def batch_inprocess(args, capsys) -> tuple[int, str, str]:
    """tbuffer batch ARGS in this process: (exit code, stdout, stderr)."""
    code = run_main("batch", *args)
    out = capsys.readouterr()
    return code, out.out, out.err


def manifest(folder: Path) -> dict:
    return json.loads((folder / "manifest.json").read_text())


def assert_same_image(path: Path, ref):
    img = read_exr(path)
    for name in ("rgb", "t", "z", "prim_id", "obj_id"):
        a, b = getattr(img, name), getattr(ref, name)
        assert a.dtype == b.dtype and a.shape == b.shape, name
        assert np.array_equal(a, b, equal_nan=True), f"{path.name}: channel {name} differs"


# ----------------------------------------------------------------------------- expansion

def test_ranges_lists_zip_and_product(tmp_path):
    job = load_job(write_job(tmp_path, """
        scene = "spheres"
        output = "f_{index:02d}_{time:.1f}.exr"
        [sweep]
        mode = "product"
        beta.fast = { start = 0.0, stop = 0.6, count = 3 }
        time = [4.0, 9.5]
        """))
    frames = expand_job(job)
    assert len(frames) == 6
    # product: the first axis varies slowest; a number is a speed along the frame's direction
    speeds = [f.params["beta"]["fast"] for f in frames]
    assert speeds[0] == [-0.0, 0.0, 0.0] and speeds[5] == pytest.approx([-0.6, 0.0, 0.0])
    assert [f.params["time"] for f in frames] == [4.0, 9.5] * 3
    assert [f.params["beta"]["slow"] for f in frames] == [[0.5, 0.0, 0.0]] * 6   # untouched
    assert frames[3].output.name == "f_03_9.5.exr"
    assert frames[3].scene.camera.time == 9.5
    assert len({f.key for f in frames}) == 6

    job = load_job(write_job(tmp_path, """
        scene = "bars"
        output = "out/{scene}_{index}.png"
        width = 40
        [render]
        ambient = 0.5
        [sweep]
        position = { start = [0.0, 5.0, 0.0], stop = [2.0, 5.0, 1.0], count = 3 }
        look_at = [[0, 0, -14], [0, 0, -15], [1, 0, -14]]
        beta = { start = [0.0, 0.0, 0.0], stop = [0.99, 0.0, 0.0], count = 3 }
        """))
    frames = expand_job(job)
    assert [f.params["position"] for f in frames] == [[0, 5, 0], [1, 5, 0.5], [2, 5, 1]]
    assert frames[2].params["beta"]["bars"] == [0.99, 0.0, 0.0]   # stop included exactly
    assert frames[1].scene.camera.look_at.tolist() == [0, 0, -15]
    assert frames[0].scene.camera.width == 40 and frames[0].scene.render.ambient == 0.5
    assert frames[0].output == tmp_path / "out" / "bars_0.png"

    job = load_job(write_job(tmp_path, 'scene = "bars"\noutput = "one.exr"\n'
                                       '[sweep]\ntime = { start = 3, stop = 9, count = 1 }\n'))
    frames = expand_job(job)
    assert len(frames) == 1 and frames[0].params["time"] == 3.0


def test_leftovers_of_this_job_are_removed_and_nothing_else(tmp_path):
    """A killed run's temporary files (image.atomic_output's names) beside this job's outputs
    go, in both of its folders; the outputs, another file's temporary and other files stay."""
    from tbuffer.image import atomic_output, temporary_of
    from tbuffer.tools.batch import BatchRun
    job = load_job(write_job(tmp_path, """
        scene = "bars"
        output = "{scene}_{index}/f_{index:02d}.exr"
        width = 8
        height = 8
        [sweep]
        time = { start = 3, stop = 9, count = 12 }
        """))
    frames = expand_job(job)
    stale, kept = [], []
    for f in frames:
        f.output.parent.mkdir(exist_ok=True)
        f.output.write_bytes(b"done")
        kept.append(f.output)
        try:
            with atomic_output(f.output) as tmp:     # the name a real write gives
                assert temporary_of(tmp.name) == f.output.name
                stale.append(tmp)
                raise InterruptedError               # (the write fails: tmp is deleted)
        except InterruptedError:
            pass
        stale[-1].write_bytes(b"partial")            # ... as a killed run leaves it
    folder = frames[0].output.parent
    for name in (".f_00.exr.txt", ".f_99.exr.abcd1234.part.exr", "f_00.exr.abcd1234.part.exr",
                 ".f_00.exr.abcd1234.part.png", ".f_00.exr.part.exr", "notes.txt"):
        (folder / name).write_bytes(b"other")
        kept.append(folder / name)
    (folder / ".f_00.exr.a1b2c3d4.part.exr").mkdir()          # a folder of that name: not ours
    kept.append(folder / ".f_00.exr.a1b2c3d4.part.exr")
    assert BatchRun(job, frames).remove_leftovers() == len(stale) == 12
    assert not any(p.exists() for p in stale)
    assert all(p.exists() for p in kept) and frames[0].output.read_bytes() == b"done"


# ----------------------------------------------------------------------------- rendering

@pytest.mark.slow
def test_frames_equal_single_renders(tmp_path, renderer):
    job = write_job(tmp_path, """
        scene = "bars"
        output = "frames/frame_{index:04d}.exr"
        width = 48
        height = 32
        [render]
        ambient = 0.3
        [sweep]
        mode = "product"
        time = [12.0, 15.0]
        beta = { start = [0.0, 0.0, 0.0], stop = [0.99, 0.0, 0.0], count = 2 }
        """)
    r = batch([job, "--workers", "2", "--video", "sweep.gif", "--fps", "10"], tmp_path)
    assert r.returncode == 0, r.stderr
    frames = tmp_path / "frames"
    m = manifest(frames)
    assert m["status"] == "done" and m["summary"]["rendered"] == 4
    assert len({e["worker"] for e in m["frames"]}) >= 1
    for i, (beta, t) in enumerate([(0.0, 12.0), (0.99, 12.0), (0.0, 15.0), (0.99, 15.0)]):
        scene = tbuffer.load_scene("bars", width=48, height=32, beta=(beta, 0, 0), time=t)
        scene.render.ambient = 0.3
        assert_same_image(frames / f"frame_{i:04d}.exr", renderer.render(scene))
        e = m["frames"][i]
        assert e["index"] == i and e["status"] == "rendered" and e["renderer"] == "tbuffer"
        assert e["params"]["time"] == t and e["params"]["beta"]["bars"] == [beta, 0.0, 0.0]
        assert e["seconds"] > 0 and e["device"] == renderer.device_name
    import imageio.v3 as iio
    gif = iio.imread(tmp_path / "sweep.gif", index=None)   # (identical frames would merge)
    assert gif.shape[:3] == (4, 32, 48)


@pytest.mark.slow
def test_camera_path_and_per_frame_beta_equal_single_renders(tmp_path, renderer, capsys):
    job = write_job(tmp_path, """
        scene = "spheres"
        output = "cam/{index}.exr"
        width = 32
        height = 32
        [sweep]
        beta.fast = [[-0.5, 0.0, 0.0], [0.0, 0.3, 0.0]]
        position = { start = [0.0, 0.0, 0.0], stop = [0.5, 0.25, 0.0], count = 2 }
        look_at = [[0.0, 0.0, -1.0], [0.2, 0.0, -1.0]]
        """)
    code, _, err = batch_inprocess([job, "--workers", "1", "--video", tmp_path / "cam.mp4",
                                    "--fps", "5"], capsys)
    assert code == 0, err
    for i, (b, p, la) in enumerate([([-0.5, 0, 0], [0, 0, 0], [0, 0, -1]),
                                    ([0, 0.3, 0], [0.5, 0.25, 0], [0.2, 0, -1])]):
        scene = tbuffer.load_scene("spheres", width=32, height=32)
        scene.frames[scene.frame_index("fast")].beta = np.array(b, float)
        scene.camera.position, scene.camera.look_at = np.array(p, float), np.array(la, float)
        assert_same_image(tmp_path / "cam" / f"{i}.exr", renderer.render(scene))
    import imageio.v2 as iio2
    with iio2.get_reader(tmp_path / "cam.mp4") as rd:
        assert rd.count_frames() == 2


@pytest.mark.slow
def test_raytrace_frames_equal_single_renders(tmp_path, tracer, capsys):
    job = write_job(tmp_path, """
        scene = "spheres"
        renderer = "raytrace"
        output = "rt/{index}.exr"
        width = 32
        height = 24
        [sweep]
        time = [9.0, 11.0]
        beta.slow = [0.3, 0.7]
        """)
    # in this process, one worker (a worker process costs ~1 CPU-second to start): the
    # frames' renderer is the claim; the CLI process and two workers are
    # test_frames_equal_single_renders' case
    code, _, err = batch_inprocess([job, "--workers", "1"], capsys)
    assert code == 0, err
    m = manifest(tmp_path / "rt")
    assert [e["renderer"] for e in m["frames"]] == ["raytrace"] * 2
    assert all("Embree" in e["device"] for e in m["frames"])
    for i, (t, speed) in enumerate([(9.0, 0.3), (11.0, 0.7)]):
        scene = tbuffer.load_scene("spheres", width=32, height=24, time=t)
        scene.frames[scene.frame_index("slow")].beta = np.array([speed, 0.0, 0.0])
        assert_same_image(tmp_path / "rt" / f"{i}.exr", tracer.render(scene))


@pytest.mark.slow
def test_failing_frame_reported_rest_rendered(tmp_path):
    # frame 1 puts the camera inside the sphere at rest: that frame fails, the others render
    job = write_job(tmp_path, """
        scene = "spheres"
        output = "f/{index}.png"
        width = 32
        height = 32
        [sweep]
        position = [[0.0, 0.0, 0.0], [0.0, -2.2, -10.0], [0.0, 0.0, 1.0]]
        """)
    # one worker (each worker process costs ~1 CPU-second to start): it goes on after the
    # failed frame; frames on two workers are test_frames_equal_single_renders' case
    r = batch([job, "--workers", "1"], tmp_path)
    assert r.returncode == 1, r.stderr
    assert "frame 1" in r.stderr and "inside object" in r.stderr and "1 failed" in r.stderr
    assert sorted(p.name for p in (tmp_path / "f").glob("*.png")) == ["0.png", "2.png"]
    m = manifest(tmp_path / "f")
    assert [e["status"] for e in m["frames"]] == ["rendered", "failed", "rendered"]
    assert "inside object" in m["frames"][1]["error"] and m["status"] == "failed"


@pytest.mark.slow
def test_resume_renders_only_missing(tmp_path, capsys):
    job = write_job(tmp_path, """
        scene = "teapot"
        output = "fly/f_{index:03d}.exr"
        width = 48
        height = 32
        [sweep]
        time = { start = 6.0, stop = 18.0, count = 5 }
        """)
    # one worker a run, in this process: resuming depends neither on how many render (a
    # worker process costs ~1 CPU-second to start) nor on the CLI's own process (an
    # interrupted run's resume in a real one: test_sigkill_of_the_batch_process_...)
    code, _, err = batch_inprocess([job, "--workers", "1"], capsys)
    assert code == 0, err
    fly = tmp_path / "fly"
    outs = [fly / f"f_{i:03d}.exr" for i in range(5)]
    before = {p: (p.stat().st_ino, p.stat().st_mtime_ns) for p in outs}
    ref2 = read_exr(outs[2])
    outs[1].unlink()                                          # missing
    outs[2].write_bytes(outs[2].read_bytes()[:300])            # truncated: incomplete
    leftover = fly / ".f_004.exr.abcd1234.part.exr"           # a killed run's temporary file
    leftover.write_bytes(b"partial")

    code, out, _ = batch_inprocess([job, "--dry-run"], capsys)
    assert code == 0 and "5 frames, 2 to render, 3 already done" in out
    assert "incomplete" in out

    time.sleep(0.01)
    code, _, err = batch_inprocess([job, "--workers", "1"], capsys)
    assert code == 0, err
    m = manifest(fly)
    assert [e["status"] for e in m["frames"]] == ["existing", "rendered", "rendered",
                                                   "existing", "existing"]
    assert m["summary"] == {"frames": 5, "rendered": 2, "existing": 3, "failed": 0, "pending": 0}
    for i in (0, 3, 4):                                        # untouched
        assert (outs[i].stat().st_ino, outs[i].stat().st_mtime_ns) == before[outs[i]]
    assert_same_image(outs[2], ref2)
    assert read_exr(outs[1]).width == 48
    assert not leftover.exists()
    assert m["frames"][0]["device"]                            # carried over from the first run

    # a changed job re-renders its frames instead of trusting the old files
    job.write_text(job.read_text() + "[render]\nambient = 0.4\n")
    code, out, _ = batch_inprocess([job, "--dry-run"], capsys)
    assert code == 0 and "5 frames, 5 to render" in out and "job changed" in out
    assert all((p.stat().st_ino, p.stat().st_mtime_ns) == before[p] for p in (outs[0], outs[3]))


@pytest.mark.slow
def test_local_worker_crash_is_retried(tmp_path, monkeypatch, capsys):
    """One worker, in this process (its pool is the claim, not the CLI's process): frame 1's
    worker process dies once, the pool is rebuilt and frame 1 is tried again. (Two workers
    and a death between wait and submit: test_pool_broken_between_wait_and_submit_...)"""
    job = write_job(tmp_path, """
        scene = "bars"
        output = "c/{index}.exr"
        width = 32
        height = 32
        [sweep]
        time = [13.0, 14.0, 15.0]
        """)
    marker = tmp_path / "crashed"
    monkeypatch.setenv("TBUFFER_BATCH_FAULT", f"crash:1:{marker}")   # (the workers inherit it)
    code, _, err = batch_inprocess([job, "--workers", "1"], capsys)
    assert code == 0, err
    assert marker.exists()                                     # the worker really died once
    m = manifest(tmp_path / "c")
    assert [e["status"] for e in m["frames"]] == ["rendered"] * 3
    assert m["frames"][1]["attempts"] == 2
    assert all(read_exr(tmp_path / "c" / f"{i}.exr").width == 32 for i in range(3))


@pytest.mark.slow
def test_dask_cluster_renders_job(tmp_path, monkeypatch, renderer, capsys):
    """The submitter in this process (the cluster's frames are the claim; a real submitter
    process SIGKILLed: tests/test_orphans.py)."""
    import distributed   # (a dependency; imported here because it is slow to import)
    job = write_job(tmp_path, """
        scene = "bars"
        output = "dask/{index}.exr"
        width = 32
        height = 32
        [sweep]
        beta = { start = 0.0, stop = 0.9, count = 3 }
        """)
    marker = tmp_path / "crashed"
    # The worker processes inherit this environment: our tbuffer, and one crash on frame 1
    # (the nanny restarts the worker and the scheduler gives it the frame again).
    monkeypatch.setenv("PYTHONPATH", _env()["PYTHONPATH"])
    monkeypatch.setenv("TBUFFER_BATCH_FAULT", f"crash:1:{marker}")
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", scheduler_port=0,
                                  dashboard_address="127.0.0.1:0",
                                  worker_dashboard_address="127.0.0.1:0") as cluster:
        address = cluster.scheduler_address
        assert address.startswith("tcp://127.0.0.1:")
        code, _, err = batch_inprocess([job, "--scheduler", address, "--connect-timeout", "20",
                                        "-q"], capsys)
    assert code == 0, err
    assert marker.exists()
    m = manifest(tmp_path / "dask")
    assert m["executor"].startswith(f"dask {address}")
    assert [e["status"] for e in m["frames"]] == ["rendered"] * 3
    for i, speed in enumerate([0.0, 0.45, 0.9]):
        scene = tbuffer.load_scene("bars", width=32, height=32, beta=(speed, 0, 0))
        assert_same_image(tmp_path / "dask" / f"{i}.exr", renderer.render(scene))


def long_job(tmp_path: Path, folder: str, count: int) -> Path:
    """A job of `count` small bars frames into tmp_path/folder: long enough to kill."""
    return write_job(tmp_path, f"""
        scene = "bars"
        output = "{folder}/frame_{{index:04d}}.exr"
        width = 64
        height = 48
        [sweep]
        time = {{ start = 10.0, stop = 20.0, count = {count} }}
        """)


def start_batch(job: Path, cwd: Path, **popen) -> subprocess.Popen:
    """`tbuffer batch JOB --workers 2 -q` in the background, its output discarded."""
    return subprocess.Popen([sys.executable, "-m", "tbuffer.tools.cli", "batch", str(job),
                             "--workers", "2", "-q"], cwd=cwd, env=_env(),
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, **popen)


@pytest.mark.slow
def test_killed_run_leaves_no_partial_file(tmp_path, capsys):
    job = long_job(tmp_path, "k", 400)
    proc = start_batch(job, tmp_path, start_new_session=True)
    folder = tmp_path / "k"
    try:
        frozen_at_frames(proc, folder, 5)
        assert proc.poll() is None, "the job ended before it could be killed"
    finally:
        try:
            os.killpg(proc.pid, signal.SIGKILL)   # the job and its worker processes, mid-write
        except ProcessLookupError:
            pass
        proc.wait(timeout=30)
    time.sleep(0.2)
    finals = {f"frame_{i:04d}.exr" for i in range(400)}
    names = [p.name for p in folder.iterdir()]
    done = [n for n in names if n in finals]
    assert 5 <= len(done) < 400
    for n in done:                                       # every final name is a whole frame
        img = read_exr(folder / n)
        assert (img.height, img.width) == (48, 64)
        assert {"R", "G", "B", "T", "Z", "ID", "OBJ"} <= set(img.info["channels"])
    for n in names:                                      # anything else is clearly temporary
        assert n in finals or n == "manifest.json" or (n.startswith(".") and ".part" in n), n
    code, out, _ = batch_inprocess([job, "--dry-run"], capsys)
    assert code == 0 and f"400 frames, {400 - len(done)} to render, {len(done)} already done" in out


@pytest.mark.slow
def test_sigkill_of_the_batch_process_leaves_no_workers_and_the_next_run_says_so(tmp_path,
                                                                                 capsys):
    """A real SIGKILL of the batch process alone (not its group): its worker processes and
    multiprocessing's resource tracker exit within seconds, and the next run of the same
    command says it resumes an interrupted job, then finishes it. 60 frames: the job is
    frozen (frozen_at_frames) once 3 are on disk, so it cannot end before the kill, and the
    resuming run renders the rest (the claim does not grow with their number)."""
    import psutil
    job = long_job(tmp_path, "o", 60)
    proc = start_batch(job, tmp_path, start_new_session=True)
    parent = psutil.Process(proc.pid)
    try:
        frozen_at_frames(proc, tmp_path / "o", 3)
        children = parent.children(recursive=True)
        assert proc.poll() is None and len(children) >= 2, "no worker pool to orphan"
    finally:
        proc.kill()
        proc.wait(timeout=30)
        try:
            os.killpg(proc.pid, signal.SIGCONT)   # its orphans wake to their parent's death
        except ProcessLookupError:
            pass
    gone, alive = psutil.wait_procs(children, timeout=10)
    for p in alive:
        p.kill()
    assert not alive, [p.cmdline() for p in alive]
    assert manifest(tmp_path / "o")["status"] == "running"
    r = batch([job, "--workers", "2", "-q"], tmp_path, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "resuming an interrupted job: the run started at" in r.stderr
    m = manifest(tmp_path / "o")
    assert m["status"] == "done" and m["summary"]["pending"] == 0
    code, _, err = batch_inprocess([job, "-q"], capsys)   # a finished job is not "interrupted"
    assert code == 0 and "interrupted" not in err


# ----------------------------------------------------------------------------- overlapped writes

def exr_compression_of(path: Path) -> str:
    import OpenEXR
    with OpenEXR.File(str(path)) as f:
        return str(f.header()["compression"])


@pytest.mark.slow
def test_overlapped_writes_equal_sequential_ones_and_single_renders(tmp_path, renderer,
                                                                    capsys):
    # One worker with 3 writer threads (groups of 2 frames: writes overlap the next renders)
    # against writes in the render's own thread: the same files, bit for bit, every frame.
    for name in ("overlap", "sequential"):
        write_job(tmp_path, f"""
            scene = "bars"
            output = "{name}/{{index:02d}}.exr"
            width = 40
            height = 24
            [sweep]
            time = {{ start = 12.0, stop = 16.0, count = 9 }}
            """, f"{name}.toml")
    # (in this process: the worker processes' writes are the claim, not the CLI's process)
    for name, writers in (("overlap", 3), ("sequential", 0)):
        code, _, err = batch_inprocess([tmp_path / f"{name}.toml", "--workers", "1",
                                        "--writers", writers, "-q"], capsys)
        assert code == 0, err
    assert manifest(tmp_path / "overlap")["executor"] == \
        "local pool, 1 worker process, 3 writer threads each"
    for i in range(9):
        a, b = read_exr(tmp_path / "overlap" / f"{i:02d}.exr"), \
            read_exr(tmp_path / "sequential" / f"{i:02d}.exr")
        assert a.info["channels"] == ["B", "D", "G", "ID", "OBJ", "R", "T", "Z"]
        assert a.info["batch"]["index"] == i
        for name in ("rgb", "t", "z", "prim_id", "obj_id"):
            assert np.array_equal(getattr(a, name), getattr(b, name), equal_nan=True), (i, name)
        assert np.array_equal(a.extra["D"], b.extra["D"])
    frames = expand_job(load_job(tmp_path / "overlap.toml"))
    for i in (0, 8):
        assert_same_image(tmp_path / "overlap" / f"{i:02d}.exr", renderer.render(frames[i].scene))
    assert exr_compression_of(tmp_path / "overlap" / "00.exr") == "Compression.ZSTD_COMPRESSION"
    assert manifest(tmp_path / "overlap")["encoder"] == "EXR, zstd level 1 in 8-row strips"
    assert [e["status"] for e in manifest(tmp_path / "overlap")["frames"]] == ["rendered"] * 9
    assert not list(tmp_path.rglob("*.part*"))                 # every write renamed into place


@pytest.mark.slow
def test_png_frames_are_the_preview_and_compression_is_chosen(tmp_path, renderer, capsys):
    """In this process, one worker a run (a worker process costs ~1 CPU-second to start): the
    frames' encoding and the options' precedence are the claim, not the CLI's process."""
    from tbuffer.image import png_deflate, preview_rgb8
    from PIL import Image as PILImage
    for level in (0, 9):
        write_job(tmp_path, f"""
            scene = "bars"
            output = "png{level}/{{index}}.png"
            width = 40
            height = 24
            exr_compression = "piz"
            png_compression = {level}
            exposure = 0.5
            [sweep]
            time = [12.0, 15.0]
            """, f"png{level}.toml")
        code, _, err = batch_inprocess([tmp_path / f"png{level}.toml", "--workers", "1", "-q"],
                                       capsys)
        assert code == 0, err
    frames = expand_job(load_job(tmp_path / "png0.toml"))
    for i, f in enumerate(frames):
        expected = preview_rgb8(renderer.render(f.scene).rgb, 0.5)
        for level in (0, 9):
            with PILImage.open(tmp_path / f"png{level}" / f"{i}.png") as im:
                assert np.array_equal(np.asarray(im.convert("RGB")), expected)
    assert (tmp_path / "png0" / "0.png").stat().st_size > (tmp_path / "png9" / "0.png").stat().st_size
    assert manifest(tmp_path / "png9")["encoder"] == f"PNG, {png_deflate()[0]} level 9"
    # an option on the command line wins over the job's
    code, _, err = batch_inprocess([tmp_path / "png0.toml", "--workers", "1", "--force", "-q",
                                    "--png-compression", "9"], capsys)
    assert code == 0, err
    assert (tmp_path / "png0" / "0.png").read_bytes() == (tmp_path / "png9" / "0.png").read_bytes()


def test_exr_compression_choices(tmp_path, renderer):
    from tbuffer.image import EXR_COMPRESSIONS
    img = renderer.render(tbuffer.load_scene("bars", width=24, height=16))
    for name in EXR_COMPRESSIONS:                   # all lossless: the same pixels back
        path = img.save(tmp_path / f"{name}.exr", exr_compression=name)
        back = read_exr(path)
        assert exr_compression_of(path) == f"Compression.{'NO' if name == 'none' else name.upper()}_COMPRESSION"
        for ch in ("rgb", "t", "z", "prim_id", "obj_id"):
            assert np.array_equal(getattr(back, ch), getattr(img, ch), equal_nan=True), (name, ch)
        # rgb goes to OpenEXR as one RGB plane (Image.exr_planes): the file of three copies
        write_exr(tmp_path / f"{name}.planes.exr", img.channels(), img.info, name)
        assert path.read_bytes() == (tmp_path / f"{name}.planes.exr").read_bytes(), name
    assert exr_compression_of(img.save(tmp_path / "default.exr")) == "Compression.ZIP_COMPRESSION"
    with pytest.raises(tbuffer.TBufferError, match="unknown EXR compression 'pxr24'"):
        img.save(tmp_path / "lossy.exr", exr_compression="pxr24")
    assert not (tmp_path / "lossy.exr").exists()


def test_zstd_exrs_are_written_at_the_chosen_level_in_strips(tmp_path, renderer):
    import ctypes
    import OpenEXR
    from tbuffer.image import EXR_ZSTD_LEVEL, EXR_ZSTD_STRIP, exr_zstd_level
    img = renderer.render(tbuffer.load_scene("teapot", width=96, height=64))
    fast = img.save(tmp_path / "fast.exr", exr_compression="zstd")
    assert exr_zstd_level() == EXR_ZSTD_LEVEL == 1
    # the level is in effect: the library's own setter at 19 gives a smaller file, and
    # exr_zstd_level (once a process) leaves it there
    lib = ctypes.CDLL(OpenEXR.__file__)
    lib.exr_set_default_zstd_compression_level(19)
    try:
        small = img.save(tmp_path / "small.exr", exr_compression="zstd")
    finally:
        lib.exr_set_default_zstd_compression_level(EXR_ZSTD_LEVEL)
    assert small.stat().st_size < 0.95 * fast.stat().st_size
    for path in (fast, small):
        assert exr_compression_of(path) == "Compression.ZSTD_COMPRESSION"
        with OpenEXR.File(str(path)) as f:                 # strips: tiles as wide as the image
            header = f.header()
            assert str(header["type"]) == "Storage.tiledimage"
            assert (header["tiles"].xSize, header["tiles"].ySize) == (96, EXR_ZSTD_STRIP)
        back = read_exr(path)
        for ch in ("rgb", "t", "z", "prim_id", "obj_id"):
            assert np.array_equal(getattr(back, ch), getattr(img, ch), equal_nan=True), ch
        assert back.extra.keys() == img.extra.keys()
        assert all(np.array_equal(back.extra[k], v) for k, v in img.extra.items())
    cut = tmp_path / "cut.exr"                # a strip file cut short is corrupt (resume)
    cut.write_bytes(fast.read_bytes()[:fast.stat().st_size * 2 // 3])
    with pytest.raises(tbuffer.TBufferError, match="truncated or corrupt"):
        read_exr(cut)


def test_manifest_names_the_encoder(tmp_path):
    from tbuffer.image import png_deflate
    from tbuffer.tools.batch import encoder_description
    deflate = png_deflate()[0]                               # zlib-ng, else zlib
    cases = {'output = "o/{index}.exr"': "EXR, zstd level 1 in 8-row strips",
             'output = "o/{index}.exr"\nexr_compression = "piz"': "EXR, piz",
             'output = "o/{index}.png"': f"PNG, {deflate} level 1",
             'output = "o/{index}.png"\npng_compression = 6': f"PNG, {deflate} level 6"}
    for text, expected in cases.items():
        job = load_job(write_job(tmp_path, f'scene = "bars"\n{text}\n'))
        assert encoder_description(job) == expected


def test_a_failed_overlapped_write_is_reported_and_the_others_written(tmp_path, renderer):
    # The worker's own loop, in this process: frame 2's folder is gone when its write comes.
    from tbuffer.tools.batch import BatchRun, render_frames
    job = load_job(write_job(tmp_path, """
        scene = "bars"
        output = "w/{index}/f.exr"
        width = 24
        height = 16
        [sweep]
        time = [12.0, 13.0, 14.0, 15.0]
        """))
    frames = expand_job(job)
    for f in frames:
        if f.index != 2:
            f.output.parent.mkdir(parents=True)
    results = render_frames(BatchRun(job, frames).tasks(None, None, writers=2))
    assert [r["index"] for r in results] == [0, 1, 2, 3]
    assert [r["status"] for r in results] == ["rendered", "rendered", "failed", "rendered"]
    assert results[2]["error"] == (f"cannot write {frames[2].output}: {frames[2].output}: "
                                   f"folder {frames[2].output.parent} does not exist")
    for f in frames:
        if f.index != 2:
            assert_same_image(f.output, renderer.render(f.scene))
    assert sorted(p.name for p in (tmp_path / "w").rglob("*") if p.is_file()) == ["f.exr"] * 3


# ----------------------------------------------------------------------------- bad input

BAD_JOBS = {
    "missing scene file": ('scene = "nowhere.toml"\noutput = "o/{index}.exr"\n', "not found"),
    "unknown scene name": ('scene = "warpdrive"\noutput = "o/{index}.exr"\n', "not a built-in"),
    "two frames one file": ('scene = "bars"\noutput = "o/frame.exr"\n[sweep]\ntime = [1.0, 2.0]\n',
                            "maps frames 0 and 1 to the same file"),
    "unknown placeholder": ('scene = "bars"\noutput = "o/{frame}.exr"\n', "unknown placeholder {frame}"),
    "positional placeholder": ('scene = "bars"\noutput = "o/{}.exr"\n', "unknown placeholder {}"),
    "bad format spec": ('scene = "bars"\noutput = "o/{index:q}.exr"\n', "output pattern"),
    "bad suffix": ('scene = "bars"\noutput = "o/{index}.jpg"\n', "must end in .exr"),
    "zero count": ('scene = "bars"\noutput = "o/{index}.exr"\n[sweep]\n'
                   'time = { start = 0.0, stop = 1.0, count = 0 }\n', "count must be a positive integer"),
    "negative count": ('scene = "bars"\noutput = "o/{index}.exr"\n[sweep]\n'
                       'time = { start = 0.0, stop = 1.0, count = -3 }\n', "positive integer"),
    "zip lengths": ('scene = "bars"\noutput = "o/{index}.exr"\n[sweep]\ntime = [1.0, 2.0, 3.0]\n'
                    'beta = { start = 0.1, stop = 0.5, count = 2 }\n', "needs equal lengths"),
    "faster than light": ('scene = "bars"\noutput = "o/{index}.exr"\n[sweep]\n'
                          'beta = { start = [0.5, 0.0, 0.0], stop = [1.0, 0.0, 0.0], count = 3 }\n',
                          "frame 2: sweep.beta"),
    "unknown frame": ('scene = "bars"\noutput = "o/{index}.exr"\n[sweep]\nbeta.ship = [0.5]\n',
                      "no moving frame 'ship'"),
    "unknown sweep key": ('scene = "bars"\noutput = "o/{index}.exr"\n[sweep]\nfov = [40.0]\n',
                          "unknown sweep key 'fov'"),
    "unknown renderer": ('scene = "bars"\nrenderer = "povray"\noutput = "o/{index}.exr"\n',
                         "renderer = 'povray'"),
    "bad render setting": ('scene = "bars"\noutput = "o/{index}.exr"\n[render]\nshading = "phong"\n',
                           "render.shading"),
    "lossy exr compression": ('scene = "bars"\noutput = "o/{index}.exr"\nexr_compression = "b44"\n',
                              "exr_compression = 'b44' is not one of none, rle, zips, zip, piz, zstd"),
}


@pytest.mark.parametrize("case", sorted(BAD_JOBS))
def test_bad_job_one_message_no_frames(tmp_path, capsys, case):
    text, expected = BAD_JOBS[case]
    job = write_job(tmp_path, text)
    code, out, err = batch_inprocess([job], capsys)
    assert code == 2
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert expected in lines[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["job.toml"]   # nothing written


@pytest.mark.slow
def test_unreachable_scheduler_fails_fast(tmp_path, capsys):
    import socket
    with socket.socket() as s:                     # a loopback port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    job = write_job(tmp_path, 'scene = "bars"\noutput = "o/{index}.exr"\nwidth = 32\nheight = 32\n')
    t0 = time.monotonic()
    code, out, err = batch_inprocess([job, "--scheduler", f"tcp://127.0.0.1:{port}",
                                      "--connect-timeout", "1"], capsys)
    assert time.monotonic() - t0 < 15
    assert code == 2
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and f"cannot reach the Dask scheduler at tcp://127.0.0.1:{port}" in lines[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["job.toml"]


def test_bad_options(tmp_path, capsys):
    job = write_job(tmp_path, 'scene = "bars"\noutput = "o/{index}.exr"\n')
    for args, expected in [(["--workers", "0"], "--workers must be at least 1"),
                           (["--workers", "2", "--scheduler", "tcp://127.0.0.1:1"], "--workers is for"),
                           (["--video", "x.avi2"], "--video"),
                           (["--exr-compression", "dwaa"],
                            "Invalid value for '--exr-compression': 'dwaa' is not one of"),
                           (["--png-compression", "12"], "Invalid value for '--png-compression'"),
                           (["--device", "no-such-device-xyz"], "no OpenCL device matches")]:
        code, _, err = batch_inprocess([job, *args], capsys)
        assert code == 2 and expected in err
    code, _, err = batch_inprocess([tmp_path / "nojob.toml"], capsys)
    assert code == 2 and "no such job file" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["job.toml"]


def test_pool_broken_between_wait_and_submit_loses_no_frame(monkeypatch):
    """The race behind a rare failure of test_local_worker_crash_is_retried under load: frame 0
    finishes, wait() returns it, and frame 1's worker dies before frame 2 is submitted. The
    pool marks itself broken as soon as it notices, so that submit raises BrokenProcessPool
    (and only then do the futures it held fail). Played here in order with a stand-in pool."""
    import concurrent.futures as cf
    from concurrent.futures.process import BrokenProcessPool
    from tbuffer.tools.batch import LocalPool

    pools = []

    class DyingPool:
        def __init__(self, workers, **kwargs):
            self.held = []
            pools.append(self)

        def submit(self, fn, group):
            (task,) = group                            # 3 frames, 2 workers: one per group
            first = len(pools) == 1
            if first and task["index"] == 2:          # frame 1's worker has just died
                for f in self.held:
                    f.set_exception(BrokenProcessPool("a child process terminated abruptly"))
                raise BrokenProcessPool("a child process terminated abruptly")
            f = cf.Future()
            if first and task["index"] == 1:
                self.held.append(f)                    # still running when its worker dies
            else:
                f.set_result([{"index": task["index"], "status": "rendered"}])
            return f

        def shutdown(self, wait=True, cancel_futures=False):
            pass

    monkeypatch.setattr(cf, "ProcessPoolExecutor", DyingPool)
    results = []
    LocalPool(2).run([{"index": i} for i in range(3)], lambda r: results.append(r) or False)
    assert sorted((r["index"], r["status"], r["attempts"]) for r in results) == [
        (0, "rendered", 1), (1, "rendered", 2), (2, "rendered", 1)]
    assert len(pools) == 2
