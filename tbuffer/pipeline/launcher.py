"""Kernel launches that set only the arguments that changed since the kernel's last launch
(ProgramCache.kernel returns kernels as Launchers)."""
from __future__ import annotations


class KernelArgumentError(TypeError):
    """A host call's arguments differ from the kernel's parameters (their names:
    kernel_args.ordered_args; their number: Launcher)."""


def _arg_key(value):
    """What identifies a kernel argument's value: a memory object's cl_mem handle (the
    Launcher holds the object while it is the kernel's argument, so the handle is never
    freed and reused by another object meanwhile), a scalar's type and bytes (NaN
    included), None as is."""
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
        # scalars (numpy values) straight from their bytes: pyopencl's set_arg takes ~11 us
        # for one (it tries the other argument kinds first), its _set_arg_buf ~0.5 us
        self._set_scalar = getattr(kernel, "_set_arg_buf", kernel.set_arg)
        import pyopencl as cl
        self._enqueue = cl.enqueue_nd_range_kernel
        self._keys: list = [object()] * self.num_args    # nothing set yet
        # the values set, held: PoCL resolves a sub-buffer to its parent when the argument
        # is set, so a freed buffer's handle reused by a sub-buffer, left unset, failed its
        # assertion `buf->parent == NULL` at launch (or read freed memory)
        self._values: list = [None] * self.num_args
        self._held_memory: list = [False] * self.num_args   # _values[i] a memory object

    def __getattr__(self, name):
        return getattr(self.kernel, name)

    def __call__(self, queue, global_size, local_size, *args):
        if len(args) != self.num_args:
            raise KernelArgumentError(f"{self.kernel.function_name}: {len(args)} arguments "
                                      f"given, the kernel takes {self.num_args}")
        keys, values, held = self._keys, self._values, self._held_memory
        for i, value in enumerate(args):
            # the very memory object set last time (held, so its handle is its own): no
            # key to compute (a frame passes the same buffers, ~90 arguments in all)
            if held[i] and value is values[i]:
                continue
            key = _arg_key(value)
            if key != keys[i]:
                # (the key is kept only once the runtime took the value)
                scalar = type(key) is tuple
                (self._set_scalar if scalar else self._set_arg)(i, value)
                keys[i] = key
                values[i] = value
                held[i] = key is not None and not scalar
        return self._enqueue(queue, self.kernel, global_size, local_size)
