"""Errors a user can cause. The CLI prints these as one line and exits non-zero, no traceback."""
import sys
from pathlib import Path

# The model and the renderers: a warning names the first line outside them (a tool's, a
# test's, the user's), however deep the render went (prepare, upload, frame, pass).
_LIBRARY_DIRS = frozenset(str(d) for d in (Path(__file__).resolve().parent,
                                           Path(__file__).resolve().parent / "pipeline",
                                           Path(__file__).resolve().parents[1] / "raytrace_ref"))


def caller_stacklevel() -> int:
    """warnings.warn's stacklevel, for a warning issued by this function's caller, of the
    first frame outside the model and the renderers."""
    frame, level = sys._getframe(1), 1
    while frame.f_back is not None and str(Path(frame.f_code.co_filename).resolve().parent) \
            in _LIBRARY_DIRS:
        frame, level = frame.f_back, level + 1
    return level


class TBufferError(Exception):
    """Base class of all user-facing errors (bad input, missing files, device limits)."""


class SceneError(TBufferError):
    """A scene file or scene parameter is malformed or physically impossible."""


class DeviceError(TBufferError):
    """The OpenCL device cannot run the job (no device, build failure, out of memory)."""
