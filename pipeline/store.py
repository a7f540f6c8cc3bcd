"""The artifact store: `<store>/<stage>/<key>/`, built in a partial folder, committed by rename.

Layout of one stage's folder:
    <key>/manifest.json      written last; its presence means the artifact is complete
    .partial/<key>/          the build in progress (kept after a crash so the rerun resumes)
    .locks/<key>.lock        one writer per key
    current.json             {profile: key} of the last run per profile
    log.jsonl                history: one line per build or change of current key
"""
from __future__ import annotations

import json
import os
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

from pipeline.hashing import HashCache, sha256_file
from schemas.errors import MissingArtifact

MANIFEST = "manifest.json"
METRICS = "metrics.json"
SCRATCH = ("_shards", "_checkpoints")  # kept in the partial folder across crashes, dropped at commit


def write_json_atomic(path: Path, obj) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(obj, indent=1, sort_keys=True) + "\n")
    os.replace(tmp, path)


@dataclass(frozen=True)
class Artifact:
    """A committed artifact, read-only to the stages that read it."""

    stage: str
    key: str
    path: Path

    @property
    def manifest(self) -> dict:
        return json.loads((self.path / MANIFEST).read_text())

    @property
    def metrics(self) -> dict:
        return json.loads((self.path / METRICS).read_text())

    def __truediv__(self, relpath: str) -> Path:
        return self.path / relpath


class Store:
    def __init__(self, root: Path):
        self.root = Path(root)
        self.hashes = HashCache(self.root / ".cache" / "hashes.json")

    def stage_dir(self, stage: str) -> Path:
        return self.root / stage

    def artifact_dir(self, stage: str, key: str) -> Path:
        return self.root / stage / key

    def partial_dir(self, stage: str, key: str) -> Path:
        return self.root / stage / ".partial" / key

    def lock_path(self, stage: str, key: str) -> Path:
        return self.root / stage / ".locks" / f"{key}.lock"

    def artifact(self, stage: str, key: str) -> Artifact:
        return Artifact(stage, key, self.artifact_dir(stage, key))

    # -- validity ---------------------------------------------------------------------------------

    def problem(self, stage: str, key: str, deep: bool = False) -> str | None:
        """None if the artifact is complete and its files match the manifest, else what is wrong.

        The shallow check re-hashes only files whose (size, mtime, inode) changed since they were
        hashed; `deep` re-reads every file.
        """
        folder = self.artifact_dir(stage, key)
        try:
            manifest = json.loads((folder / MANIFEST).read_text())
        except FileNotFoundError:
            return "missing"
        except ValueError:
            return f"{folder / MANIFEST}: not valid JSON"
        if manifest.get("key") != key:
            return f"{folder / MANIFEST}: key {manifest.get('key')!r} does not match its folder"
        base = os.path.join(os.path.abspath(folder), "")  # string paths: pathlib's joins cost more than the stats
        for relpath, entry in manifest["files"].items():
            path = base + relpath
            try:
                st = os.stat(path)
            except FileNotFoundError:
                return f"{path}: missing"
            if st.st_size != entry["size"]:
                return f"{path}: size {st.st_size} B, manifest says {entry['size']} B"
            digest = sha256_file(path) if deep else self.hashes.file_hash(path, st)
            if digest != entry["sha256"]:
                return f"{path}: content hash differs from the manifest"
        return None

    def discard(self, stage: str, key: str) -> None:
        """Remove a damaged artifact so it can be rebuilt (moved aside first: readers never see half)."""
        folder = self.artifact_dir(stage, key)
        trash = self.stage_dir(stage) / ".trash" / f"{key}-{time.time_ns()}"
        trash.parent.mkdir(parents=True, exist_ok=True)
        os.rename(folder, trash)
        shutil.rmtree(trash)

    # -- building ---------------------------------------------------------------------------------

    def open_partial(self, stage: str, key: str) -> Path:
        """The partial folder, cleared of everything but the resumable scratch (shards, checkpoints)."""
        partial = self.partial_dir(stage, key)
        partial.mkdir(parents=True, exist_ok=True)
        for child in partial.iterdir():
            if child.name in SCRATCH:
                continue
            shutil.rmtree(child) if child.is_dir() else child.unlink()
        return partial

    def commit(self, stage: str, key: str, manifest: dict) -> Artifact:
        """Hash the partial folder's files, write the manifest last, and rename it into place."""
        partial = self.partial_dir(stage, key)
        for name in SCRATCH:
            shutil.rmtree(partial / name, ignore_errors=True)
        files = {}
        for path in sorted(p for p in partial.rglob("*") if p.is_file()):
            files[path.relative_to(partial).as_posix()] = {"sha256": sha256_file(path), "size": path.stat().st_size}
        manifest = {**manifest, "files": files}
        for relpath in files:
            _fsync(partial / relpath)
        write_json_atomic(partial / MANIFEST, manifest)
        _fsync(partial / MANIFEST)
        final = self.artifact_dir(stage, key)
        if final.exists():  # a forced rebuild replaces the old artifact
            self.discard(stage, key)
        os.rename(partial, final)
        _fsync_dir(final.parent)
        for relpath, entry in files.items():
            path = final / relpath
            path.chmod(0o444)
            self.hashes.remember(path, entry["sha256"])
        return self.artifact(stage, key)

    # -- current keys and history -----------------------------------------------------------------

    def current(self, stage: str) -> dict[str, str]:
        try:
            return json.loads((self.stage_dir(stage) / "current.json").read_text())
        except FileNotFoundError:
            return {}

    def current_artifact(self, stage: str, profile: str) -> Artifact:
        """The artifact `profile` points at; MissingArtifact when the stage was never built for it."""
        key = self.current(stage).get(profile)
        if not key:
            raise MissingArtifact(self.root, stage, profile)
        return self.artifact(stage, key)

    def set_current(self, stage: str, profile: str, key: str, event: str, **details) -> None:
        """Point `profile` at `key` and log it; writes nothing when it already points there."""
        current = self.current(stage)
        if current.get(profile) == key and event == "up to date":
            return
        self.stage_dir(stage).mkdir(parents=True, exist_ok=True)
        write_json_atomic(self.stage_dir(stage) / "current.json", {**current, profile: key})
        record = {"time": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "profile": profile, "key": key, "event": event,
                  **details}
        with open(self.stage_dir(stage) / "log.jsonl", "a") as f:
            f.write(json.dumps(record, sort_keys=True) + "\n")

    def history(self, stage: str) -> list[dict]:
        try:
            lines = (self.stage_dir(stage) / "log.jsonl").read_text().splitlines()
        except FileNotFoundError:
            return []
        return [json.loads(line) for line in lines if line.strip()]

    def keys(self, stage: str) -> list[str]:
        folder = self.stage_dir(stage)
        if not folder.is_dir():
            return []
        return sorted(p.name for p in folder.iterdir() if p.is_dir() and not p.name.startswith("."))


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
