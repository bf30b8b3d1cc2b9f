"""The batch's encoders and their CPU accounting: PNGs with the Up filter on every row,
deflated by zlib-ng (imagecodecs) or zlib, read back bit for bit; atomic_output's
temporaries and their permissions; the writer threads' OS names, by which
bench/batch_rate.py splits a batch's CPU time."""
import io
import os
import runpy
import struct
import subprocess
import sys
import threading
import time
import zlib
from pathlib import Path

import numpy as np
import pytest
from PIL import Image as PILImage

import tbuffer
from tbuffer import image
from tbuffer.image import png_bytes, preview_rgb8, write_png

BENCH = Path(__file__).resolve().parents[1] / "bench"


def _png_rows(data: bytes) -> tuple[tuple, np.ndarray]:
    """(IHDR's width, height, bit depth, colour type; the filter byte of every row) of a
    PNG, from its chunks (zlib inflates the IDAT data)."""
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    pos, idat, ihdr = 8, b"", None
    while pos < len(data):
        n, tag = struct.unpack(">I4s", data[pos:pos + 8])
        body = data[pos + 8:pos + 8 + n]
        if tag == b"IHDR":
            ihdr = struct.unpack(">IIBB", body[:10])
        elif tag == b"IDAT":
            idat += body
        pos += 12 + n
    w, h = ihdr[0], ihdr[1]
    raw = np.frombuffer(zlib.decompress(idat), np.uint8).reshape(h, 1 + 3 * w)
    return ihdr, raw[:, 0]


@pytest.mark.parametrize("level", [0, 1, 6, 9])
def test_png_is_rgb8_with_the_up_filter_and_reads_back_exactly(level):
    rng = np.random.default_rng(3)
    rgb8 = rng.integers(0, 256, (37, 53, 3), dtype=np.uint8)
    rgb8[10:20] = rgb8[9]                       # repeated rows: Up's zeros
    data = png_bytes(rgb8, level)
    (w, h, depth, colour), filters = _png_rows(data)
    assert (w, h, depth, colour) == (53, 37, 8, 2)          # RGB, 8 bits a channel
    assert np.all(filters == 2)                              # Up on every row
    with PILImage.open(io.BytesIO(data)) as im:
        assert im.mode == "RGB" and np.array_equal(np.asarray(im), rgb8)


@pytest.mark.parametrize("deflate", ["zlib-ng", "zlib"])
def test_png_reads_back_exactly_through_either_deflate(deflate, monkeypatch):
    """zlib where imagecodecs has no zlib-ng: the same pixels, valid to Pillow and to zlib,
    at every level; the smaller level-9 stream against level 1 shows the level is used."""
    import imagecodecs
    if deflate == "zlib-ng" and not imagecodecs.ZLIBNG.available:
        pytest.skip("this imagecodecs has no zlib-ng")
    if deflate == "zlib":
        monkeypatch.setattr(image, "png_deflate", lambda: ("zlib", zlib.compress))
    rng = np.random.default_rng(5)
    rgb8 = np.repeat(rng.integers(0, 256, (1, 64, 3), dtype=np.uint8), 40, axis=0)
    rgb8[::7] = rng.integers(0, 256, (6, 64, 3), dtype=np.uint8)
    sizes = {}
    for level in range(10):
        data = png_bytes(rgb8, level)
        assert np.all(_png_rows(data)[1] == 2)
        with PILImage.open(io.BytesIO(data)) as im:
            im.load()
            assert im.mode == "RGB" and np.array_equal(np.asarray(im), rgb8)
        sizes[level] = len(data)
    assert sizes[9] < sizes[1] < sizes[0]


def test_png_of_a_wrong_array_is_one_message():
    for bad in (np.zeros((4, 4, 3), np.float32), np.zeros((4, 4), np.uint8),
                np.zeros((4, 4, 4), np.uint8)):
        with pytest.raises(tbuffer.TBufferError, match=r"uint8 \(H, W, 3\)"):
            png_bytes(bad, 1)


def test_temporaries_take_the_umask_and_go_when_the_write_fails(tmp_path):
    """atomic_output creates its temporary 0666 under the process's umask (no chmod): the
    output gets the permissions of any new file; a failed write leaves nothing."""
    import os
    old = os.umask(0o027)
    try:
        with image.atomic_output(tmp_path / "a.png") as tmp:
            assert image.temporary_of(tmp.name) == "a.png"
            assert tmp.stat().st_mode & 0o777 == 0o640
            tmp.write_bytes(b"x")
        with pytest.raises(InterruptedError):
            with image.atomic_output(tmp_path / "b.png") as tmp:
                raise InterruptedError
    finally:
        os.umask(old)
    assert (tmp_path / "a.png").stat().st_mode & 0o777 == 0o640
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.png"]


def test_batch_png_frame_is_the_preview_bit_for_bit(tmp_path, renderer):
    img = renderer.render(tbuffer.load_scene("teapot", width=64, height=48))
    for level in (1, 9):
        path = img.save(tmp_path / f"{level}.png", exposure=0.7, png_compression=level)
        with PILImage.open(path) as im:
            assert np.array_equal(np.asarray(im), preview_rgb8(img.rgb, 0.7))
    assert (tmp_path / "9.png").stat().st_size < (tmp_path / "1.png").stat().st_size


def test_bad_png_level_is_one_message_and_no_file(tmp_path):
    for level in (10, -1, 1.5, True):
        with pytest.raises(tbuffer.TBufferError, match="must be a zlib level 0-9"):
            write_png(tmp_path / "x.png", np.zeros((2, 2, 3), np.uint8), level)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="thread names from /proc")
def test_writer_threads_carry_their_name_at_the_os_level():
    from tbuffer.tools.batch import WRITER_THREAD, _name_os_thread
    seen = {}

    def run():
        _name_os_thread()
        seen["comm"] = Path(f"/proc/self/task/{threading.get_native_id()}/comm").read_text()
    t = threading.Thread(target=run, name=f"{WRITER_THREAD}_0")
    t.start()
    t.join()
    assert seen["comm"].strip() == f"{WRITER_THREAD}_0"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="thread names from /proc")
@pytest.mark.slow                   # (a tool test: bench/batch_rate.py on a subprocess tree)
def test_bench_splits_a_process_tree_cpu_by_thread_name(tmp_path):
    """_tree_cpu: a child's named writer thread is 'writers', its other threads 'render',
    the process itself 'process' (a child that burns 0.3 s of CPU in each of two threads)."""
    import psutil
    tree_cpu = runpy.run_path(str(BENCH / "batch_rate.py"))["_tree_cpu"]
    marker = tmp_path / "burnt"
    child = ("import threading, time\n"
             "from pathlib import Path\n"
             "from tbuffer.tools.batch import WRITER_THREAD, _name_os_thread\n"
             "def burn():\n"
             "    t = time.thread_time()\n"
             "    while time.thread_time() - t < 0.3: pass\n"
             "def writer():\n"
             "    _name_os_thread(); burn(); time.sleep(60)\n"
             "threading.Thread(target=writer, name=WRITER_THREAD + '_0', daemon=True).start()\n"
             f"burn(); time.sleep(0.5); Path({str(marker)!r}).touch(); time.sleep(60)\n")
    env = dict(os.environ, PYTHONPATH=str(BENCH.parent))
    parent = subprocess.Popen([sys.executable, "-c", "import subprocess, sys; "
                               f"subprocess.run([sys.executable, '-c', {child!r}])"], env=env)
    try:
        deadline = time.monotonic() + 60
        while not marker.exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        parts = tree_cpu(psutil.Process(parent.pid))
    finally:
        for q in psutil.Process(parent.pid).children(recursive=True):
            q.kill()
        parent.kill()
        parent.wait()
    assert marker.exists()
    assert 0.25 <= parts["writers"] < 0.6 and parts["render"] >= 0.25, parts
    assert parts["process"] < 0.25, parts
