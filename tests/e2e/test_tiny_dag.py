"""The whole DAG on the tiny profile, end to end, through the CLI (built once in conftest.py)."""
import json

import numpy as np
import pyarrow.parquet as pq

from schemas import ingest as layout
from schemas.taxonomy import CATEGORIES
from tests.e2e.dag import artifact, graspline


def test_second_run_is_a_no_op_and_verify_passes(store):
    out = graspline("run", store=store).stdout.splitlines()
    assert out[-1] == f"report: open {(artifact(store, 'report') / 'index.html').resolve().as_uri()}"
    assert all("up to date" in line for line in out[:-1])
    assert "0 damaged" in graspline("verify", store=store).stdout


def test_ingest_writes_objects_samples_and_sealed_truth(store):
    a = artifact(store, "ingest")
    objects = pq.read_table(a / layout.OBJECTS_TABLE).to_pylist()
    samples = pq.read_table(a / layout.SAMPLES_TABLE).to_pylist()
    assert list(pq.read_schema(a / layout.SAMPLES_TABLE).names) == list(layout.SAMPLE_COLUMNS)
    assert {o["category"] for o in objects} == set(CATEGORIES)
    unlabelled = [s for s in samples if s["pool"] == "unlabelled"]
    assert unlabelled and all(s["label"] == layout.UNLABELLED for s in unlabelled)
    assert all(s["label"] >= 0 for s in samples if s["pool"] == "labelled")
    truth = layout.sealed_truth(a, purpose="test: the sealed file holds exactly the unlabelled pool")
    assert set(truth) == {s["sample_id"] for s in unlabelled}
    split_of = {o["object_id"]: o["split"] for o in objects}
    assert all(s["split"] == split_of[s["object_id"]] for s in samples)  # splits are by object instance
    for s in samples[:5]:
        hand = np.load(a / layout.HAND_POINTS.format(shard=s["shard"]), mmap_mode="r")
        assert hand.shape[1:] == (1024, 3) and s["row"] < len(hand)


def test_ingest_metrics_and_previews(store):
    a = artifact(store, "ingest")
    metrics = json.loads((a / "metrics.json").read_text())
    assert metrics["samples"] == metrics["samples_labelled"] + metrics["samples_unlabelled"] > 0
    assert any(k.startswith("acceptance_rate_") for k in metrics) and "diversity_entropy" in metrics
    assert (a / layout.PREVIEWS / "contact-sheet.png").stat().st_size > 0
