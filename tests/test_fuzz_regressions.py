"""Inputs the long fuzz runs found (issue 29), kept as plain cases so they stay fixed."""
from __future__ import annotations

import pytest

import tbuffer
from tbuffer.errors import SceneError

# A 4x3 PNG whose IDAT chunk is cut to length 0: PIL raises SyntaxError ("broken PNG file")
BROKEN_PNG = (b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR\x00\x00\x00\x04\x00\x00\x00\x03\x10\x00"
              b"\x00\x00\x00\xc1\x0f-Y\x00\x00\x00\x00IDATx\x9cchj\xfa\xf8\xf1\xf2evv\xc6\x90"
              b"\x10y\xf9\x03\x07DD\x18\xbf~\r\x0c\xb4\xb5uv\x06\x00\xa1\xe2\n\xb7W\xa8v\x15"
              b"\x00\x00\x00\x00IEND\xaeB`\x82")


def test_a_png_texture_with_a_broken_chunk_is_one_clear_error(tmp_path, renderer):
    (tmp_path / "input.png").write_bytes(BROKEN_PNG)
    (tmp_path / "s.toml").write_text('[camera]\nposition = [0.0, 0.0, 4.0]\nwidth = 8\n'
                                     'height = 8\n[[objects]]\nshape = "sphere"\n'
                                     'texture = "input.png"\n')
    with pytest.raises(SceneError, match=r"cannot read texture .*input.png: broken PNG file"):
        renderer.render(tbuffer.load_scene(tmp_path / "s.toml"))
