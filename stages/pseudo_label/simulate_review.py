"""Simulated annotators for the synthetic world: fill a round's verdict file from the sealed truth.

    python -m stages.pseudo_label.simulate_review [--profile P] [--store DIR] [--round K] [--reviews DIR]

Reads the current pseudo_label artifact of the profile, takes the items of round K's sheet (default:
the first round with a sheet and no verdict file yet) and writes `<reviews>/round-K.csv`: `correct`
where the pseudo-label equals the true label, else `wrong` with the true class. Every row's annotator
is SIMULATED, so a simulated file is never mistaken for people's work. Only the synthetic world has a
sealed truth; for real data the sheets go to people. Rerun the stage to apply the verdicts.
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import sys
from datetime import datetime, timezone
from pathlib import Path

SIMULATED = "SIMULATED from the sealed truth (synthetic world)"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="simulate_review", description=__doc__.split("\n\n")[0])
    ap.add_argument("--profile", default="default")
    ap.add_argument("--store", default=None, help="artifact store (default: $GRASPLINE_STORE or ./artifacts)")
    ap.add_argument("--round", type=int, default=None, help="round whose sheet to review (default: first not reviewed)")
    ap.add_argument("--reviews", default=None, help="verdict folder (default: the artifact's `reviews` param)")
    ap.add_argument("--overwrite", action="store_true", help="replace an existing verdict file")
    args = ap.parse_args(argv)
    try:
        path, n, wrong = simulate(args)
    except (FileNotFoundError, FileExistsError, ValueError, KeyError) as e:
        print(f"simulate_review: {e}", file=sys.stderr)
        return 1
    print(f"simulate_review: wrote {path}: {n} verdicts ({wrong} wrong), annotator {SIMULATED!r}; "
          f"rerun pseudo_label to apply them")
    return 0


def simulate(args) -> tuple[Path, int, int]:
    from pipeline.registry import REPO_ROOT
    from pipeline.store import Store
    from schemas import pseudo_label as layout
    from schemas.taxonomy import AFFORDANCES
    from stages.pseudo_label.evaluate import true_labels
    from stages.pseudo_label.verdicts import COLUMNS, FILE_NAME, parse_label

    store = Store(Path(args.store or os.environ.get("GRASPLINE_STORE") or REPO_ROOT / "artifacts"))
    key = store.current("pseudo_label").get(args.profile)
    if not key:
        raise FileNotFoundError(f"{store.root}: no pseudo_label artifact for profile {args.profile!r}; "
                                "run the stage first")
    artifact = store.artifact("pseudo_label", key)
    manifest = artifact.manifest
    reviews = Path(args.reviews or manifest["params"]["reviews"])
    reviews = reviews if reviews.is_absolute() else REPO_ROOT / reviews
    rounds = [r["round"] for r in json.loads((artifact / layout.ROUNDS).read_text())["rounds"] if r["sheet_items"]]
    k = args.round or next((r for r in rounds if not (reviews / FILE_NAME.format(round=r)).exists()), None)
    if k is None or k not in rounds:
        raise ValueError(f"{artifact.path}: no round {'left to review' if k is None else k} with a sheet "
                         f"(rounds with sheets: {rounds})")
    target = reviews / FILE_NAME.format(round=k)
    if target.exists() and not args.overwrite:
        raise FileExistsError(f"{target} exists; pass --overwrite to replace it")
    with open(artifact / layout.SHEET_CSV.format(round=k), newline="") as f:
        items = list(csv.DictReader(f))
    ingest = store.artifact("ingest", manifest["components"]["upstream"]["ingest"]).path
    truth = true_labels(ingest, [it["sample_id"] for it in items], purpose="simulated review of a validation sheet")
    now = datetime.now(timezone.utc).isoformat(timespec="seconds")
    rows, wrong = [], 0
    for it, true in zip(items, truth):
        ok = parse_label(it["predicted_label"]) == true
        wrong += not ok
        rows.append([it["sample_id"], "correct" if ok else "wrong", "" if ok else AFFORDANCES[true], SIMULATED, now])
    reviews.mkdir(parents=True, exist_ok=True)
    with open(target, "w", newline="") as f:
        writer = csv.writer(f, lineterminator="\n")
        writer.writerow(COLUMNS)
        writer.writerows(rows)
    return target, len(rows), wrong


if __name__ == "__main__":
    sys.exit(main())
