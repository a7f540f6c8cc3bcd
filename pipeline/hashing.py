"""Content hashes of files and folders, with a stat cache so unchanged files are never re-read.

A file's entry is keyed by (path, size, mtime_ns, inode): a rewrite in place changes mtime, a
replacement changes the inode, so a hit means the bytes are the ones hashed before.
"""
from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

CHUNK = 1 << 20


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(CHUNK):
            h.update(chunk)
    return h.hexdigest()


def sha256_text(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()


class HashCache:
    """A JSON file of {abs path: [size, mtime_ns, inode, sha256]}; saved only when it changed."""

    def __init__(self, path: Path):
        self.path = path
        self.dirty = False
        self.updated: dict[str, list] = {}  # entries this process added or changed (a build hands them back)
        try:
            self.entries: dict[str, list] = json.loads(path.read_text())
        except (FileNotFoundError, ValueError):
            self.entries = {}

    def file_hash(self, path: str | Path, st: os.stat_result | None = None) -> str:
        """The file's sha256, from the cache when its stamp is unchanged (`st`: its stat, if at hand).
        Entries are keyed by the absolute path, not the resolved one: resolving costs a system call per
        path component, which dominated a no-op run; a path reached through a symlink is merely hashed
        once more under its own name."""
        st = st or os.stat(path)
        stamp = [st.st_size, st.st_mtime_ns, st.st_ino]
        key = os.path.abspath(path)
        entry = self.entries.get(key)
        if entry and entry[:3] == stamp:
            return entry[3]
        digest = sha256_file(path)
        self._set(key, stamp + [digest])
        return digest

    def remember(self, path: Path, digest: str) -> None:
        """Record a hash computed elsewhere (for files just written)."""
        st = path.stat()
        self._set(os.path.abspath(path), [st.st_size, st.st_mtime_ns, st.st_ino, digest])

    def merge(self, entries: dict[str, list]) -> None:
        """Take in entries another process computed (a stage built in its own process)."""
        for key, entry in entries.items():
            self._set(key, entry)

    def _set(self, key: str, entry: list) -> None:
        if self.entries.get(key) != entry:
            self.entries[key] = entry
            self.updated[key] = entry
            self.dirty = True

    def tree_hash(self, root: Path) -> str:
        """Hash of a file or a folder: relative paths and content hashes, in sorted order."""
        if not root.exists():
            return "missing"
        if root.is_file():
            return self.file_hash(root)
        lines = []
        for dirpath, dirnames, filenames in os.walk(root):
            dirnames[:] = sorted(d for d in dirnames if not d.startswith("."))
            for name in sorted(filenames):
                if name.startswith("."):
                    continue
                path = Path(dirpath, name)
                lines.append(f"{path.relative_to(root).as_posix()}\0{self.file_hash(path)}\n")
        return sha256_text("".join(lines))

    def save(self) -> None:
        if not self.dirty:
            return
        save_cache(self.path, self.entries)
        self.dirty = False


def save_cache(path: Path, obj) -> None:
    """Write a cache file atomically (compact JSON): a reader sees the old file or the new one."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(obj, separators=(",", ":")))
    os.replace(tmp, path)
