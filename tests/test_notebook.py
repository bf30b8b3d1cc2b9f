"""Notebooks: Image's rich display, the channels view, and docs/notebook_example.ipynb run in a
real Jupyter kernel (nbclient + ipykernel) with its outputs checked: the image, the viewer's
IFrame (and its server answering), the animation's inline video."""
from __future__ import annotations

import base64
import io
import os
import re
from pathlib import Path

import numpy as np
import pytest
from PIL import Image as PILImage

import tbuffer
from conftest import run_main

REPO = Path(__file__).resolve().parents[1]
NOTEBOOK = REPO / "docs" / "notebook_example.ipynb"


def decode_png(data: bytes) -> np.ndarray:
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    with PILImage.open(io.BytesIO(data)) as im:
        return np.asarray(im.convert("RGB"))


def test_repr_png_is_the_cli_preview(renderer, tmp_path):
    """_repr_png_ shows the pixels `tbuffer render SCENE -o x.png` writes, searchlight
    scenes (auto exposure, Reinhard) included."""
    for name in ("spheres", "doppler_lattice_09"):
        scene = tbuffer.load_scene(name, width=48, height=40)
        img = renderer.render(scene)
        assert run_main("render", name, "-o", tmp_path / f"{name}.png", "--width", 48,
                        "--height", 40) == 0
        with PILImage.open(tmp_path / f"{name}.png") as im:
            cli = np.asarray(im.convert("RGB"))
        shown = decode_png(img._repr_png_())
        assert shown.shape == (40, 48, 3)
        np.testing.assert_array_equal(shown, cli)
    assert img.preview_settings() == ("auto", "reinhard")


def test_channels_view(renderer):
    img = renderer.render(tbuffer.load_scene("spheres", width=40, height=40))
    one = decode_png(img.show("rgb").data)
    many = decode_png(img.show("rgb", "T", "Z", "ID", "OBJ", "D").data)
    assert many.shape[1] > 3 * one.shape[1] // 2          # several panels side by side
    assert decode_png(img.show()._repr_png_()).shape[1] > one.shape[1]
    with pytest.raises(tbuffer.TBufferError, match="unknown channel 'Q'.*T, Z, ID, OBJ"):
        img.show("Q")


def test_notebook_render_takes_per_frame_beta(renderer):
    """render(beta={NAME: ...}) sets that frame only: the same pixels as editing the scene."""
    img = tbuffer.notebook.render("spheres", width=40, height=40, beta={"fast": (0.3, 0, 0)})
    scene = tbuffer.load_scene("spheres", width=40, height=40)
    scene.frames[scene.frame_index("fast")].beta = np.array([0.3, 0.0, 0.0])
    np.testing.assert_array_equal(img.rgb, renderer.render(scene).rgb)
    with pytest.raises(tbuffer.SceneError, match="no moving frame 'ship'.*slow, fast"):
        tbuffer.notebook.render("spheres", width=8, height=8, beta={"ship": (0.3, 0, 0)})


def _outputs(cell) -> dict:
    """mime type -> data of a cell's display and result outputs; 'stream' -> its text."""
    got: dict = {}
    for out in cell.get("outputs", []):
        if out["output_type"] in ("display_data", "execute_result"):
            got.update(out["data"])
        elif out["output_type"] == "stream":
            got["stream"] = got.get("stream", "") + out["text"]
        elif out["output_type"] == "error":
            pytest.fail(f"cell raised {out['ename']}: {out['evalue']}")
    return got


@pytest.mark.slow
def test_example_notebook_runs_with_real_outputs(tmp_path, monkeypatch):
    try:
        import nbformat
        from nbclient import NotebookClient
        import ipykernel  # noqa: F401
    except ImportError as e:
        pytest.skip(f"the notebook test needs nbclient, nbformat and ipykernel "
                    f"(pip install '.[test]'): {e}")
    # the kernel is a subprocess: it must import this tbuffer
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(
        [str(REPO)] + [p for p in [os.environ.get("PYTHONPATH")] if p]))
    nb = nbformat.read(NOTEBOOK, as_version=4)
    assert not any(c.get("outputs") for c in nb.cells if c.cell_type == "code"), \
        "commit the notebook without outputs"
    NotebookClient(nb, timeout=300, kernel_name="python3",
                   resources={"metadata": {"path": str(tmp_path)}}).execute()
    code = [c for c in nb.cells if c.cell_type == "code"]
    outs = [_outputs(c) for c in code]
    sources = [c.source for c in code]

    def cell(fragment):
        return outs[next(i for i, s in enumerate(sources) if fragment in s)]

    # the rendered image: a 192 x 192 PNG with something in it
    rgb = decode_png(base64.b64decode(cell("notebook.render(")["image/png"]))
    assert rgb.shape == (192, 192, 3) and rgb.max() > 50
    # the channels: one wider PNG
    panels = decode_png(base64.b64decode(cell("img.show(")["image/png"]))
    assert panels.shape[1] > 2 * 192
    # the viewer: an IFrame of its page, and the server behind it answered /frame
    frame_html = cell("notebook.view(")["text/html"]
    assert re.search(r'<iframe src="http://127\.0\.0\.1:\d+/"', frame_html), frame_html
    assert "viewer frame: True" in cell("urlopen(")["stream"]
    # the animation: an HTML5 video with an MP4 inside
    video = cell("notebook.animate(")["text/html"]
    m = re.search(r'<video src="data:video/mp4;base64,([A-Za-z0-9+/=]+)"', video)
    assert m, video[:200]
    assert base64.b64decode(m.group(1))[4:8] == b"ftyp"          # an MP4 file
    assert " controls" in video


def test_lazy_submodules_after_plain_import():
    """`tbuffer.diff.compare` and `tbuffer.notebook` work after a plain `import tbuffer`
    (README), without `import tbuffer` loading them."""
    import subprocess
    import sys
    code = ("import sys, tbuffer\n"
            "assert 'tbuffer.diff' not in sys.modules and 'tbuffer.notebook' not in sys.modules\n"
            "assert callable(tbuffer.diff.compare) and callable(tbuffer.notebook.render)\n"
            "print('ok')")
    env = dict(os.environ, PYTHONPATH=str(REPO))
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                       timeout=120)
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stderr
