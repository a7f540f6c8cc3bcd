"""What the page reads of one upstream artifact: its metrics, manifest, tables and files, each None (shown
as "not measured") where the artifact does not hold it."""
from __future__ import annotations

import json
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

from pipeline.store import Artifact


@dataclass(frozen=True)
class Upstream:
    artifact: Artifact

    @property
    def name(self) -> str:
        return self.artifact.stage

    @cached_property
    def metrics(self) -> dict[str, float]:
        return self.artifact.metrics

    @cached_property
    def manifest(self) -> dict:
        return self.artifact.manifest

    def metric(self, name: str) -> float | None:
        return self.metrics.get(name)

    def param(self, name: str):
        return self.manifest.get("params", {}).get(name)

    def timing(self, name: str) -> float | None:
        return self.manifest.get("timings", {}).get(name)

    def file(self, relpath: str) -> Path | None:
        path = self.artifact / relpath
        return path if path.is_file() else None

    def files(self, pattern: str) -> list[Path]:
        return sorted(self.artifact.path.glob(pattern))

    def json(self, relpath: str):
        path = self.file(relpath)
        return None if path is None else json.loads(path.read_text())

    def table(self, relpath: str, columns: list[str] | None = None):
        """A Parquet table as {column: numpy array}, or None when the artifact has no such file."""
        import pyarrow.parquet as pq

        path = self.file(relpath)
        if path is None:
            return None
        table = pq.read_table(path, columns=columns)
        return {name: table.column(name).to_numpy(zero_copy_only=False) for name in table.column_names}


def split_suffix(name: str, suffixes) -> tuple[str, str] | None:
    """("handle-bottle", "Handle-grasp") from "handle-bottle_Handle-grasp": the longest suffix in
    `suffixes` after an underscore, and what precedes it (names hold dashes, so split on the known set)."""
    for suffix in sorted(suffixes, key=len, reverse=True):
        if name.endswith("_" + suffix):
            return name[:-len(suffix) - 1], suffix
    return None


def keyed(metrics: dict[str, float], prefix: str, suffix: str = "") -> dict[str, float]:
    """{middle: value} of the metrics named prefix + middle + suffix."""
    return {k[len(prefix):len(k) - len(suffix)]: v for k, v in metrics.items()
            if k.startswith(prefix) and k.endswith(suffix) and len(k) > len(prefix) + len(suffix)}


def spread(items: list, n: int) -> list:
    """At most `n` of `items`, evenly spaced from first to last (a gallery that spans them all)."""
    if len(items) <= n:
        return list(items)
    return [items[i] for i in sorted({round(k * (len(items) - 1) / max(n - 1, 1)) for k in range(n)})]
