"""Stage 7 host side, on request: a frame's 8-bit preview (cl/preview.cl) for PNG outputs.

The device looks the preview up in image.preview_table's tables while the frame is still
on it, the same bytes as image.preview_rgb8_fast on the host: a batch writing PNGs then
only filters and deflates (tbuffer/tools/batch.py)."""
from __future__ import annotations

import numpy as np

from .kernel_args import ordered_args

LOCAL_SIZE = 64       # work-items per work-group (a float each)


class PreviewStage:
    def __init__(self, programs):
        self.programs = programs
        self._kernel = None           # built on first use: most frames want no preview
        self._settings = None         # the settings whose tables are on the device

    def run(self, queue, buffers, settings, table, rgb, rgb8, count: int):
        """Enqueues rgb8[i] = the preview of rgb[i], i < count (device buffers: float32 and
        uint8); settings: what table (image.preview_table's (start, step)) is the tables of,
        which go up only when it changes. Returns the kernel's event."""
        if self._kernel is None:
            self._kernel = self.programs.kernel("preview.cl", "preview_rgb8")
        start, step = table
        if settings != self._settings:
            buffers.upload(queue, "preview_start", start)
            buffers.upload(queue, "preview_step", step)
            self._settings = settings
        args = ordered_args("preview.cl", "preview_rgb8", rgb=rgb, rgb8=rgb8,
                            start=buffers.get("preview_start", start.nbytes),
                            step=buffers.get("preview_step", step.nbytes), count=np.uint32(count))
        groups = max(-(-count // LOCAL_SIZE), 1)
        return self._kernel(queue, (groups * LOCAL_SIZE,), (LOCAL_SIZE,), *args)
