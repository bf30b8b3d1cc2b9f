"""numpy dtypes of the structs the host fills or sizes (cl/tb_types.h, cl/tb_spectral.h).

The C headers are the only place a layout is written; this module names the same members in
the same order with their OpenCL C types, and derives each offset from the OpenCL alignment
rules (a vector of n components is aligned to n times its component, three counting as four;
a struct to its largest member; its size rounded up to that). tests/test_layouts.py checks
every struct's size and every member's offset on the device (cl/layout_check.cl) and that
the members match the header's, so a member added on one side only fails the tests.

Packers fill records by member name: `rec["c"] = ...`, `rec["x_from"] = [x, y, z, t]`. A
float4 or int4 member is a (4,) subarray; what its w holds is said in the header.
"""
from __future__ import annotations

import numpy as np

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

VIEW = cl_struct("View", [
    ("p00", "float4"), ("px", "float4"), ("py", "float4"),
    ("forward", "float4"), ("right", "float4"), ("up", "float4"),
    ("x_from", "float4"),
    ("tan_half_fov_x", "float"), ("tan_half_fov_y", "float"), ("c", "float"), ("ambient", "float"),
    ("background", "float4"),
    ("width", "int"), ("height", "int"), ("tiles_x", "int"), ("tiles_y", "int"),
    ("lights", "int"), ("frames", "int"), ("shading", "int"), ("triangles", "int"),
    ("x_from_lo", "float4"), ("sample", "float4"),
])

FRAME_VIEW = cl_struct("FrameView", [
    ("x_from", "float4"), ("a0", "float4"), ("a1", "float4"), ("a2", "float4"),
    ("gbeta", "float4"), ("bhat", "float4"), ("x_from_lo", "float4"),
    ("beta_hi", "float4"), ("beta_lo", "float4"), ("offset", "float4"),
])

TRI_RECORD = cl_struct("TriRecord", [
    ("v0", "float4"), ("v1", "float4"), ("v2", "float4"), ("normal", "float4"),
])

TRI_SHADING = cl_struct("TriShading", [("n0", "float4"), ("n1", "float4"), ("n2", "float4"),
                                       ("tex_v", "float4"), ("material", "float4")])

TEXTURE_INFO = cl_struct("TextureInfo", [("first", "int"), ("width", "int"), ("height", "int"),
                                         ("unused", "int")])

TRI_ROWS = cl_struct("TriRows", [
    ("num", "float"), ("translucent", "float"), ("first_row", "float"), ("last_row", "float"),
])

TRI_SETUP = cl_struct("TriSetup", [("edge", "float4", 3), ("den", "float4"), ("rows", "TriRows")])

LIGHT_DATA = cl_struct("LightData", [
    ("position", "float4"), ("intensity", "float4"),
    ("spectrum_scale", "float"), ("spectrum_index", "float"), ("unused", "float", 2),
])

SHADOW_INFO = cl_struct("ShadowInfo", [
    ("first_face", "int"), ("first_tile", "int"), ("tiles_per_side", "int"),
    ("face_resolution", "int"),
    ("lift", "float"), ("end_gap", "float"), ("slice_start", "float"), ("slice_length", "float"),
    ("slices", "int"), ("static_planar", "int"), ("unused", "int", 2),
    ("static_plane", "float4"),
])

DOPPLER_VIEW = cl_struct("DopplerView", [
    ("xyz_to_rgb", "float4", 3), ("grid1", "float4"), ("grid2", "float4"),
    ("n1", "int"), ("n2", "int"), ("spectra", "int"), ("searchlight", "int"),
    ("light_table_row", "int"), ("texture_rows", "int"), ("unused", "int", 2),
])


def records(dtype: np.dtype, n: int = 1) -> np.ndarray:
    """n zeroed records of `dtype` (index [0] for one struct)."""
    return np.zeros(n, dtype)


def as_bytes(recs: np.ndarray) -> np.ndarray:
    """The records as the uint8 buffer the kernels read (no copy)."""
    return np.ascontiguousarray(recs).view(np.uint8)
