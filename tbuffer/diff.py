"""Public image-comparison API (`tbuffer.diff.compare`); the implementation and the
`tbuffer diff` command live in tbuffer/tools/diff.py."""
from .tools.diff import compare, to_json, write_heatmap, write_strip

__all__ = ["compare", "to_json", "write_heatmap", "write_strip"]
