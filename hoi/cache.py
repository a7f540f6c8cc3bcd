"""A machine-local cache for derived files (hand URDF, convex decompositions).

Entries are named by the hash of what they derive from, so a stale entry is never read; deleting the
folder is always safe. `GRASPLINE_CACHE` moves it (default `~/.cache/graspline`).
"""
import os
from pathlib import Path


def cache_dir(*parts: str) -> Path:
    root = Path(os.environ.get("GRASPLINE_CACHE") or Path.home() / ".cache" / "graspline")
    path = root.joinpath(*parts)
    path.mkdir(parents=True, exist_ok=True)
    return path
