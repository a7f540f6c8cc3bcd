"""instructions and point_affordance on the tiny DAG (built once in conftest.py)."""
import json

import numpy as np
import pyarrow.parquet as pq

from schemas import ingest as ingest_layout
from schemas import instructions as layout
from schemas import point_affordance as pa_layout
from schemas.pseudo_label import read_labels
from schemas.taxonomy import ACTIONS
from tests.e2e.dag import artifact


def test_every_classed_sample_has_its_instructions_and_every_text_an_embedding(store):
    a = artifact(store, "instructions")
    rows = layout.read_instructions(a)
    samples = pq.read_table(artifact(store, "ingest") / ingest_layout.SAMPLES_TABLE).to_pylist()
    labels = read_labels(artifact(store, "pseudo_label"))
    classed = {s["sample_id"] for s in samples if labels[s["sample_id"]][0] >= 0}
    params = json.loads((a / "manifest.json").read_text())["params"]
    split = {s["sample_id"]: s["split"] for s in samples}
    assert {r["sample_id"] for r in rows} == classed
    assert sum(r["phrasing"] == "seen" for r in rows) == params["per_sample"] * len(classed)
    assert sum(r["phrasing"] == "held_out" for r in rows) == \
        params["held_out_per_sample"] * sum(split[s] in ("val", "test") for s in classed)
    handwritten = [r for r in rows if r["phrasing"] == "handwritten"]
    assert {split[r["sample_id"]] for r in handwritten} <= {"val", "test"}
    val_texts = {r["text"] for r in handwritten if split[r["sample_id"]] == "val"}
    assert not val_texts & {r["text"] for r in handwritten if split[r["sample_id"]] == "test"}
    assert {r["phrasing"] for r in rows if split[r["sample_id"]] == "train"} == {"seen"}
    assert all(r["label"] == labels[r["sample_id"]][0] for r in rows)
    sentence, tokens, mask = layout.read_embeddings(a)
    texts = pq.read_table(a / layout.TEXTS_TABLE)["text"].to_pylist()
    assert sentence.shape == (len(texts), layout.EMBEDDING_DIM) == (len({r["text"] for r in rows}), 384)
    assert np.allclose(np.linalg.norm(sentence, axis=1), 1, atol=1e-3)
    assert mask.any(1).all() and tokens.shape[:2] == mask.shape
    assert all(texts[r["text_row"]] == r["text"] for r in rows)


def test_point_affordance_maps_every_action_instruction_and_reports_its_metrics(store):
    a = artifact(store, "point_affordance")
    rows, maps = pa_layout.read_maps(a)
    instructions = [r for r in layout.read_instructions(artifact(store, "instructions")) if r["label"] in ACTIONS]
    assert [r["instruction_id"] for r in rows] == [r["instruction_id"] for r in instructions]
    points = np.load(artifact(store, "ingest") / ingest_layout.OBJECT_POINTS, mmap_mode="r")
    assert maps.shape == (len(rows), points.shape[1]) and maps.dtype == np.float32
    assert ((maps >= 0) & (maps <= 1)).all()
    metrics = json.loads((a / "metrics.json").read_text())
    timings = json.loads((a / "manifest.json").read_text())["timings"]
    assert timings["train_steps_run"] > 0 and timings["inference_ms_per_map"] > 0
    assert (a / pa_layout.WEIGHTS).stat().st_size > 0
    items = pq.read_table(a / pa_layout.EVAL_TABLE).to_pylist()
    seen_test = sum(r["split"] == "test" and r["phrasing"] == "seen" for r in rows)
    assert metrics["test_items"] == seen_test == sum(i["test_set"] == "seen" for i in items)
    for test_set, phrasing in (("unseen_phrasing", "held_out"), ("handwritten", "handwritten")):
        assert sum(i["test_set"] == test_set for i in items) == \
            sum(r["split"] == "test" and r["phrasing"] == phrasing for r in rows)
    if seen_test:
        assert metrics["test_yaw_items"] == metrics["test_so3_items"] == seen_test
    if items:
        assert 0 <= metrics["test_mae"] <= 1 and list((a / pa_layout.PREVIEWS).glob("*.png"))
