"""The device probe's child process (devices.run_probe starts it: a driver that crashes or
hangs costs only this process): builds cl/probe.cl on one device, runs it and checks every
value, then makes a Renderer there, whose programs are the parent's next builds."""
from __future__ import annotations

import json
import sys

from ..errors import DeviceError
from . import devices
from .opencl import BUILD_FLAGS, ProgramCache
from .renderer import Renderer


def probe_here(index: str, identity: str) -> dict:
    """The child's side: build cl/probe.cl on device `index`, run it, check every value."""
    import numpy as np
    import pyopencl as cl
    found = [c for c in devices.candidates() if c.index == index]
    if not found or found[0].identity() != identity:
        return {"ok": False, "reason": "the device list changed while probing", "verdict": False}
    context = cl.Context([found[0].device])
    try:        # (built as the renderer builds its programs: the same options and errors)
        probe = ProgramCache(context).kernel("probe.cl", "probe", flags=BUILD_FLAGS)
    except DeviceError as e:
        return {"ok": False, "reason": devices.build_failure_reason(str(e), found[0])}
    queue = cl.CommandQueue(context)
    mf = cl.mem_flags
    keys = np.zeros(4, np.uint64)
    sums = np.zeros(devices.PROBE_ITEMS, np.float32)
    keys_buf = cl.Buffer(context, mf.READ_WRITE | mf.COPY_HOST_PTR, hostbuf=keys)
    sums_buf = cl.Buffer(context, mf.WRITE_ONLY, sums.nbytes)
    probe(queue, (devices.PROBE_ITEMS,), None, keys_buf, sums_buf)
    cl.enqueue_copy(queue, keys, keys_buf)
    cl.enqueue_copy(queue, sums, sums_buf)
    queue.finish()
    expected_sums = (136.0 * np.arange(1, devices.PROBE_ITEMS + 1)).astype(np.float32)
    first = expected_sums[:4].view(np.uint32)
    expected_keys = ((~first).astype(np.uint64) << np.uint64(32)) | np.arange(4, dtype=np.uint64)
    if not np.array_equal(sums, expected_sums):
        return {"ok": False, "reason": "the probe ran but its float16 lane sums were wrong"}
    if not np.array_equal(keys, expected_keys):
        return {"ok": False, "reason": "the probe ran but its 64-bit atom_max results were wrong"}
    # ... and the renderer's own programs build: the same builds as the parent's next, which
    # then come from the runtime's cache (PoCL's, pyopencl's), so this costs no time overall
    try:
        Renderer(context=context)
    except DeviceError as e:
        return {"ok": False, "reason": devices.build_failure_reason(str(e), found[0],
                                                                    "the T-Buffer's kernels")}
    return {"ok": True, "reason": ""}


def main(argv: list[str]) -> int:
    """python -m tbuffer.pipeline.probe P:D IDENTITY. Prints one JSON line {ok, reason}."""
    if len(argv) != 2:
        print("usage: python -m tbuffer.pipeline.probe P:D IDENTITY", file=sys.stderr)
        return 2
    print(json.dumps(probe_here(argv[0], argv[1])))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
