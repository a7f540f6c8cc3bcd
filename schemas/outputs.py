"""What a stage must write, declared once beside its layout, and checked by the engine before commit.

A stage's declaration is a tuple of `Table`, `Array` and `File` entries (e.g. `schemas.ingest.OUTPUTS`).
Paths are relative to the artifact and may hold `*` (shard files): a pattern must match at least one
file unless the entry is optional. The engine calls `check(folder, outputs)` on the staged artifact;
any problem fails the stage, naming the file and the column, and nothing is committed.

Column types are the names of `ARROW_TYPES`; `arrow_schema` turns a column table into the pyarrow
schema that writers pass to `pq.write_table`, so a table's declared and written types are one thing.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

TYPE_NAMES = ("string", "bool", "int16", "int32", "int64", "float16", "float32", "float64")


@dataclass(frozen=True)
class Table:
    """A Parquet table with these columns (name -> one of TYPE_NAMES), in any order; extra columns are
    an error too. Float columns may not hold NaN unless named in `nan_allowed`."""

    path: str
    columns: dict[str, str]
    nan_allowed: tuple[str, ...] = ()
    optional: bool = False


@dataclass(frozen=True)
class Array:
    """A `.npy` array of this dtype (numpy name) and rank; NaN is an error unless `nan_allowed`."""

    path: str
    dtype: str
    ndim: int
    nan_allowed: bool = False
    optional: bool = False


@dataclass(frozen=True)
class File:
    """Any other file (JSON, weights, HTML, PNG): it must exist and not be empty."""

    path: str
    optional: bool = False


def arrow_schema(columns: dict[str, str]):
    """The pyarrow schema of a column table, in the table's order."""
    import pyarrow as pa

    types = {"string": pa.string(), "bool": pa.bool_(), "int16": pa.int16(), "int32": pa.int32(),
             "int64": pa.int64(), "float16": pa.float16(), "float32": pa.float32(), "float64": pa.float64()}
    unknown = [kind for kind in columns.values() if kind not in types]
    if unknown:
        raise ValueError(f"unknown column type(s) {unknown}; expected one of {', '.join(TYPE_NAMES)}")
    return pa.schema([(name, types[kind]) for name, kind in columns.items()])


def check(folder: Path, outputs) -> list[str]:
    """Every way the files under `folder` fall short of `outputs`, as '<file>: <problem>' lines."""
    problems = []
    for entry in outputs:
        paths = sorted(folder.glob(entry.path)) if "*" in entry.path else [folder / entry.path]
        paths = [p for p in paths if p.is_file()]
        if not paths:
            if not entry.optional:
                problems.append(f"{entry.path}: missing")
            continue
        for path in paths:
            where = path.relative_to(folder).as_posix()
            problems += [f"{where}: {problem}" for problem in _check_file(path, entry)]
    return problems


def _check_file(path: Path, entry) -> list[str]:
    if isinstance(entry, Table):
        return _check_table(path, entry)
    if isinstance(entry, Array):
        return _check_array(path, entry)
    return [] if path.stat().st_size else ["empty"]


def _check_table(path: Path, entry: Table) -> list[str]:
    import pyarrow.compute as pc
    import pyarrow.parquet as pq

    try:
        written = pq.read_schema(path)
    except Exception as e:  # an unreadable file is the stage's fault, said as such
        return [f"not a readable Parquet file ({e})"]
    expected = arrow_schema(entry.columns)
    problems = [f"column {name!r} missing" for name in entry.columns if name not in written.names]
    problems += [f"column {name!r} is not declared" for name in written.names if name not in entry.columns]
    floats = []
    for field in expected:
        if field.name not in written.names:
            continue
        got = written.field(field.name).type
        if got != field.type:
            problems.append(f"column {field.name!r} has type {got}, declared {field.type}")
        elif entry.columns[field.name].startswith("float") and field.name not in entry.nan_allowed:
            floats.append(field.name)
    if floats:
        table = pq.read_table(path, columns=floats)
        for name in floats:
            nans = pc.sum(pc.is_nan(table[name])).as_py() or 0
            if nans:
                problems.append(f"column {name!r} holds {nans} NaN (not allowed)")
    return problems


def _check_array(path: Path, entry: Array) -> list[str]:
    import numpy as np

    try:
        array = np.load(path, mmap_mode="r", allow_pickle=False)
    except Exception as e:
        return [f"not a readable .npy array ({e})"]
    problems = []
    if array.dtype != np.dtype(entry.dtype):
        problems.append(f"dtype {array.dtype}, declared {entry.dtype}")
    if array.ndim != entry.ndim:
        problems.append(f"rank {array.ndim} (shape {array.shape}), declared {entry.ndim}")
    if not entry.nan_allowed and array.dtype.kind == "f" and array.size:
        nans = int(np.isnan(array).sum())
        if nans:
            problems.append(f"holds {nans} NaN (not allowed)")
    return problems
