"""Issue 30's command-line additions: `--beta NAME=bx,by,bz`, `tbuffer new`, one-command
animations (`--frames N --time A:B -o movie.mp4`), batch's Ctrl-C message, and a `--help`
that imports none of the lazy commands."""
from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

import tbuffer
from conftest import frozen_at_frames, run_main
from tbuffer.image import read_exr

REPO = Path(__file__).resolve().parents[1]
SPHERES = (REPO / "tbuffer" / "scenes" / "spheres.toml").read_text()


def _env() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO)] + [p for p in [env.get("PYTHONPATH")] if p])
    return env


def cli(*args, cwd=None, timeout=120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "tbuffer.tools.cli", *map(str, args)],
                          cwd=cwd, env=_env(), capture_output=True, text=True, timeout=timeout)


def _edited(tmp_path: Path, betas: dict) -> Path:
    """spheres.toml with the named frames' beta edited in the file itself."""
    text = SPHERES
    for name, beta in betas.items():
        text, n = re.subn(rf'(name = "{name}"\nbeta = )\[[^\]]*\]',
                          lambda m: m.group(1) + str(list(map(float, beta))), text)
        assert n == 1, name
    path = tmp_path / "edited.toml"
    path.write_text(text)
    return path


# ----------------------------------------------------------------------------- --beta NAME=

@pytest.mark.parametrize("command", ["render", "raytrace"])
def test_beta_name_equals_editing_the_scene_file(command, tmp_path):
    size = ["--width", 48, "--height", 48]
    # one frame by name; the other keeps the file's beta
    assert run_main(command, "spheres", "-o", tmp_path / "flag.exr", *size,
                    "--beta", "fast=0.3,0.2,0") == 0
    assert run_main(command, _edited(tmp_path, {"fast": (0.3, 0.2, 0)}), "-o",
                    tmp_path / "file.exr", *size) == 0
    a, b = read_exr(tmp_path / "flag.exr"), read_exr(tmp_path / "file.exr")
    for ch in ("rgb", "t", "z", "prim_id", "obj_id"):
        np.testing.assert_array_equal(getattr(a, ch), getattr(b, ch), err_msg=ch)
    # and it is not what the scene gives unchanged (the flag did something)
    assert run_main(command, "spheres", "-o", tmp_path / "plain.exr", *size) == 0
    assert not np.array_equal(read_exr(tmp_path / "plain.exr").rgb, a.rgb)


def test_bare_beta_then_named_frames(tmp_path):
    """The bare form sets every frame (as before), NAME= then overrides the frames it names,
    whatever the order on the command line."""
    size = ["--width", 40, "--height", 40]
    assert run_main("render", "spheres", "-o", tmp_path / "flags.exr", *size, "--beta",
                    "slow=0.1,0,0", "--beta", "0.5,0,0", "--beta", "fast=-0.2,0,0.4") == 0
    assert run_main("render", _edited(tmp_path, {"slow": (0.1, 0, 0), "fast": (-0.2, 0, 0.4)}),
                    "-o", tmp_path / "file.exr", *size) == 0
    np.testing.assert_array_equal(read_exr(tmp_path / "flags.exr").rgb,
                                  read_exr(tmp_path / "file.exr").rgb)
    sc = tbuffer.load_scene("spheres", beta=(0.5, 0, 0))
    assert [f.beta.tolist() for f in sc.frames[1:]] == [[0.5, 0, 0], [0.5, 0, 0]]


BAD_BETA = {
    "unknown frame": (["--beta", "ship=0.5,0,0"],
                      "--beta ship=: scene 'spheres' has no moving frame 'ship' (its frames: slow, fast)"),
    "too fast": (["--beta", "fast=0.8,0.6,0"], "--beta fast = [0.8, 0.6, 0.0] has |beta| = 1 >= 1"),
    "too fast, bare": (["--beta", "1.5,0,0"], "--beta = [1.5, 0.0, 0.0] has |beta| = 1.5 >= 1"),
    "two numbers": (["--beta", "fast=0.5,0"], "--beta fast must be three comma-separated numbers"),
    "not a number": (["--beta", "fast=a,0,0"], "--beta fast must be a finite number, got 'a'"),
    "no name": (["--beta", "=0.5,0,0"], "the form is NAME=bx,by,bz"),
    "name twice": (["--beta", "fast=0.1,0,0", "--beta", "fast=0.2,0,0"],
                   "--beta fast= given more than once"),
    "bare twice": (["--beta", "0.1,0,0", "--beta", "0.2,0,0"],
                   "--beta bx,by,bz (every frame) given more than once"),
}


@pytest.mark.parametrize("case", list(BAD_BETA))
@pytest.mark.parametrize("command", ["render", "raytrace"])
def test_bad_beta_is_one_line_exit_2(command, case, tmp_path, capsys):
    args, message = BAD_BETA[case]
    out = tmp_path / "x.exr"
    assert run_main(command, "spheres", "-o", out, "--width", 8, "--height", 8, *args) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("error: --beta"), err
    assert message in err, err
    assert not out.exists()


def test_scene_set_frame_beta_is_the_one_check():
    """Batch jobs' sweep.beta.NAME, the viewer's beta.NAME and the CLI share it."""
    from tbuffer.tools import view
    sc = tbuffer.load_scene("spheres")
    req = view.parse_query(sc, {"beta.fast": "0.1,0,0"})
    assert req.scene.frames[sc.frame_index("fast")].beta.tolist() == [0.1, 0, 0]
    with pytest.raises(tbuffer.SceneError, match=r"beta\.fast = \[0\.99, 0\.5, 0\.0\] has"):
        view.parse_query(sc, {"beta.fast": "0.99,0.5,0"})
    with pytest.raises(tbuffer.SceneError, match="no moving frame 'camera'"):
        sc.set_frame_beta("camera", [0.1, 0, 0], "x")


# ----------------------------------------------------------------------------- tbuffer new

def test_new_writes_a_scene_that_renders(tmp_path, capsys, renderer, tracer):
    path = tmp_path / "start.toml"
    assert run_main("new", path) == 0
    assert "wrote" in capsys.readouterr().err
    text = path.read_text()
    data = tomllib.loads(text)
    # a camera, a moving frame with its origin event, two objects, a light
    assert {"camera", "render", "frames", "objects", "lights"} <= set(data)
    frame = data["frames"][0]
    assert {"name", "beta", "origin", "origin_time"} <= set(frame) and any(frame["beta"])
    assert len(data["objects"]) == 2 and data["objects"][0]["frame"] == frame["name"]
    # every section's header comment points to its place in docs/scenes.md
    md = (REPO / "docs" / "scenes.md").read_text()
    for section in ("[camera]", "[render]", "[[frames]]", "[[objects]]", "[[lights]]"):
        before = text[:text.index("\n" + section + "\n")].rstrip().splitlines()[-1]
        assert "docs/scenes.md" in before, section
    for ref in re.findall(r'docs/scenes\.md "([^"]+)"', text):
        assert f"## `{ref}`" in md or f"## {ref}" in md or f"### {ref}" in md, ref
    # it renders as it is, with both renderers, and both objects are in view
    scene = tbuffer.load_scene(path, width=96, height=72)
    for r in (renderer, tracer):
        img = r.render(scene)
        assert set(np.unique(img.obj_id)) >= {0, 1}, type(r).__name__
        assert img.rgb.max() > 0.2
    # and through the CLI
    assert run_main("render", path, "-o", tmp_path / "start.png", "--width", 64,
                    "--height", 48) == 0


def test_new_refuses_to_overwrite(tmp_path, capsys):
    path = tmp_path / "mine.toml"
    path.write_text("# my scene\n")
    assert run_main("new", path) == 2
    err = capsys.readouterr().err
    assert err == f"error: {path} exists; --force overwrites it\n"
    assert path.read_text() == "# my scene\n"
    assert run_main("new", path, "--force") == 0
    assert "[camera]" in path.read_text()
    assert run_main("new", tmp_path / "scene.txt") == 2
    assert "ends in .toml" in capsys.readouterr().err
    assert run_main("new", tmp_path / "nowhere" / "s.toml") == 2
    assert "does not exist" in capsys.readouterr().err
    assert not (tmp_path / "scene.txt").exists()


# ----------------------------------------------------------------------------- animation

@pytest.mark.slow   # worker processes (the batch machinery's local pool)
@pytest.mark.parametrize("command,suffix", [("render", "mp4"), ("raytrace", "gif")])
def test_one_command_animation(command, suffix, tmp_path, capsys):
    import imageio.v3 as iio
    out = tmp_path / f"movie.{suffix}"
    assert run_main(command, "spheres", "--frames", 4, "--time", "6:14", "--width", 32,
                    "--height", 24, "--fps", 8, "-o", out) == 0
    assert f"{command}: 4 frames, 32x24, time 6 to 14 -> {out}" in capsys.readouterr().err
    frames = iio.imread(out, index=None)
    assert frames.shape[:3] == (4, 24, 32)
    assert not np.array_equal(frames[0], frames[-1])          # the spheres moved
    assert [p.name for p in tmp_path.iterdir()] == [out.name]  # frames folder cleaned up


@pytest.mark.parametrize("args,message", [
    (["--frames", "3", "-o", "m.png"], "is written as a video"),
    (["--time", "1:2", "-o", "m.png"], "is written as a video"),
    (["--frames", "3", "-o", "m.mp4"], "needs --frames N and --time A:B"),
    (["--time", "1:2", "-o", "m.gif"], "needs --frames N and --time A:B"),
    (["--frames", "0", "--time", "1:2", "-o", "m.mp4"], "--frames must be at least 1"),
    (["--frames", "2", "--time", "1:x", "-o", "m.mp4"], "--time A:B (end) must be a finite"),
    (["--frames", "2", "--time", "1:2", "--fps", "0", "-o", "m.mp4"], "--fps must be a positive"),
    (["--time", "abc", "-o", "m.png"], "--time must be a finite number, got 'abc'"),
])
def test_bad_animation_input(args, message, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert run_main("render", "spheres", "--width", 8, "--height", 8, *args) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err, err
    assert list(tmp_path.iterdir()) == []


# ----------------------------------------------------------------------------- messages

def _ctrl_c_as_from_a_terminal():
    """(In the child, before exec.) SIGINT at its default, as a terminal's job has it: a
    suite run as a background job (`pytest &`, nohup) has SIGINT ignored, which its
    children inherit, and a Python started so never turns Ctrl-C into KeyboardInterrupt."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@pytest.mark.slow
def test_batch_ctrl_c_says_how_far_and_how_to_resume(tmp_path):
    """Ctrl-C once 3 frames are on disk. The job's process group runs only while this test
    sleeps between looks (SIGSTOP before each count, SIGCONT after): the count and the
    signal see the same frozen job, which cannot finish in between (at 5-10 ms a frame the
    400 frames once did, on a loaded machine, between a count of 3 and the SIGINT)."""
    job = tmp_path / "job.toml"
    job.write_text('scene = "bars"\noutput = "k/f_{index:04d}.exr"\nwidth = 48\nheight = 32\n'
                   '[sweep]\ntime = { start = 10.0, stop = 20.0, count = 400 }\n')
    proc = subprocess.Popen([sys.executable, "-m", "tbuffer.tools.cli", "batch", str(job),
                             "--workers", "1", "-q"], cwd=tmp_path, env=_env(),
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            start_new_session=True, preexec_fn=_ctrl_c_as_from_a_terminal)
    try:
        frozen_at_frames(proc, tmp_path / "k", 3, seconds=90, pattern="f_*.exr")
        assert proc.poll() is None, "the job ended before it could be interrupted"
        os.killpg(proc.pid, signal.SIGINT)            # Ctrl-C: the whole process group,
        os.killpg(proc.pid, signal.SIGCONT)           # delivered as it wakes
        err = proc.communicate(timeout=60)[1]
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 130, err
    last = err.strip().splitlines()[-1]
    m = re.fullmatch(r"interrupted: (\d+) of 400 frames done \(run the same command again "
                     r"to resume: it renders only the rest; manifest k/manifest.json\)", last)
    assert m, err
    on_disk = len(list((tmp_path / "k").glob("f_*.exr")))     # whole frames (renamed)
    assert 3 <= int(m.group(1)) == on_disk < 400
    assert "aborted" not in err and "Traceback" not in err


def test_lazy_command_summaries_match_their_modules():
    """`tbuffer --help` shows the stored summaries: they must say what the commands say."""
    import importlib
    from click.utils import make_default_short_help
    from tbuffer.tools.cli import LazyGroup
    assert set(LazyGroup.summaries) == set(LazyGroup.lazy)
    for name, module in LazyGroup.lazy.items():
        cmd = importlib.import_module(module).command
        for limit in (45, 60, 300):
            assert make_default_short_help(LazyGroup.summaries[name], limit) == \
                cmd.get_short_help_str(limit), (name, limit)


@pytest.mark.slow
def test_help_imports_no_lazy_command():
    code = ("import sys\nfrom tbuffer.tools.cli import main\n"
            "try:\n    main(['--help'])\nexcept SystemExit:\n    pass\n"
            "heavy = ('aiohttp', 'dask', 'distributed', 'matplotlib', 'pyopencl', 'jinja2', "
            "'scipy', 'tbuffer.tools.view', 'tbuffer.tools.bench', 'tbuffer.tools.batch')\n"
            "print('LOADED', sorted(m for m in heavy if m in sys.modules))\n")
    r = subprocess.run([sys.executable, "-c", code], env=_env(), capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "LOADED []" in r.stdout, r.stdout
    for name in ("view", "batch", "new", "where", "paper"):        # every command is listed
        assert re.search(rf"^  {name}\s+\S", r.stdout, re.M), r.stdout
