"""Kernel arguments by name.

A host call names every argument of a kernel; their order is the one the kernel's
`__kernel void name(...)` signature in cl/ declares, read from the source. So a parameter
added, removed or renamed on either side fails loudly (KernelArgumentError), and a
reordered signature binds each buffer to its own parameter, where a positional call would
bind it to its neighbour's.
"""
from __future__ import annotations

import re
from functools import lru_cache

from .launcher import KernelArgumentError
from .opencl import kernel_source

__all__ = ["KernelArgumentError", "kernel_parameters", "ordered_args", "parameters_of"]

COMMENT = re.compile(r"/\*.*?\*/|//[^\n]*", re.S)
NAME = re.compile(r"([A-Za-z_]\w*)\s*(?:\[[^\]]*\])?\s*$")   # last identifier (an array's too)


def parameters_of(source: str, kernel: str) -> tuple[str, ...]:
    """The parameter names of `__kernel void kernel(...)` in OpenCL C source, in order."""
    code = COMMENT.sub(" ", source)
    found = re.search(r"__kernel\s+void\s+" + re.escape(kernel) + r"\s*\(([^)]*)\)", code)
    if found is None:
        raise KernelArgumentError(f"no `__kernel void {kernel}(...)` in the source")
    names = []
    for declaration in found.group(1).split(","):
        if not declaration.strip() or declaration.strip() == "void":
            continue
        name = NAME.search(declaration.strip())
        if name is None:
            raise KernelArgumentError(f"{kernel}: cannot read a parameter name in "
                                      f"{declaration.strip()!r}")
        names.append(name.group(1))
    return tuple(names)


@lru_cache(maxsize=None)
def kernel_parameters(file: str, kernel: str) -> tuple[str, ...]:
    """The parameter names of kernel `kernel` in cl/<file> (includes inlined), in order."""
    return parameters_of(kernel_source(file), kernel)


def ordered_args(file: str, kernel: str, **named) -> list:
    """The values of `named` in the order of kernel's parameters in cl/<file>; every
    parameter must be named once, and nothing else."""
    parameters = kernel_parameters(file, kernel)
    if named.keys() != _parameter_set(file, kernel):
        missing = [p for p in parameters if p not in named]
        unknown = [k for k in named if k not in parameters]
        raise KernelArgumentError(f"cl/{file} {kernel}: arguments not passed: {missing}; "
                                  f"not parameters of the kernel: {unknown}")
    return [named[p] for p in parameters]


@lru_cache(maxsize=None)
def _parameter_set(file: str, kernel: str) -> frozenset:
    """kernel_parameters as a set (ordered_args compares every call's names with it)."""
    return frozenset(kernel_parameters(file, kernel))
