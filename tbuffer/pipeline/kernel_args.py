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

from .opencl import kernel_source

COMMENT = re.compile(r"/\*.*?\*/|//[^\n]*", re.S)
NAME = re.compile(r"([A-Za-z_]\w*)\s*(?:\[[^\]]*\])?\s*$")   # last identifier (an array's too)


class KernelArgumentError(TypeError):
    """A host call's argument names differ from the kernel's parameter names."""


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
    if len(named) != len(parameters) or any(p not in named for p in parameters):
        missing = [p for p in parameters if p not in named]
        unknown = [k for k in named if k not in parameters]
        raise KernelArgumentError(f"cl/{file} {kernel}: arguments not passed: {missing}; "
                                  f"not parameters of the kernel: {unknown}")
    return [named[p] for p in parameters]


def _arg_key(value):
    """What identifies a kernel argument's value: a memory object's cl_mem handle (no
    reference kept: a freed buffer's handle reused by a new one names that very buffer to
    the runtime), a scalar's type and bytes (NaN included), None as is."""
    handle = getattr(value, "int_ptr", None)
    if handle is not None:
        return handle
    if value is None:
        return None
    return type(value), value.tobytes()


class Launcher:
    """A kernel called as pyopencl's (`kernel(queue, global_size, local_size, *args)`),
    which sets only the arguments that changed since its last launch: a frame's stages pass
    the same buffers every frame, and each clSetKernelArg through pyopencl costs ~1 us (the
    resolve kernel's 28: ~30 us a frame). Anything else is the kernel's (function_name...)."""

    def __init__(self, kernel):
        self.kernel = kernel
        self.num_args = kernel.num_args
        self._set_arg = kernel.set_arg
        self._keys: list = [object()] * self.num_args    # nothing set yet

    def __getattr__(self, name):
        return getattr(self.kernel, name)

    def __call__(self, queue, global_size, local_size, *args):
        import pyopencl as cl
        if len(args) != self.num_args:
            raise KernelArgumentError(f"{self.kernel.function_name}: {len(args)} arguments "
                                      f"given, the kernel takes {self.num_args}")
        keys = self._keys
        for i, value in enumerate(args):
            key = _arg_key(value)
            if key != keys[i]:
                # (the key is kept only once the runtime took the value)
                self._set_arg(i, value)
                keys[i] = key
        return cl.enqueue_nd_range_kernel(queue, self.kernel, global_size, local_size)
