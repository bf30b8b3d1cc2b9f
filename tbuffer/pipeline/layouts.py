"""numpy dtypes of the structs the host fills or sizes, derived from cl/tb_types.h (and
DopplerView of cl/tb_spectral.h).

The C headers are the only place a layout is written: this module reads each struct's
members (name, OpenCL C type, array length) from the header text and derives every offset
from the OpenCL alignment rules (a vector of n components is aligned to n times its
component, three counting as four; a struct to its largest member; its size rounded up to
that). tests/test_layouts.py checks every struct's size and every member's offset on the
device (cl/layout_check.cl), so a rule this module gets wrong fails the tests.

Packers fill records by member name: `rec["c"] = ...`, `rec["x_from"] = [x, y, z, t]`. A
float4 or int4 member is a (4,) subarray; what its w holds is said in the header.
"""
from __future__ import annotations

import re

import numpy as np

from .opencl import kernel_dir

# OpenCL C scalar types and their numpy equivalents
SCALARS = {"float": np.float32, "int": np.int32, "uint": np.uint32}


def member_type(ctype: str):
    """(numpy dtype, alignment in bytes) of an OpenCL C member type: float, int4, or a
    struct defined here."""
    if ctype in STRUCTS:
        dtype = STRUCTS[ctype]
        return dtype, dtype.metadata["align"]
    base = ctype.rstrip("0123456789")
    n = int(ctype[len(base):] or 1)
    scalar = np.dtype(SCALARS[base])
    if n == 1:
        return scalar, scalar.itemsize
    return np.dtype((scalar, (n,))), scalar.itemsize * (4 if n == 3 else n)


def cl_struct(name: str, members) -> np.dtype:
    """The dtype of C struct `name`: members (member name, C type[, array length]) in order."""
    names, formats, offsets, offset, align = [], [], [], 0, 1
    for member in members:
        field, ctype, count = (*member, None)[:3]
        dtype, a = member_type(ctype)
        if count is not None:
            dtype = np.dtype((dtype, (count,)))
        offset = -(-offset // a) * a
        names.append(field)
        formats.append(dtype)
        offsets.append(offset)
        offset += dtype.itemsize
        align = max(align, a)
    dtype = np.dtype({"names": names, "formats": formats, "offsets": offsets,
                      "itemsize": -(-offset // align) * align},
                     metadata={"c_name": name, "align": align})
    STRUCTS[name] = dtype
    return dtype


STRUCTS: dict[str, np.dtype] = {}

# The headers whose structs the host sees, and which of their structs (None: all); the
# others are kernel-private (TbDopplerSum: an accumulator of the Doppler shading).
HOST_STRUCTS = (("tb_types.h", None), ("tb_spectral.h", ("DopplerView",)))
STRUCT = re.compile(r"typedef\s+struct\s*\{(.*?)\}\s*(\w+)\s*;", re.S)
MEMBER = re.compile(r"(\w+)\s*(?:\[\s*(\d+)\s*\])?")


def c_structs(text: str) -> list:
    """[(struct name, [(member name, C type[, array length]), ...]), ...] of the
    `typedef struct { ... } Name;` definitions of C header text, in order."""
    text = re.sub(r"/\*.*?\*/", " ", text, flags=re.S)
    text = re.sub(r"//[^\n]*", " ", text)
    structs = []
    for body, name in STRUCT.findall(text):
        members = []
        for decl in filter(None, (d.strip() for d in body.split(";"))):
            ctype, names = decl.split(None, 1)
            for declarator in names.split(","):
                field, count = MEMBER.fullmatch(declarator.strip()).groups()
                members.append((field, ctype) if count is None else (field, ctype, int(count)))
        structs.append((name, members))
    return structs


for _header, _wanted in HOST_STRUCTS:
    for _name, _members in c_structs((kernel_dir() / _header).read_text()):
        if _wanted is None or _name in _wanted:
            cl_struct(_name, _members)

VIEW = STRUCTS["View"]
FRAME_VIEW = STRUCTS["FrameView"]
TRI_RECORD = STRUCTS["TriRecord"]
TRI_SHADING = STRUCTS["TriShading"]
TEXTURE_INFO = STRUCTS["TextureInfo"]
TRI_ROWS = STRUCTS["TriRows"]
TRI_SETUP = STRUCTS["TriSetup"]
LIGHT_DATA = STRUCTS["LightData"]
SHADOW_INFO = STRUCTS["ShadowInfo"]
DOPPLER_VIEW = STRUCTS["DopplerView"]


def records(dtype: np.dtype, n: int = 1) -> np.ndarray:
    """n zeroed records of `dtype` (index [0] for one struct)."""
    return np.zeros(n, dtype)
