"""Output files and folders of the bench and paper commands: checked before a run, written
atomically."""
from __future__ import annotations

import json
import os
from pathlib import Path


from ...errors import TBufferError
from ...image import atomic_output


# ----------------------------------------------------------------------------- output

def prepare_folder(folder, option: str) -> Path:
    """Create `folder` (its parent must exist); a clear TBufferError when it cannot be used."""
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise TBufferError(f"{option} {folder}: exists and is not a folder")
    if not folder.exists():
        parent = folder.parent if str(folder.parent) else Path(".")
        if not parent.is_dir():
            raise TBufferError(f"{option} {folder}: parent folder {parent} does not exist")
        try:
            folder.mkdir()
        except OSError as e:
            raise TBufferError(f"{option} {folder}: cannot create folder ({e.strerror})") from None
    if not os.access(folder, os.W_OK | os.X_OK):
        raise TBufferError(f"{option} {folder}: folder is not writable")
    return folder


def check_output_file(path, option: str) -> Path:
    path = Path(path)
    if path.is_dir():
        raise TBufferError(f"{option} {path}: is a folder, expected a file name")
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise TBufferError(f"{option} {path}: folder {parent} does not exist")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise TBufferError(f"{option} {path}: folder {parent} is not writable")
    return path


def _json_default(o):
    try:
        import numpy as np
        if isinstance(o, np.generic):
            return o.item()
        if isinstance(o, np.ndarray):
            return o.tolist()
    except ImportError:
        pass
    return str(o)


def write_text(path, text: str) -> Path:
    path = Path(path)
    with atomic_output(path) as tmp:
        tmp.write_text(text)
    return path


def write_json(path, data) -> Path:
    return write_text(path, json.dumps(data, indent=2, default=_json_default) + "\n")
