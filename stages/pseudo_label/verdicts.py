"""Annotators' verdicts on a round's validation sheet: `<reviews>/round-<k>.csv`.

One flat row per reviewed item: sample_id, verdict (correct | wrong | unsure), corrected_label (a class
name or id, only with `wrong`, may stay empty), annotator, created_at (ISO 8601, may stay empty).
Rows with an empty verdict are items not reviewed yet (the sheet's CSV template has one per item).
Other columns (the template's category, predicted_label, confidence) are for people and ignored.
"""
from __future__ import annotations

import csv
import math
import re
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path

from schemas import errors
from schemas.taxonomy import AFFORDANCES, NUM_CLASSES

VERDICTS = ("correct", "wrong", "unsure")
COLUMNS = ("sample_id", "verdict", "corrected_label", "annotator", "created_at")
FILE_NAME = "round-{round}.csv"
FILE_PATTERN = re.compile(r"^round-([1-9][0-9]*)\.csv$")


class VerdictError(errors.VerdictError):
    pass


@dataclass(frozen=True)
class Verdict:
    sample_id: str
    verdict: str
    corrected_label: int | None
    annotator: str
    created_at: str
    line: int


def find_rounds(folder: Path) -> dict[int, Path]:
    """{round: path} of the verdict files in `folder` (none if it is missing); other CSVs are an error."""
    if not folder.is_dir():
        return {}
    rounds = {}
    for path in sorted(folder.iterdir()):
        if path.suffix.lower() != ".csv":
            continue
        match = FILE_PATTERN.match(path.name)
        if not match:
            raise VerdictError(f"{path}: not a verdict file name; expected round-<k>.csv with k = 1, 2, …")
        rounds[int(match.group(1))] = path
    return rounds


def parse_label(text: str) -> int:
    """A class given by id (0–9) or by name (any case)."""
    text = text.strip()
    if text.isdigit() and int(text) < NUM_CLASSES:
        return int(text)
    by_name = {name.lower(): i for i, name in enumerate(AFFORDANCES)}
    if text.lower() in by_name:
        return by_name[text.lower()]
    raise ValueError(f"{text!r} is not a class; expected an id 0–{NUM_CLASSES - 1} or one of {', '.join(AFFORDANCES)}")


def read_round(path: Path, sheet: dict[str, int]) -> list[Verdict]:
    """The reviewed rows of one verdict file, checked against its round's sheet {sample_id: predicted label}."""
    with open(path, newline="", encoding="utf-8-sig") as f:
        reader = csv.DictReader(f)
        missing = [c for c in COLUMNS if c not in (reader.fieldnames or [])]
        if missing:
            raise VerdictError(f"{path}: line 1: missing column(s) {', '.join(missing)}; expected {', '.join(COLUMNS)}")
        seen: dict[str, int] = {}
        out = []
        for row in reader:
            verdict = _read_row(path, reader.line_num, row, sheet, seen)
            if verdict is not None:
                out.append(verdict)
    return out


def _read_row(path: Path, line: int, row: dict, sheet: dict[str, int], seen: dict[str, int]) -> Verdict | None:
    def fail(field: str, why: str):
        raise VerdictError(f"{path}: line {line}: field {field!r}: {why}")

    if None in row:
        fail("(extra)", f"more values than columns: {row[None]!r}")
    sample_id = (row["sample_id"] or "").strip()
    if sample_id not in sheet:
        fail("sample_id", f"{sample_id!r} is not on this round's sheet ({len(sheet)} items); "
                          f"verdicts must come from the sheet of the same run")
    if sample_id in seen:
        fail("sample_id", f"{sample_id!r} is duplicated (first on line {seen[sample_id]})")
    seen[sample_id] = line
    verdict = (row["verdict"] or "").strip().lower()
    corrected = (row["corrected_label"] or "").strip()
    if not verdict:
        if corrected:
            fail("verdict", "empty, but corrected_label is given")
        return None
    if verdict not in VERDICTS:
        fail("verdict", f"{row['verdict']!r}; expected one of {', '.join(VERDICTS)} (or empty: not reviewed)")
    label = None
    if corrected:
        if verdict != "wrong":
            fail("corrected_label", f"given with verdict {verdict!r}; only a 'wrong' verdict takes a corrected label")
        try:
            label = parse_label(corrected)
        except ValueError as e:
            fail("corrected_label", str(e))
        if label == sheet[sample_id]:
            fail("corrected_label", f"{AFFORDANCES[label]} is the predicted class itself; mark the item 'correct'")
    annotator = (row["annotator"] or "").strip()
    if not annotator:
        fail("annotator", "empty; say who reviewed the item")
    created_at = (row["created_at"] or "").strip()
    if created_at:
        try:
            datetime.fromisoformat(created_at.replace("Z", "+00:00"))
        except ValueError:
            fail("created_at", f"{created_at!r} is not an ISO 8601 time")
    return Verdict(sample_id, verdict, label, annotator, created_at, line)


def wilson(successes: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (95% for the default z); (0, 1) when n = 0."""
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return max(0.0, centre - half), min(1.0, centre + half)
