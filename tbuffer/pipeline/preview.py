"""The 8-bit preview of a PNG output, which resolve writes beside RGB where a frame asks for
it (cl/tb_preview.h): its lookup table, packed for the device and sent up once per setting.

Resolve looks the preview up in image.preview_table's tables while the frame's RGB is in
its registers and cache: the same bytes as image.preview_rgb8_fast on the host, and a batch
writing PNGs then only filters and deflates (tbuffer/tools/batch.py)."""
from __future__ import annotations

import numpy as np

FINITE_BUCKETS = 0x7F80   # top-16-bit buckets of the positive finite floats (then inf, NaN)
NO_STEP = 0x10000         # a packed entry's step that no float's low 16 bits reach


def packed_table(start: np.ndarray, step: np.ndarray) -> tuple[np.ndarray, int, int]:
    """(table uint32, first, last) of cl/tb_preview.h for image.preview_table's (start,
    step): the buckets between the last one that is 0 throughout and the first one that is
    255 throughout, one entry each (start << 17 | its step's low 16 bits, or NO_STEP),
    behind one entry for all buckets below and before one for all finite ones above. Checked
    against the tables for every bucket: a table it cannot hold is a ValueError."""
    s, t = start[:FINITE_BUCKETS].astype(np.uint32), step[:FINITE_BUCKETS]
    stepped = ~np.isnan(t)
    varying = np.nonzero((s > 0) | stepped)[0]
    lo = int(varying[0]) if len(varying) else FINITE_BUCKETS
    full = np.nonzero(s == 255)[0]
    hi = int(full[0]) if len(full) else FINITE_BUCKETS
    low = np.where(stepped[lo:hi], t[lo:hi].view(np.uint32) & 0xFFFF, NO_STEP)
    table = np.concatenate([[NO_STEP], (s[lo:hi] << 17) | low,
                            [(255 << 17) | NO_STEP]]).astype(np.uint32)
    first, last = lo - 1, len(table) - 1
    # what the kernel reads for each finite bucket, against the tables themselves
    entry = table[np.clip(np.arange(FINITE_BUCKETS) - first, 0, last)]
    same_steps = np.where(stepped, (entry & 0x1FFFF) == (t.view(np.uint32) & 0xFFFF),
                          (entry & 0x1FFFF) == NO_STEP)
    if not (np.array_equal(entry >> 17, s) and same_steps.all()
            and not start[FINITE_BUCKETS:].any() and np.isnan(step[FINITE_BUCKETS:]).all()):
        raise ValueError("a preview table that cl/tb_preview.h's compact table cannot hold")
    return table, first, last


class PreviewTables:
    """The device's preview table: resolve's preview_table and preview_range arguments."""

    def __init__(self):
        self._settings = None                  # the settings whose table is on the device
        self._range = None

    def arguments(self, queue, buffers, settings, tables) -> tuple:
        """(preview_table, preview_range) for a pass that makes the preview of `settings`:
        tables, image.preview_table's (start, step) for them, packed and sent up when the
        settings change."""
        if settings != self._settings:
            table, first, last = packed_table(*tables)
            buffers.upload(queue, "preview_table", table)
            self._settings = settings
            self._range = np.array([1, first, last, 0], np.int32)
        return buffers.get("preview_table", 16), self._range
