"""write_exr / Image.save for EXR: every channel comes back bit for bit through every
lossless compression, read straight with the OpenEXR module (names, types and bits), and a
write that fails leaves neither a file nor a temporary behind (and an older file untouched)."""
from pathlib import Path

import numpy as np
import pytest

import tbuffer
from tbuffer.image import EXR_COMPRESSIONS, EXR_ZSTD_STRIP, Image, read_exr, write_exr

# 41 rows: the zstd strips (EXR_ZSTD_STRIP rows) do not divide the height
HEIGHT, WIDTH = 41, 37
SPECIAL_FLOATS = np.array([0.0, -0.0, np.inf, -np.inf, 1e-45, -1e-45, 1.2e-38, 3.4e38,
                           -3.4e38, 1.0, -1.0], np.float32)


def awkward_image(seed: int = 0) -> Image:
    """An image whose float channels hold every kind of float32 (random bit patterns, NaNs
    with payloads, signed zeros, infinities, subnormals) and whose uint32 channels span the
    whole range (background 2^32 - 1 included)."""
    rng = np.random.default_rng(seed)

    def floats(*shape):
        bits = rng.integers(0, 2**32, size=shape, dtype=np.uint32)
        a = bits.view(np.float32)
        flat = a.reshape(-1)
        flat[:SPECIAL_FLOATS.size] = SPECIAL_FLOATS
        flat[-3:] = np.array([0x7FC00001, 0xFFBADBAD, 0x7F800001], np.uint32).view(np.float32)
        return a

    def uints():
        a = rng.integers(0, 2**32, size=(HEIGHT, WIDTH), dtype=np.uint32)
        a.reshape(-1)[:3] = [0, 1, 2**32 - 1]
        return a
    rgb = np.ascontiguousarray(np.moveaxis(floats(3, HEIGHT, WIDTH), 0, -1))
    return Image(rgb=rgb, t=floats(HEIGHT, WIDTH), z=floats(HEIGHT, WIDTH), prim_id=uints(),
                 obj_id=uints(), extra={"D": floats(HEIGHT, WIDTH)},
                 info={"renderer": "test", "note": "ünïcode"})


def module_channels(path: Path) -> dict:
    import OpenEXR
    with OpenEXR.File(str(path), separate_channels=True) as f:
        return {name: np.array(c.pixels) for name, c in f.channels().items()}


@pytest.mark.parametrize("compression", EXR_COMPRESSIONS)
def test_every_channel_round_trips_bit_for_bit(tmp_path, compression):
    img = awkward_image()
    path = img.save(tmp_path / f"{compression}.exr", exr_compression=compression)
    got = module_channels(path)
    expected = {"R": img.rgb[..., 0], "G": img.rgb[..., 1], "B": img.rgb[..., 2], "T": img.t,
                "Z": img.z, "ID": img.prim_id, "OBJ": img.obj_id, "D": img.extra["D"]}
    assert sorted(got) == sorted(expected)
    for name, want in expected.items():
        assert got[name].dtype == want.dtype, name           # float32 stays float32, uint32 uint32
        assert got[name].shape == (HEIGHT, WIDTH), name
        assert np.array_equal(got[name].view(np.uint32), want.view(np.uint32)), (compression, name)
    back = read_exr(path)                                     # and through tbuffer's reader
    assert back.info["renderer"] == "test" and back.info["note"] == "ünïcode"
    assert np.array_equal(back.rgb.view(np.uint32), img.rgb.view(np.uint32))
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_zstd_strips_cover_a_height_they_do_not_divide(tmp_path):
    import OpenEXR
    assert HEIGHT % EXR_ZSTD_STRIP
    path = awkward_image(1).save(tmp_path / "z.exr", exr_compression="zstd")
    with OpenEXR.File(str(path)) as f:
        assert f.header()["tiles"].ySize == EXR_ZSTD_STRIP
        assert f.header()["dataWindow"][1].tolist() == [WIDTH - 1, HEIGHT - 1]


def leftovers(folder: Path) -> list:
    return sorted(p.name for p in folder.iterdir())


def test_a_failed_write_leaves_nothing_and_keeps_the_old_file(tmp_path):
    img = awkward_image()
    out = tmp_path / "frame.exr"
    bad = dict(img.exr_planes(), T=np.zeros((HEIGHT + 1, WIDTH), np.float32))   # wrong size
    for compression in ("zstd", "zip"):
        with pytest.raises(Exception):
            write_exr(out, bad, None, compression)
        assert leftovers(tmp_path) == []                      # no file, no temporary
    img.save(out, exr_compression="zstd")
    old = out.read_bytes()
    with pytest.raises(Exception):
        write_exr(out, bad, None, "zstd")
    assert out.read_bytes() == old and leftovers(tmp_path) == ["frame.exr"]


def test_bad_outputs_are_one_message_before_any_file(tmp_path):
    img = awkward_image()
    with pytest.raises(tbuffer.TBufferError, match="does not exist"):
        img.save(tmp_path / "missing" / "x.exr", exr_compression="zstd")
    (tmp_path / "folder.exr").mkdir()
    with pytest.raises(tbuffer.TBufferError, match="is a folder"):
        img.save(tmp_path / "folder.exr", exr_compression="zstd")
    with pytest.raises(tbuffer.TBufferError, match="unknown EXR compression 'dwaa'"):
        img.save(tmp_path / "lossy.exr", exr_compression="dwaa")
    assert leftovers(tmp_path) == ["folder.exr"]
