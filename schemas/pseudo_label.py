"""The pseudo_label artifact: one affordance class per ingest sample, the contract later stages read.

    labels/labels.parquet      one row per ingest sample (LABEL_COLUMNS), ingest's row order
    model/classifier.safetensors  the last round's classifier weights
    model/config.json          its architecture and input settings (params of the stage, canonical frame)
    sheets/round-<k>.html      the validation sheet of round k (self-contained) and its CSV template
    sheets/round-<k>.csv
    rounds.json                per round: thresholds (value, source, val count), counts, verdicts, stop reason
    plots/confusion-test.png   confusion matrix of the last round's classifier on the test split
    plots/confusion.json       confusion matrices per labelled split, and the val/test samples it gets wrong
    metrics.json               per-round and final figures

`label` is the class downstream stages train on: the labelled pool's own label, an accepted
pseudo-label, or an annotator's correction. Samples no round accepted have `label = UNLABELLED`
and `status = "unresolved"`: they are listed, never silently labelled.
"""
from __future__ import annotations

from pathlib import Path

from schemas.outputs import File, Table

LABELS_TABLE = "labels/labels.parquet"
CLASSIFIER = "model/classifier.safetensors"
SHEET_HTML = "sheets/round-{round}.html"
SHEET_CSV = "sheets/round-{round}.csv"
CLASSIFIER_CONFIG = "model/config.json"
ROUNDS = "rounds.json"
CONFUSION_PNG = "plots/confusion-test.png"
CONFUSION_JSON = "plots/confusion.json"

STATUSES = ("labelled", "pseudo", "validated", "corrected", "unresolved")

LABEL_COLUMNS = {
    "sample_id": "string",
    "label": "int16",         # class to train on; UNLABELLED (-1) when unresolved
    "status": "string",       # one of STATUSES
    "confidence": "float32",  # top-class confidence of the accepting round (1.0 for the labelled pool;
                              # for unresolved samples, of the last round that predicted them)
    "round": "int16",         # round that accepted it (0: labelled pool); -1 when unresolved
}

OUTPUTS = (
    Table(LABELS_TABLE, LABEL_COLUMNS),
    File(CLASSIFIER),
    File(CLASSIFIER_CONFIG),
    File(SHEET_HTML.format(round="*"), optional=True),   # a round that accepts nothing has no sheet
    File(SHEET_CSV.format(round="*"), optional=True),
    File(ROUNDS),
    File(CONFUSION_PNG),
    File(CONFUSION_JSON),
)


def read_labels(artifact_path: Path) -> dict[str, tuple[int, str]]:
    """{sample_id: (label, status)} of a pseudo_label artifact, unresolved samples included."""
    import pyarrow.parquet as pq

    table = pq.read_table(Path(artifact_path) / LABELS_TABLE)
    return dict(zip(table["sample_id"].to_pylist(),
                    zip(table["label"].to_pylist(), table["status"].to_pylist())))
