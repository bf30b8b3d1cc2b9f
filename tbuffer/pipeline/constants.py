"""The whole-number constants the host shares with the kernels, read from cl/tb_types.h.

The header is the only place they are written: every `#define NAME number` there (decimal
or hex) is a constant here, so the host cannot drift from what the kernels were built
with. tests/test_constants.py fails if a Python or kernel source defines one again.
"""
from __future__ import annotations

import re
from functools import lru_cache

from .opencl import kernel_dir

HEADER = "tb_types.h"
# `#define NAME 16` or `#define NAME 0x10000`, a comment or nothing after it (not function
# macros, not floats, not include guards)
DEFINE = re.compile(r"^[ \t]*#[ \t]*define[ \t]+([A-Za-z_]\w*)[ \t]+(0[xX][0-9a-fA-F]+|\d+)"
                    r"(?=[ \t]*(?:/\*|//|$))", re.M)


def parse_defines(text: str) -> dict[str, int]:
    """NAME -> value of the whole-number `#define`s of C source text."""
    return {name: int(value, 0) for name, value in DEFINE.findall(text)}


@lru_cache(maxsize=None)
def header_constants(header: str = HEADER) -> dict[str, int]:
    """The whole-number `#define`s of cl/<header> (read once)."""
    return parse_defines((kernel_dir() / header).read_text())


_DEFINED = header_constants()

# Per-triangle flags (renderer.triangle_flags)
TB_TRANSLUCENT = _DEFINED["TB_TRANSLUCENT"]
TB_CULL_BACK = _DEFINED["TB_CULL_BACK"]
# The triangle stage's lanes and clusters; raster tiles, binning's blocks of them and
# chunks; resolve's runs
LANES = _DEFINED["LANES"]
CLUSTER = _DEFINED["CLUSTER"]
TILE_W = _DEFINED["TILE_W"]
CHUNK = _DEFINED["CHUNK"]
TILE_BLOCK = _DEFINED["TILE_BLOCK"]
TB_RESOLVE_RUN = _DEFINED["TB_RESOLVE_RUN"]
# A candidate's state (its `binned` byte) and the cluster count's flag bit
TB_DROPPED = _DEFINED["TB_DROPPED"]
TB_BINNED = _DEFINED["TB_BINNED"]
TB_ONE_PIXEL = _DEFINED["TB_ONE_PIXEL"]
TB_FEW_PIXELS = _DEFINED["TB_FEW_PIXELS"]
TB_CLUSTER_BINNED = _DEFINED["TB_CLUSTER_BINNED"]
