"""tbuffer's cache folder: small JSON stores of results that are slow to compute and never
change for the same inputs (device probes, fitted reflectance spectra, colour-science's
data: spectral.colour_data), and the Doppler tables (doppler_tables/*.npz:
spectral.cached_doppler_tables).

The folder is $TBUFFER_CACHE_DIR, else $XDG_CACHE_HOME/tbuffer, else ~/.cache/tbuffer. A
store that cannot be read or written is no cache, never an error; a write goes to a
temporary name and is renamed, so a reader never sees half a file (two processes writing at
once: the last one's entries stay, the other's are computed again next time)."""
from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

CACHE_ENV = "TBUFFER_CACHE_DIR"


def cache_dir() -> Path:
    base = os.environ.get(CACHE_ENV) or Path(
        os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "tbuffer"
    return Path(base)


class JsonStore:
    """NAME.json in the cache folder: {key: JSON value}, oldest first; past `limit` entries
    the oldest are dropped."""

    def __init__(self, name: str, limit: int = 10_000):
        self.path = cache_dir() / f"{name}.json"
        self.limit = limit

    def load(self) -> dict:
        try:
            data = json.loads(self.path.read_text())
            return data if isinstance(data, dict) else {}
        except (OSError, ValueError):
            return {}

    def get(self, key: str):
        return self.load().get(key)

    def put(self, key: str, value) -> None:
        self.update({key: value})

    def update(self, entries: dict) -> None:
        data = self.load()
        for key in entries:
            data.pop(key, None)           # re-added last: the newest
        data.update(entries)
        for key in list(data)[:max(len(data) - self.limit, 0)]:
            del data[key]
        write_cache_file(self.path, lambda f: f.write(json.dumps(data, indent=1).encode()))


def write_cache_file(path: Path, write) -> bool:
    """write(f) into a binary file at a temporary name beside `path`, then renamed onto it
    (a reader never sees half a file). False, and no file left, where it cannot be written:
    a cache that cannot be written is no cache, never an error."""
    tmp = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=".part", dir=path.parent)
        with os.fdopen(fd, "wb") as f:
            write(f)
        os.replace(tmp, path)
        return True
    except OSError:
        if tmp is not None:
            Path(tmp).unlink(missing_ok=True)
        return False
