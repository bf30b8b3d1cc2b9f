"""`tbuffer batch JOB.toml`: render a job's frames on a local process pool or a Dask cluster.

Frames are independent tasks. A worker (a pool process, or a Dask worker process) builds its
renderer once and reuses it for every frame it gets. Local pool workers write their frames
themselves; Dask workers send the Image back and this process writes it, so a cluster needs
no shared file system. Every file is written to a temporary name and renamed, so no partial
file ever carries a final name. This process keeps the progress bar and `manifest.json`.

Resume: a frame whose output exists, reads back with the expected size and channels, and
was rendered with the same parameters (the frame key in the EXR header and the manifest) is
skipped. A frame that fails is reported and the others go on; the exit code is 1 at the end
if any failed. A job that is wrong as a whole (bad file, missing scene, bad pattern,
unreachable scheduler) fails before anything is written, with one line and exit code 2.
"""
from __future__ import annotations

import json
import math
import os
import socket
import sys
import threading
import time
import uuid
from collections import Counter, deque
from concurrent.futures import ThreadPoolExecutor
from datetime import datetime, timezone
from pathlib import Path

import click

from .batch_job import (FrameSpec, Job, JobError, check_exr_compression, expand_job, load_job,
                        output_state)
from ..image import EXR_COMPRESSIONS, EXR_ZSTD_STRIP, exr_zstd_level, png_deflate, temporary_of
from ..errors import TBufferError

MANIFEST = "manifest.json"
VIDEO_SUFFIXES = (".mp4", ".mov", ".mkv", ".webm", ".avi", ".gif")
LOCAL_ATTEMPTS = 3            # a frame whose worker process dies is tried this many times
MANIFEST_INTERVAL = 2.0       # seconds between manifest rewrites while running
GROUP_FRAMES = 8              # frames a local worker gets at once (their writes overlap)
FAULT_ENV = "TBUFFER_BATCH_FAULT"   # tests only: "crash:INDEX:MARKER" kills the worker once

# --------------------------------------------------------------------------- worker side

_renderers: dict = {}
_render_lock = threading.Lock()   # one renderer per process; Dask threads take turns


def _one_line(e: BaseException) -> str:
    text = " ".join(str(e).split())
    return f"{type(e).__name__}: {text}" if not isinstance(e, TBufferError) else text


def _renderer(kind: str, device: str | None, threads: int | None):
    key = (kind, device, threads)
    if key not in _renderers:
        if kind == "tbuffer":
            from ..pipeline.renderer import Renderer
            r = Renderer(device=device)
            r.batch_device = r.device_name
        elif kind == "opengl":                      # the T-Buffer through OpenGL
            from ..opengl import GLRenderer
            r = GLRenderer()
        else:
            from raytrace_ref import RayTracer
            r = RayTracer(threads=threads) if threads else RayTracer()
            r.batch_device = getattr(r, "device_name", "Embree (CPU)")
        _renderers[key] = r
    return _renderers[key]


_worker_names: dict[int, str] = {}


def _worker_name() -> str:
    """HOST:PID of this worker process, looked up once per process (not once per frame:
    gethostname lets go of the GIL, and a writer thread holding it then delays the next
    render by up to a switch interval)."""
    pid = os.getpid()
    if pid not in _worker_names:
        _worker_names[pid] = f"{socket.gethostname()}:{pid}"
    return _worker_names[pid]


def _maybe_fault(index: int):
    spec = os.environ.get(FAULT_ENV)
    if not spec:
        return
    kind, target, marker = spec.split(":", 2)
    if kind == "crash" and int(target) == index and not os.path.exists(marker):
        Path(marker).write_text(f"{os.getpid()}\n")
        os._exit(17)


def save_frame(img, task: dict) -> None:
    """Write a rendered frame to its output (temporary name + rename), tagged with its key."""
    img.info["batch"] = {"job": task["job"], "index": task["index"], "key": task["key"]}
    out = Path(task["output"])
    img.save(out, exposure=task.get("exposure", 0.0), tonemap=task.get("tonemap", "clip"),
             exr_compression=task["exr_compression"], png_compression=task["png_compression"])


def device_previews(renderer: str, output: str) -> bool:
    """Whether the device makes the 8-bit previews of a job's frames with them: PNG outputs
    of the T-Buffer (Renderer.render(preview=...): the writer then only filters and
    deflates)."""
    return renderer == "tbuffer" and output.lower().endswith(".png")


def device_preview(task: dict) -> tuple | None:
    """The (exposure, tonemap) of the preview that the device makes with a task's frame
    (device_previews), else None."""
    if device_previews(task["renderer"], task["output"]):
        return task["exposure"], task["tonemap"]
    return None


def _render(task: dict) -> tuple[dict, object]:
    """(the frame's result, its Image or None) in this worker process. Never raises for a
    render error: the result says 'failed' with the message, and 'fatal' when the renderer
    itself cannot start."""
    index = task["index"]
    result = {"index": index, "worker": _worker_name()}
    with _render_lock:
        t0 = time.perf_counter()
        try:
            renderer = _renderer(task["renderer"], task.get("device"), task.get("threads"))
        except Exception as e:
            return result | {"status": "failed", "fatal": True,
                             "error": f"cannot start the {task['renderer']} renderer: "
                                      f"{_one_line(e)}"}, None
        setup = time.perf_counter() - t0
        _maybe_fault(index)
        t1 = time.perf_counter()
        try:
            preview = device_preview(task)
            img = (renderer.render(task["scene"], preview=preview) if preview
                   else renderer.render(task["scene"]))
        except Exception as e:
            return result | {"status": "failed", "error": _one_line(e),
                             "seconds": time.perf_counter() - t1,
                             "device": renderer.batch_device}, None
        seconds = time.perf_counter() - t1
    result |= {"status": "rendered", "seconds": seconds,
               "device": img.info.get("device", renderer.batch_device)}
    if setup > 0.01:
        result["setup_seconds"] = setup
    return result, img


def render_frame(task: dict) -> dict:
    """Render one frame on a Dask worker: the Image goes back in the result (this process
    writes it: a cluster needs no shared file system). Never raises for a render error."""
    result, img = _render(task)
    if img is not None:
        result["image"] = img
    return result


_writers: ThreadPoolExecutor | None = None      # a local pool worker's writer threads
WRITER_THREAD = "batch-write"                   # their names (the OS's too, on Linux)


def _name_os_thread() -> None:
    """Give this thread its Python name at the OS level too (Linux: what top -H shows, and
    /proc/PID/task/TID/comm, by which bench/batch_rate.py tells writers' CPU time from the
    renderer's); Python 3.11 names only its own Thread objects."""
    if sys.platform.startswith("linux"):
        import ctypes
        PR_SET_NAME = 15
        name = threading.current_thread().name.encode()[:15]     # the kernel keeps 15 bytes
        ctypes.CDLL(None).prctl(PR_SET_NAME, ctypes.c_char_p(name), 0, 0, 0)


def render_frames(tasks: list[dict]) -> list[dict]:
    """Render a few frames in order in a local pool worker, which writes their files (same
    file system): each frame's file is written on the worker's writer threads while the
    next frames render (OpenEXR and Pillow encode without the GIL), at most task['writers']
    writes at a time (0: each frame is written before the next renders). Returns every
    frame's result once its file is written or has failed; a frame whose write failed is
    'failed' with the message. Stops at a 'fatal' result."""
    global _writers
    writers = tasks[0]["writers"]
    if _writers is None and writers:
        _writers = ThreadPoolExecutor(writers, thread_name_prefix=WRITER_THREAD,
                                      initializer=_name_os_thread)
    results, writing = [], deque()

    def settle(result, written, task):
        try:
            written() if callable(written) else written.result()
        except Exception as e:
            result |= {"status": "failed",
                       "error": f"cannot write {task['output']}: {_one_line(e)}"}
        results.append(result)

    for task in tasks:
        result, img = _render(task)
        if img is None:
            results.append(result)
            if result.get("fatal"):
                break
            continue
        if not writers:
            settle(result, lambda: save_frame(img, task), task)
            continue
        while len(writing) >= writers:                # bounded: images wait in memory
            settle(*writing.popleft())
        writing.append((result, _writers.submit(save_frame, img, task), task))
    while writing:
        settle(*writing.popleft())
    return sorted(results, key=lambda r: r["index"])


def _worker_ctrl_c(signum, frame):
    """Ctrl-C reaches the whole process group: a pool worker leaves at once and quietly
    (no traceback of its own; a file it was writing keeps its temporary name), and the
    main process says how far the job got."""
    os._exit(130)


def _pool_init(env: dict, parent_pid: int | None = None):
    import signal
    os.environ.update(env)
    signal.signal(signal.SIGINT, _worker_ctrl_c)
    if parent_pid is not None:
        exit_with_parent(parent_pid)


def exit_with_parent(parent_pid: int) -> None:
    """Ends this worker process when the batch process dies, however it dies (SIGKILL
    included): Linux sends it SIGTERM (PR_SET_PDEATHSIG); elsewhere a thread watches the
    parent. A parent already gone ends it at once."""
    import signal
    if sys.platform.startswith("linux"):
        import ctypes
        PR_SET_PDEATHSIG = 1
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)
    else:
        def watch():
            while os.getppid() == parent_pid:
                time.sleep(1.0)
            os._exit(1)
        threading.Thread(target=watch, daemon=True, name="parent-watch").start()
    if os.getppid() != parent_pid:       # died before the watch began
        os._exit(1)


# --------------------------------------------------------------------------- executors

class LocalPool:
    """A pool of worker processes (spawned, so no OpenCL state is ever forked). Each worker
    gets a few frames at a time (render_frames: their writes overlap the next renders), at
    most one such group per worker in flight. If a worker process dies, the pool is rebuilt
    and the frames it may have held are tried again, up to LOCAL_ATTEMPTS times each."""

    def __init__(self, workers: int, env: dict | None = None, writers: int = 1):
        self.workers = workers
        self.env = env or {}
        self.writers = writers
        self.description = (f"local pool, {workers} worker process{'es' if workers > 1 else ''}"
                            f", {writers} writer thread{'s' if writers != 1 else ''} each")

    def groups(self, tasks: list[dict]) -> deque:
        """The frames in order, in groups of up to GROUP_FRAMES, at least 4 groups a worker, so
        the last groups end together and the progress bar moves."""
        size = max(1, min(GROUP_FRAMES, len(tasks) // (4 * self.workers)))
        return deque(tasks[i:i + size] for i in range(0, len(tasks), size))

    def run(self, tasks: list[dict], on_result) -> None:
        import multiprocessing as mp
        from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
        from concurrent.futures.process import BrokenProcessPool

        queue = self.groups(tasks)
        attempts: Counter = Counter()
        ctx = mp.get_context("spawn")
        stop = False
        while queue and not stop:
            ex = ProcessPoolExecutor(self.workers, mp_context=ctx, initializer=_pool_init,
                                     initargs=(self.env, os.getpid()))
            inflight: dict = {}
            broken = False
            try:
                while True:
                    while queue and not broken and not stop and len(inflight) < self.workers:
                        group = queue.popleft()
                        try:
                            inflight[ex.submit(render_frames, group)] = group
                        except BrokenProcessPool:
                            # A worker died after wait() returned but before this submit
                            # (the pool refuses new work as soon as it notices). The frames
                            # never ran: they go back unchanged; the frames in flight fail
                            # with BrokenProcessPool below and are retried as usual.
                            queue.appendleft(group)
                            broken = True
                    if not inflight:
                        break
                    done, _ = wait(inflight, return_when=FIRST_COMPLETED)
                    for f in done:
                        group = inflight.pop(f)
                        try:
                            results = f.result()
                        except BrokenProcessPool:
                            broken = True
                            again = []
                            for t in group:
                                attempts[t["index"]] += 1
                                if attempts[t["index"]] < LOCAL_ATTEMPTS:
                                    again.append(t)
                                else:
                                    stop = on_result({"index": t["index"], "status": "failed",
                                                      "error": f"its worker process died "
                                                               f"{LOCAL_ATTEMPTS} times"}) or stop
                            if again:
                                queue.appendleft(again)
                            continue
                        except Exception as e:   # e.g. an unpicklable result
                            results = [{"index": t["index"], "status": "failed",
                                        "error": _one_line(e)} for t in group]
                        for res in results:
                            res["attempts"] = attempts[res["index"]] + 1
                            stop = on_result(res) or stop
            finally:
                ex.shutdown(wait=True, cancel_futures=True)


class DaskCluster:
    """Frames as tasks on a Dask distributed cluster. The scheduler reschedules the tasks of a
    worker that dies (up to distributed.scheduler.allowed-failures times, default 3)."""

    def __init__(self, address: str, timeout: float):
        try:
            from distributed import Client
        except ImportError:
            raise TBufferError("--scheduler needs dask.distributed "
                               "(pip install 'dask[distributed]')") from None
        self.address = address
        try:
            self.client = Client(address, timeout=timeout, set_as_default=False)
        except Exception as e:
            raise TBufferError(f"cannot reach the Dask scheduler at {address} within "
                               f"{timeout:g} s ({_one_line(e)})") from None
        try:
            self.client.wait_for_workers(1, timeout=timeout)
        except Exception:
            self.close()
            raise TBufferError(f"the Dask scheduler at {address} has no workers "
                               f"(none joined within {timeout:g} s)") from None
        n = len(self.client.scheduler_info().get("workers", {}))
        self.description = f"dask {address}, {n} worker{'s' if n != 1 else ''}"

    def close(self):
        try:
            self.client.close(timeout=5)
        except Exception:
            pass

    def run(self, tasks: list[dict], on_result) -> None:
        from distributed import as_completed
        run_id = uuid.uuid4().hex[:8]
        futures = {}
        for t in tasks:
            f = self.client.submit(render_frame, t, key=f"tbuffer-frame-{run_id}-{t['index']}",
                                   pure=False, retries=1)
            futures[f.key] = (f, t)
        stop = False
        ac = as_completed([f for f, _ in futures.values()], loop=self.client.loop)
        for f in ac:
            _, t = futures.pop(f.key)
            if stop:
                continue
            # Not f.status: a finished frame whose worker died before we fetched it is
            # computed again, and result() waits for that (or raises the task's error).
            try:
                res = f.result()
            except Exception as e:
                msg = _one_line(e)
                if "KilledWorker" in msg:
                    msg = f"the workers running it died too often ({msg})"
                res = {"index": t["index"], "status": "failed", "error": msg}
            f.release()
            stop = on_result(res) or stop
            if stop:
                self.client.cancel([g for g, _ in futures.values()])


# --------------------------------------------------------------------------- the run

def _now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


def _write_manifest_file(path: Path, data: dict) -> None:
    """JSON with one line per frame, so the file stays readable (and diffable) for long jobs."""
    from ..image import atomic_output
    head = {k: v for k, v in data.items() if k != "frames"}
    lines = [json.dumps(head, indent=1, default=str)[:-2] + ",", ' "frames": [']
    frames = [json.dumps(e, default=str) for e in data["frames"]]
    lines += ["  " + f + ("," if i < len(frames) - 1 else "") for i, f in enumerate(frames)]
    lines += [" ]", "}"]
    with atomic_output(path) as tmp:
        tmp.write_text("\n".join(lines) + "\n")


def manifest_folder(frames: list[FrameSpec]) -> Path:
    parents = {str(f.output.parent) for f in frames}
    return Path(os.path.commonpath(sorted(parents)))


def _read_manifest(path: Path) -> tuple[dict, dict]:
    """(the manifest's head: job, status, pid, host, ...; its frames by output path), both
    empty when it is missing or unreadable."""
    try:
        data = json.loads(path.read_text())
        frames = {str(Path(path.parent, e["output"])): e for e in data.get("frames", [])
                  if isinstance(e, dict) and "output" in e}
        return {k: v for k, v in data.items() if k != "frames"}, frames
    except Exception:
        return {}, {}


def interrupted_run(head: dict) -> str | None:
    """What a manifest left 'running' says of the run that wrote it, when that run is gone
    (killed, or its machine restarted): one line, else None."""
    if head.get("status") != "running":
        return None
    pid, host = head.get("pid"), head.get("host")
    if isinstance(pid, int) and host == socket.gethostname() and _alive(pid, head.get("started")):
        return None              # (still running: its own manifest)
    who = f"process {pid}" + (f" on {host}" if host and host != socket.gethostname() else "")
    return f"the run started at {head.get('started')} ({who}) stopped without finishing"


def _alive(pid: int, started) -> bool:
    """Is process `pid` alive and older than the run's start (not a reused number)?"""
    import psutil
    try:
        created = psutil.Process(pid).create_time()
        return started is None or created <= datetime.fromisoformat(started).timestamp() + 1
    except (psutil.Error, ValueError, TypeError):
        return False


class BatchInterrupted(KeyboardInterrupt):
    """Ctrl-C (or SIGTERM) during a batch run; the message says how far it got and how to
    go on (the CLI prints it instead of 'aborted', exit code 130)."""


class BatchRun:
    def __init__(self, job: Job, frames: list[FrameSpec], force: bool = False):
        self.job = job
        self.frames = frames
        self.by_index = {f.index: f for f in frames}
        self.folder = manifest_folder(frames)
        self.manifest_path = self.folder / MANIFEST
        head, previous = _read_manifest(self.manifest_path)
        self.interrupted = interrupted_run(head)
        self.entries = {}
        self.states = {}
        for f in frames:
            prev = previous.get(str(f.output))
            recorded = prev.get("key") if prev else None
            if force:
                state = "forced" if f.output.exists() else "missing"
            else:
                state = output_state(f, recorded)
            self.states[f.index] = state
            entry = {"index": f.index, "output": os.path.relpath(f.output, self.folder),
                     "key": f.key, "params": f.params, "renderer": job.renderer,
                     "status": "pending"}
            if state == "complete":
                entry["status"] = "existing"
                if prev and prev.get("key") == f.key:
                    for k in ("device", "seconds", "worker", "rendered_at"):
                        if k in prev:
                            entry[k] = prev[k]
            self.entries[f.index] = entry
        self.todo = [f for f in frames if self.states[f.index] != "complete"]
        self.failures: list[tuple[int, str]] = []
        self.fatal: str | None = None
        self.started = _now()
        self.executor_desc = ""
        self._last_manifest = 0.0
        # what an interrupted run tells the user (render_animation says its own command)
        self.resume_hint = "run the same command again to resume: it renders only the rest"

    # -- reporting
    def counts(self) -> dict:
        c = Counter(e["status"] for e in self.entries.values())
        return {"frames": len(self.frames), "rendered": c["rendered"], "existing": c["existing"],
                "failed": c["failed"], "pending": c["pending"]}

    def frames_done(self, since: float) -> int:
        """Frames whose output is whole: those already done or recorded as rendered, and
        those a worker wrote (renamed into place) since `since` whose result was not
        handled yet (Ctrl-C comes between the two)."""
        def written(f):
            try:
                return f.output.stat().st_mtime >= since
            except OSError:
                return False
        return sum(1 for f in self.frames
                   if self.entries[f.index]["status"] in ("rendered", "existing") or
                   (self.states[f.index] != "complete" and written(f)))

    def write_manifest(self, status: str) -> None:
        data = {"job": str(self.job.path), "scene": self.job.scene_ref,
                "renderer": self.job.renderer, "output": self.job.output,
                "executor": self.executor_desc, "encoder": encoder_description(self.job),
                "started": self.started,
                "finished": None if status == "running" else _now(), "status": status,
                "pid": os.getpid(), "host": socket.gethostname(),
                "summary": self.counts(),
                "frames": [self.entries[i] for i in sorted(self.entries)]}
        _write_manifest_file(self.manifest_path, data)
        self._last_manifest = time.monotonic()

    def plan_lines(self) -> list[str]:
        words = {"missing": "render", "incomplete": "render (incomplete file)",
                 "stale": "render (job changed)", "forced": "render (--force)",
                 "complete": "exists, skip"}
        lines = []
        for f in self.frames:
            p = f.params
            beta = " ".join(f"beta.{k}={_fmt(v)}" for k, v in p["beta"].items())
            lines.append(f"{f.index:5d}  {os.path.relpath(f.output)}  time={p['time']:g} {beta} "
                         f"position={_fmt(p['position'])} look_at={_fmt(p['look_at'])} "
                         f"{p['width']}x{p['height']}  -> {words[self.states[f.index]]}")
        return lines

    # -- running
    def remove_leftovers(self) -> int:
        """Delete the temporary files a killed run left beside this job's outputs (the names
        image.atomic_output gives: .NAME.XXXXXXXX.partSUFFIX). Returns how many. One listing
        per output folder (a glob per frame took 3 s at 2000 frames: quadratic)."""
        by_folder: dict[Path, set[str]] = {}
        for f in self.frames:
            by_folder.setdefault(f.output.parent, set()).add(f.output.name)
        n = 0
        for folder, names in by_folder.items():
            try:                         # (a folder not made yet, or unreadable: none there)
                entries = [e.name for e in os.scandir(folder)
                           if not e.is_dir(follow_symlinks=False)]
            except OSError:
                continue
            for name in entries:
                if temporary_of(name) in names:
                    (folder / name).unlink(missing_ok=True)
                    n += 1
        return n

    def _prepare_outputs(self):
        self.remove_leftovers()
        for f in self.todo:
            f.output.parent.mkdir(parents=True, exist_ok=True)
        self.folder.mkdir(parents=True, exist_ok=True)

    def tasks(self, device: str | None, threads: int | None, writers: int) -> list[dict]:
        """The frames to render as worker tasks (writers: a local worker's writer threads)."""
        return [{"index": f.index, "renderer": self.job.renderer, "device": device,
                 "threads": threads, "scene": f.scene, "output": str(f.output), "key": f.key,
                 "job": str(self.job.path), "exposure": self.job.exposure,
                 "tonemap": self.job.tonemap, "exr_compression": self.job.exr_compression,
                 "png_compression": self.job.png_compression, "writers": writers}
                for f in self.todo]

    def run(self, executor, device: str | None, threads: int | None, quiet: bool) -> None:
        from tqdm import tqdm
        self.executor_desc = executor.description
        self._prepare_outputs()
        self.write_manifest("running")
        done_before = len(self.frames) - len(self.todo)
        bar = tqdm(total=len(self.frames), initial=done_before, unit="frame", desc="batch",
                   file=sys.stderr, dynamic_ncols=True, disable=quiet, smoothing=0.1,
                   mininterval=0.5 if sys.stderr.isatty() else 10.0)
        tasks = self.tasks(device, threads, getattr(executor, "writers", 1))
        self._tasks = {t["index"]: t for t in tasks}

        def on_result(res: dict) -> bool:
            stop = self._handle(res, bar)
            if time.monotonic() - self._last_manifest > MANIFEST_INTERVAL:
                self.write_manifest("running")
            return stop

        status = "interrupted"
        started = time.time()
        try:
            executor.run(tasks, on_result)
            status = "failed" if (self.failures or self.fatal) else "done"
        except KeyboardInterrupt:
            bar.close()
            self.write_manifest(status)
            raise BatchInterrupted(
                f"interrupted: {self.frames_done(started)} of {len(self.frames)} frames done "
                f"({self.resume_hint}; "
                f"manifest {os.path.relpath(self.manifest_path)})") from None
        finally:
            bar.close()
            if status != "interrupted":
                self.write_manifest(status)

    def _handle(self, res: dict, bar) -> bool:
        spec = self.by_index[res["index"]]
        entry = self.entries[spec.index]
        for k in ("device", "worker", "attempts"):
            if k in res:
                entry[k] = res[k]
        if "seconds" in res:
            entry["seconds"] = round(res["seconds"], 4)
        if "setup_seconds" in res:
            entry["renderer_setup_seconds"] = round(res["setup_seconds"], 3)
        if res["status"] == "rendered":
            try:
                if "image" in res:
                    save_frame(res.pop("image"), self._tasks[spec.index])
            except Exception as e:
                res = {"status": "failed", "error": f"cannot write {spec.output}: {_one_line(e)}"}
            else:
                entry["status"] = "rendered"
                entry["rendered_at"] = _now()
                entry.pop("error", None)
                bar.update(1)
                return False
        entry["status"] = "failed"
        entry["error"] = res["error"]
        self.failures.append((spec.index, res["error"]))
        bar.update(1)
        bar.set_postfix(failed=len(self.failures), refresh=False)
        msg = f"frame {spec.index} ({os.path.relpath(spec.output)}) failed: {res['error']}"
        from tqdm import tqdm
        tqdm.write(msg, file=sys.stderr)
        if res.get("fatal"):
            self.fatal = res["error"]
            return True
        return False

    def summary(self) -> str:
        c = self.counts()
        secs = [e["seconds"] for e in self.entries.values()
                if e["status"] == "rendered" and "seconds" in e]
        rate = f" ({sum(secs) / len(secs):.3g} s/frame)" if secs else ""
        parts = [f"{c['rendered']} rendered{rate}", f"{c['existing']} already done"]
        if c["failed"]:
            parts.append(f"{c['failed']} failed")
        if c["pending"]:
            parts.append(f"{c['pending']} not rendered")
        return (f"batch: {c['frames']} frames, " + ", ".join(parts) +
                f"; manifest {os.path.relpath(self.manifest_path)}")


def encoder_description(job: Job) -> str:
    """How the frames are encoded, for the manifest: 'EXR, zstd level 1 in 8-row strips',
    'EXR, zip', 'PNG, zlib-ng level 1'."""
    if Path(job.output).suffix.lower() == ".png":
        return f"PNG, {png_deflate()[0]} level {job.png_compression}"
    if job.exr_compression == "zstd":
        level = exr_zstd_level()
        return (f"EXR, zstd{'' if level is None else f' level {level}'} in "
                f"{EXR_ZSTD_STRIP}-row strips")
    return f"EXR, {job.exr_compression}"


def _fmt(v) -> str:
    if isinstance(v, list):
        return "[" + ",".join(f"{x:g}" for x in v) + "]"
    return f"{v:g}"


# --------------------------------------------------------------------------- video

def assemble_video(frames: list[FrameSpec], out: Path, fps: float, exposure, tonemap) -> int:
    """Write the frames that exist, in index order, as a video or GIF; returns their count."""
    import numpy as np
    from ..image import atomic_output, preview_rgb8, read_exr
    present = [f for f in frames if f.output.is_file()]
    if not present:
        raise TBufferError(f"--video {out}: no frames to assemble")
    exr = present[0].output.suffix.lower() == ".exr"
    if exr:
        rgbs = [read_exr(f.output).rgb for f in present]
        if exposure == "auto":   # one exposure for the whole video, so it does not flicker
            lum = np.concatenate([(r @ np.array([0.2126, 0.7152, 0.0722])).ravel() for r in rgbs])
            lit = lum[np.isfinite(lum) & (lum > 0)]
            exposure = float(np.log2(0.18 / np.exp(np.mean(np.log(lit))))) if lit.size else 0.0
        images = [preview_rgb8(r, exposure, tonemap) for r in rgbs]
    else:
        from PIL import Image as PILImage
        images = []
        for f in present:
            with PILImage.open(f.output) as im:
                images.append(np.asarray(im.convert("RGB")))
    h, w = images[0].shape[:2]
    if any(im.shape[:2] != (h, w) for im in images):
        raise TBufferError(f"--video {out}: the frames differ in size")
    import imageio.v2 as iio
    with atomic_output(out) as tmp:
        if out.suffix.lower() == ".gif":
            iio.mimsave(tmp, images, format="GIF", duration=1000.0 / fps, loop=0)
        else:
            # yuv420p needs even sizes: repeat the last row/column where needed
            pad = ((0, h % 2), (0, w % 2), (0, 0))
            with iio.get_writer(tmp, format="FFMPEG", fps=fps, macro_block_size=2,
                                codec="libx264" if out.suffix.lower() != ".webm" else None,
                                pixelformat="yuv420p", ffmpeg_log_level="error") as wr:
                for im in images:
                    wr.append_data(np.pad(im, pad, mode="edge"))
    return len(images)


# --------------------------------------------------------------------------- animation

def render_animation(scene, out: Path, renderer: str, frames: int, times: tuple[float, float],
                     fps: float = 24.0, exposure: float | str = 0.0, tonemap: str = "clip",
                     device: str | None = None, threads: int | None = None,
                     workers: int | None = None, quiet: bool = False) -> int:
    """`frames` imaging times of `scene` from times[0] to times[1] (both included) as one
    video or GIF at `out` (`tbuffer render SCENE --frames N --time A:B -o movie.mp4`, and
    tbuffer.notebook.animate): a batch job without a job file. Its EXR frames go to a folder
    beside `out`, `.NAME.frames/`, deleted once the video is written; an interrupted run
    leaves them, and the same call renders only the rest. Returns the number of frames."""
    import shutil
    import numpy as np
    out = Path(out)
    folder = (out.parent / f".{out.name}.frames").resolve()
    literal = str(folder).replace("{", "{{").replace("}", "}}")   # a pattern, not a name
    job = Job(path=folder / "job", scene_ref=scene.name, renderer=renderer,
              output=os.path.join(literal, "frame_{index:05d}.exr"), base_scene=scene,
              axes=[("time", np.linspace(times[0], times[1], frames).tolist())],
              exposure=exposure, tonemap=tonemap)
    specs = expand_job(job)
    run = BatchRun(job, specs)
    run.resume_hint = (f"the frames are kept in {os.path.relpath(folder)}; the same command "
                       "renders only the rest")
    if run.todo:
        executor, threads = _local_pool(workers, len(run.todo), renderer, device, threads)
        restore_sigterm = _sigterm_as_interrupt()
        try:
            run.run(executor, device, threads, quiet)
        finally:
            restore_sigterm()
    if run.fatal or run.failures:
        index, err = run.failures[0] if run.failures else (None, run.fatal)
        where = f"frame {index} (time {specs[index].params['time']:g})" if index is not None else "animation"
        raise TBufferError(f"{where}: {err}; no video written (frames kept in "
                           f"{os.path.relpath(folder)})")
    n = assemble_video(specs, out, fps, exposure, tonemap)
    shutil.rmtree(folder, ignore_errors=True)
    return n


# --------------------------------------------------------------------------- CLI

def _sigterm_as_interrupt():
    """Batch systems stop jobs with SIGTERM: treat it like Ctrl-C, so the manifest records
    how far the job got (files are safe either way: they are renamed into place).
    Returns a function that puts the previous handler back."""
    import signal

    def handler(signum, frame):
        raise KeyboardInterrupt
    if threading.current_thread() is not threading.main_thread():
        return lambda: None
    previous = signal.signal(signal.SIGTERM, handler)
    return lambda: signal.signal(signal.SIGTERM, previous)


def _cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


def _local_pool(workers: int | None, todo: int, renderer: str, device: str | None,
                threads: int | None, writers: int | None = None, output: str = ""
                ) -> tuple[LocalPool, int | None]:
    """The local pool for `todo` frames of the output pattern `output` (default: one worker
    per core, each with one writer thread per core it has, none where the device makes the
    PNG previews), and the ray-tracing threads per worker. The workers share the cores
    rather than each using all of them. (On the 2-core VM, teapot 512x512 EXR frames: 2
    workers with a writer each wrote 21-22 frames/s, 1 worker with 2 writers 13-16: one
    process's renderer and writers share its GIL. PNG frames whose preview the device made,
    ~0.7 ms of CPU to write: 2 workers writing each frame before the next reached 0.68-0.80x
    the renderer's rate, with a writer each 0.61-0.69x, three runs of 6-10 rounds.)"""
    if device is not None and renderer == "tbuffer":
        from ..pipeline.devices import choose
        choose(device)               # a bad --device is a bad job: say so before any work
    n = max(1, min(workers or _cores(), todo))
    share = max(1, _cores() // n)
    env = {}
    if n > 1:   # PoCL CPU threads per worker
        for var in ("POCL_MAX_PTHREAD_COUNT", "POCL_CPU_MAX_CU_COUNT"):   # PoCL 3 / PoCL 4+
            if var not in os.environ:
                env[var] = str(share)
    if threads is None and renderer == "raytrace":
        threads = share
    if writers is None:
        writers = 0 if device_previews(renderer, output) else share
    return LocalPool(n, env, writers), threads


@click.command("batch")
@click.argument("job_file", metavar="JOB.toml", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--workers", "-j", type=int, default=None,
              help="Local worker processes (default: one per core).")
@click.option("--scheduler", metavar="ADDRESS",
              help="Run on a Dask distributed cluster, e.g. tcp://host:8786.")
@click.option("--connect-timeout", type=float, default=10.0, show_default=True,
              help="Seconds to wait for the scheduler and its first worker.")
@click.option("--dry-run", is_flag=True, help="List the frames and what would be rendered; write nothing.")
@click.option("--force", is_flag=True, help="Render every frame, even those already done.")
@click.option("--video", type=click.Path(dir_okay=False, path_type=Path),
              help="Also assemble the frames into a video or GIF (.mp4, .gif, ...).")
@click.option("--fps", type=float, default=24.0, show_default=True, help="Video frame rate.")
@click.option("--device", help="OpenCL device for the tbuffer renderer on each worker.")
@click.option("--threads", type=int, default=None,
              help="Ray-tracing threads per worker (raytrace; default: cores / workers).")
@click.option("--writers", type=int, default=None,
              help="Writer threads per local worker: frames are written while the next render "
                   "(default: cores / workers, 0 for the tbuffer renderer's PNGs, whose "
                   "preview the device makes; 0 writes each frame before the next renders).")
@click.option("--exr-compression", type=click.Choice(EXR_COMPRESSIONS), default=None,
              help="EXR compression, lossless (default: the job's exr_compression, else zstd).")
@click.option("--png-compression", type=click.IntRange(0, 9), default=None,
              help="PNG zlib level (default: the job's png_compression, else 1).")
@click.option("--quiet", "-q", is_flag=True, help="No progress bar.")
def command(job_file, workers, scheduler, connect_timeout, dry_run, force, video, fps, device,
            threads, writers, exr_compression, png_compression, quiet):
    """Render every frame of JOB.toml: a sweep over time, velocity or camera path.

    Frames already rendered are skipped, so a re-run of a killed job renders only what is
    missing. Exit code 1 if any frame failed (the others are still rendered), 2 for a bad job.
    """
    if workers is not None and workers < 1:
        raise TBufferError(f"--workers must be at least 1, got {workers}")
    if workers is not None and scheduler:
        raise TBufferError("--workers is for the local pool; with --scheduler the cluster's "
                           "workers render")
    if not (fps > 0 and math.isfinite(fps)):          # nan, inf: not a frame rate
        raise TBufferError(f"--fps must be a positive number, got {fps:g}")
    if threads is not None and threads < 1:
        raise TBufferError(f"--threads must be at least 1, got {threads}")
    if writers is not None and writers < 0:
        raise TBufferError(f"--writers must be 0 or more, got {writers}")
    if writers is not None and scheduler:
        raise TBufferError("--writers is for the local pool; with --scheduler this process "
                           "writes the frames")
    if not (connect_timeout > 0 and math.isfinite(connect_timeout)):
        raise TBufferError(f"--connect-timeout must be a positive number of seconds, got "
                           f"{connect_timeout:g}")
    if video is not None:
        if video.suffix.lower() not in VIDEO_SUFFIXES:
            raise TBufferError(f"--video {video}: use one of {', '.join(VIDEO_SUFFIXES)}")
        if not video.parent.resolve().is_dir():
            raise TBufferError(f"--video {video}: folder {video.parent} does not exist")
    job = load_job(job_file)
    if exr_compression is not None:
        job.exr_compression = check_exr_compression(exr_compression, "--exr-compression")
    if png_compression is not None:
        job.png_compression = png_compression
    if job.renderer == "raytrace":
        try:
            from raytrace_ref import RayTracer  # noqa: F401
        except ImportError as e:
            raise JobError(f"{job_file}: renderer 'raytrace' is not available ({e})") from None
    frames = expand_job(job)
    run = BatchRun(job, frames, force=force)
    if run.interrupted and not dry_run:
        done = len(frames) - len(run.todo)
        click.echo(f"resuming an interrupted job: {run.interrupted}; {done} of {len(frames)} "
                   "frames are done, the rest are rendered now", err=True)
    if dry_run:
        for line in run.plan_lines():
            click.echo(line)
        click.echo(f"{len(frames)} frames, {len(run.todo)} to render, "
                   f"{len(frames) - len(run.todo)} already done; renderer {job.renderer}; "
                   f"manifest {os.path.relpath(run.manifest_path)}")
        return
    executor = None
    if run.todo:
        if scheduler:
            executor = DaskCluster(scheduler, connect_timeout)
        else:
            executor, threads = _local_pool(workers, len(run.todo), job.renderer, device,
                                            threads, writers, job.output)
    restore_sigterm = _sigterm_as_interrupt()
    try:
        if executor is not None:
            run.run(executor, device, threads, quiet)
        elif run.folder.is_dir():
            run.remove_leftovers()
            run.write_manifest("done")   # nothing to render: refresh the record
    finally:
        restore_sigterm()
        if isinstance(executor, DaskCluster):
            executor.close()
    click.echo(run.summary(), err=True)
    if run.failures:
        for index, err in run.failures[:10]:
            click.echo(f"  frame {index}: {err}", err=True)
        if len(run.failures) > 10:
            click.echo(f"  ... and {len(run.failures) - 10} more (see the manifest)", err=True)
    if video is not None and not run.fatal:
        n = assemble_video(frames, video, fps, job.exposure, job.tonemap)
        click.echo(f"video: {n} frames -> {video}", err=True)
    if run.fatal:
        raise TBufferError(f"job stopped: {run.fatal}")
    if run.failures:
        raise SystemExit(1)
