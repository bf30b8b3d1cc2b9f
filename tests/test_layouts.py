"""The host's struct dtypes (tbuffer/pipeline/layouts.py, derived from cl/tb_types.h and
cl/tb_spectral.h) against the C structs: the same members in the same order (read here by
a second, independent parser), and on the device (cl/layout_check.cl) the same sizeof and
offsetof for every struct and member."""
import re

import numpy as np

from tbuffer.pipeline import layouts
from tbuffer.pipeline.opencl import kernel_dir

HEADERS = ("tb_types.h", "tb_spectral.h")
DEVICE_ONLY = {"TbDopplerSum"}     # kernel-private accumulators: the host never sees them
STRUCT = re.compile(r"typedef\s+struct\s*\{(.*?)\}\s*(\w+)\s*;", re.S)


def c_members(text: str) -> dict[str, list[str]]:
    """Struct name -> its member names in order, read from C header text."""
    text = re.sub(r"/\*.*?\*/", "", text, flags=re.S)
    text = re.sub(r"//[^\n]*", "", text)
    structs = {}
    for body, name in STRUCT.findall(text):
        members = []
        for decl in body.split(";"):
            words = decl.split(None, 1)
            if len(words) < 2:
                continue
            members += [re.sub(r"\[.*?\]", "", m).strip() for m in words[1].split(",")]
        structs[name] = members
    return structs


def header_structs() -> dict[str, list[str]]:
    out = {}
    for h in HEADERS:
        out.update(c_members((kernel_dir() / h).read_text()))
    return out


def test_every_header_struct_has_a_dtype_with_its_members_in_order():
    structs = header_structs()
    assert set(structs) - DEVICE_ONLY == set(layouts.STRUCTS)
    for name in layouts.STRUCTS:
        members = structs[name]
        assert list(layouts.STRUCTS[name].names) == members, name


def test_member_parsers_see_an_added_member():
    """A member added to the header (even into padding) is seen by both parsers: this
    test's, and the one layouts.py derives the dtypes with (which keeps its C type)."""
    text = (kernel_dir() / "tb_types.h").read_text().replace(
        "    int slices;", "    int slices;\n    int added;  /* comment; */")
    assert c_members(text)["ShadowInfo"] != list(layouts.SHADOW_INFO.names)
    derived = dict(layouts.c_structs(text))["ShadowInfo"]
    assert ("added", "int") in derived and ("unused", "int", 2) in derived
    assert len(derived) == len(layouts.SHADOW_INFO.names) + 1


def layout_entries():
    """(struct, member or None, host value) for every struct and member of the dtypes."""
    entries = []
    for name, dtype in layouts.STRUCTS.items():
        entries.append((name, None, dtype.itemsize))
        for field in dtype.names:
            entries.append((name, field, dtype.fields[field][1]))
    return entries


def test_sizes_and_offsets_match_the_device(renderer):
    import pyopencl as cl
    entries = layout_entries()
    layout = "".join(f"M({s},{m})" if m else f"S({s})" for s, m, _ in entries)
    kernel = renderer.programs.kernel("layout_check.cl", "layout_check", TB_LAYOUT=layout)
    out = np.zeros(len(entries), np.uint64)
    buf = cl.Buffer(renderer.context, cl.mem_flags.WRITE_ONLY, out.nbytes)
    kernel(renderer.queue, (1,), None, buf)
    cl.enqueue_copy(renderer.queue, out, buf)
    device = {(s, m): int(v) for (s, m, _), v in zip(entries, out)}
    host = {(s, m): v for s, m, v in entries}
    assert device == host


def test_float4_members_are_16_byte_aligned():
    for name, dtype in layouts.STRUCTS.items():
        for field in dtype.names:
            sub, offset = dtype.fields[field][:2]
            if sub.shape and sub.shape[-1] == 4 and sub.base in (np.float32, np.int32):
                assert offset % 16 == 0, (name, field)
