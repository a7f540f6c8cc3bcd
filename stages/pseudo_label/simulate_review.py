"""Simulated annotators for the synthetic world: fill a round's verdict file from the sealed truth.

    graspline review-simulate [--profile P] [--store DIR] [--round K] [--reviews DIR] [--overwrite]

Reads the current pseudo_label artifact of the profile, takes the items of round K's sheet (default:
the first round with a sheet and no verdict file yet) and writes `<reviews>/round-K.csv`: `correct`
where the pseudo-label equals the true label, else `wrong` with the true class. Every row's annotator
is SIMULATED, so a simulated file is never mistaken for people's work. Only the synthetic world has a
sealed truth; for real data the sheets go to people. Rerun the stage to apply the verdicts.
"""
from __future__ import annotations

import csv
import json
from datetime import datetime, timezone
from pathlib import Path

from pipeline.registry import resolve_input
from pipeline.store import Store
from schemas import pseudo_label as layout
from schemas.errors import UsageError
from schemas.ingest import UNLABELLED
from schemas.taxonomy import AFFORDANCES
from stages.pseudo_label.evaluate import true_labels
from stages.pseudo_label.verdicts import COLUMNS, FILE_NAME, parse_label

SIMULATED = "SIMULATED from the sealed truth (synthetic world)"


def simulate(store: Store, profile: str, round_number: int | None = None, reviews: str | None = None,
             overwrite: bool = False) -> tuple[Path, int, int]:
    """Write the verdicts of round `round_number` (default: the first with a sheet and no verdict file)
    to the `reviews` folder (default: the artifact's `reviews` param; a relative path is taken from the
    repository root, as the param's is). Returns (the file, its verdicts, how many are `wrong`)."""
    artifact = store.current_artifact("pseudo_label", profile)
    manifest = artifact.manifest
    folder = resolve_input(reviews or manifest["params"]["reviews"])
    rounds = [r["round"] for r in json.loads((artifact / layout.ROUNDS).read_text())["rounds"] if r["sheet_items"]]
    k = round_number or next((r for r in rounds if not (folder / FILE_NAME.format(round=r)).exists()), None)
    if k is None or k not in rounds:
        raise UsageError(f"{artifact.path}: no round {'left to review' if k is None else k} with a sheet "
                         f"(rounds with sheets: {rounds})")
    target = folder / FILE_NAME.format(round=k)
    if target.exists() and not overwrite:
        raise UsageError(f"{target} exists; pass --overwrite to replace it")
    with open(artifact / layout.SHEET_CSV.format(round=k), newline="") as f:
        items = list(csv.DictReader(f))
    ingest = store.artifact("ingest", manifest["components"]["upstream"]["ingest"]).path
    truth = true_labels(ingest, [it["sample_id"] for it in items], purpose="simulated review of a validation sheet")
    if (truth == UNLABELLED).any():
        raise UsageError(f"{ingest}: the dataset carries no class for the sheet's samples, so there is no truth to "
                         "simulate verdicts from (only the synthetic world has one); its sheets go to people")
    now = datetime.now(timezone.utc).isoformat(timespec="seconds")
    rows, wrong = [], 0
    for it, true in zip(items, truth):
        ok = parse_label(it["predicted_label"]) == true
        wrong += not ok
        rows.append([it["sample_id"], "correct" if ok else "wrong", "" if ok else AFFORDANCES[true], SIMULATED, now])
    folder.mkdir(parents=True, exist_ok=True)
    with open(target, "w", newline="") as f:
        writer = csv.writer(f, lineterminator="\n")
        writer.writerow(COLUMNS)
        writer.writerows(rows)
    return target, len(rows), wrong
