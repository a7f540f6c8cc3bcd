"""pseudo_label on the tiny DAG: the labels contract, metrics and sheets, and the review loop through the
CLI (`graspline review-simulate` verdicts in, corrected labels out; a malformed verdict file stops the run)."""
import csv
import json

import pyarrow.parquet as pq
import pytest

from schemas import ingest as ingest_layout
from schemas import pseudo_label as layout
from tests.e2e.dag import artifact, graspline, store_copy


def test_pseudo_label_labels_every_ingest_sample_and_reports_its_figures(store):
    a = artifact(store, "pseudo_label")
    samples = pq.read_table(artifact(store, "ingest") / ingest_layout.SAMPLES_TABLE).to_pylist()
    assert pq.read_schema(a / layout.LABELS_TABLE).names == list(layout.LABEL_COLUMNS)
    labels = layout.read_labels(a)
    assert list(labels) == [s["sample_id"] for s in samples]
    assert all(labels[s["sample_id"]] == (s["label"], "labelled") for s in samples if s["pool"] == "labelled")
    metrics = json.loads((a / "metrics.json").read_text())
    unlabelled = sum(s["pool"] == "unlabelled" for s in samples)
    assert metrics["accepted"] + metrics["unresolved"] == metrics["unlabelled"] == unlabelled
    assert all(f"round1_threshold_class{c}" in metrics for c in range(10))
    for key in ("accuracy_test", "precision_accepted", "baseline_accept_all_precision", "round1_coverage"):
        assert 0 <= metrics[key] <= 1
    assert (a / layout.CONFUSION_PNG).stat().st_size > 0 and (a / layout.CLASSIFIER).stat().st_size > 0
    confusion = json.loads((a / layout.CONFUSION_JSON).read_text())
    for split in ("val", "test"):
        matrix = confusion[split]
        wrong = sum(sum(row) for row in matrix) - sum(matrix[c][c] for c in range(len(matrix)))
        errors = [e for e in confusion["errors"] if e["split"] == split]
        assert len(errors) == wrong and all(e["true"] != e["predicted"] for e in errors)


@pytest.fixture(scope="module")
def own_store(store, tmp_path_factory):
    """A copy of the session store, so reruns with other verdicts leave the shared one as it was."""
    copy = store_copy(store, tmp_path_factory.mktemp("pl") / "store")
    rounds = json.loads((artifact(copy, "pseudo_label") / layout.ROUNDS).read_text())["rounds"]
    if not rounds[0]["sheet_items"]:
        pytest.fail("the tiny run accepted nothing in round 1, so there is no sheet to review")
    return copy


def test_simulated_review_is_applied_by_the_next_run(own_store, tmp_path):
    reviews = tmp_path / "reviews"
    out = graspline("review-simulate", "--reviews", str(reviews), store=own_store).stdout
    assert f"review-simulate: wrote {reviews / 'round-1.csv'}" in out
    rows = list(csv.DictReader(open(reviews / "round-1.csv")))
    assert rows and all(r["annotator"].startswith("SIMULATED") for r in rows)
    again = graspline("review-simulate", "--reviews", str(reviews), "--round", "1", store=own_store, check=False)
    assert again.returncode == 1
    assert again.stderr == f"graspline: {reviews / 'round-1.csv'} exists; pass --overwrite to replace it\n"
    before = artifact(own_store, "pseudo_label")
    out = graspline("run", "pseudo_label", "--param", f"pseudo_label.reviews={reviews}", store=own_store).stdout
    assert "pseudo_label: ran" in out
    after = artifact(own_store, "pseudo_label")
    assert after != before
    labels = layout.read_labels(after)
    for r in rows:
        expected = "validated" if r["verdict"] == "correct" else "corrected"
        assert labels[r["sample_id"]][1] == expected
    metrics = json.loads((after / "metrics.json").read_text())
    assert metrics["round1_verdicts_correct"] + metrics["round1_verdicts_wrong"] == len(rows)
    assert metrics["round1_wilson95_low"] <= metrics["round1_validated_precision"] <= metrics["round1_wilson95_high"]


def test_a_malformed_verdict_file_stops_the_run_naming_file_line_and_field(own_store, tmp_path):
    sheet = artifact(own_store, "pseudo_label") / layout.SHEET_CSV.format(round=1)
    sample_id = next(csv.DictReader(open(sheet)))["sample_id"]
    reviews = tmp_path / "bad"
    reviews.mkdir()
    (reviews / "round-1.csv").write_text("sample_id,verdict,corrected_label,annotator,created_at\n"
                                         f"{sample_id},wrong,Grab,someone,\n")
    proc = graspline("run", "pseudo_label", "--param", f"pseudo_label.reviews={reviews}", store=own_store, check=False)
    assert proc.returncode != 0
    assert f"{reviews / 'round-1.csv'}: line 2: field 'corrected_label': 'Grab' is not a class" in proc.stderr
