"""pseudo_label: classify grasps on the labelled pool, pseudo-label the unlabelled pool with the 3σ rule,
self-train until it is covered, and write a 100-item validation sheet per round (§10.1).

run.py reads ingest once and writes the outputs; the rounds themselves, and the label table they build,
are `rounds.SelfTraining`."""
from __future__ import annotations

import dataclasses

import numpy as np

from hoi.models.grasp_classifier import HAND_SCALE_M
from schemas import pseudo_label as layout
from schemas.ingest import SPLITS
from schemas.outputs import arrow_schema
from schemas.taxonomy import AFFORDANCES, NUM_CLASSES
from stages.pseudo_label import cloud, evaluate, report, verdicts
from stages.pseudo_label.rounds import Outcome, SelfTraining


def run(ctx):
    ingest = ctx.upstream["ingest"].path
    review_files = verdicts.find_rounds(ctx.inputs["reviews"])
    samples, rows = cloud.read_samples(ingest)
    unlabelled = samples.where("unlabelled")
    ctx.log(f"{len(samples)} samples: {len(samples) - len(unlabelled)} labelled, {len(unlabelled)} unlabelled; "
            f"verdict files for round(s) {sorted(review_files) or 'none'}")
    cloud.group_all(samples, ingest, rows, ctx.params, ctx.log)
    purpose = "pseudo_label: precision of pseudo-labels, metrics only"
    ctx.log(f"reads the sealed truth of the unlabelled pool ({purpose})")
    truth = evaluate.true_labels(ingest, [samples.ids[i] for i in unlabelled], purpose=purpose)
    training = SelfTraining(ctx, samples, rows, unlabelled, truth, review_files)
    outcome = training.run()
    write_outputs(ctx, training, outcome)
    training.put_final_metrics(outcome)
    metrics = ctx.metrics
    precision, accuracy = metrics.get("precision_accepted", float("nan")), metrics.get("accuracy_test", float("nan"))
    ctx.log(f"{len(outcome.records)} round(s), {outcome.stop}: coverage {metrics['coverage']:.3f}, precision of "
            f"accepted {precision:.3f}, test accuracy {accuracy:.3f}")


def write_outputs(ctx, training: SelfTraining, outcome: Outcome) -> None:
    _write_labels(ctx, training)
    _write_classifier(ctx, training.model)
    ctx.write_json(layout.ROUNDS, {"rounds": outcome.records, "stop": outcome.stop, "rule": ctx.params.rule,
                                   "sigma_k": ctx.params.sigma_k})
    _write_confusion(ctx, training.samples, outcome)


def _write_labels(ctx, training: SelfTraining) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    labels = training.labels
    (ctx.out / "labels").mkdir(parents=True, exist_ok=True)
    schema = arrow_schema(layout.LABEL_COLUMNS)
    table = pa.table({"sample_id": training.samples.ids, "label": labels.label.astype(np.int16),
                      "status": [str(s) for s in labels.status], "confidence": labels.confidence.astype(np.float32),
                      "round": labels.round.astype(np.int16)}, schema=schema)
    pq.write_table(table, ctx.out / layout.LABELS_TABLE)


def _write_classifier(ctx, model) -> None:
    from safetensors.torch import save_file

    params = ctx.params
    (ctx.out / "model").mkdir(exist_ok=True)
    weights = {name: v.detach().cpu().contiguous() for name, v in model.state_dict().items()}
    save_file(weights, str(ctx.out / layout.CLASSIFIER))
    ctx.write_json(layout.CLASSIFIER_CONFIG, {
        "architecture": "PointBertClassifier", "num_classes": NUM_CLASSES, "classes": list(AFFORDANCES),
        "input": "joint hand–object cloud; origin = object bbox centre, object-frame axes (z up), lengths / object "
                 "radius; channel 3 = 1 for hand points; channel 4 = contact; channels 5-7 = the point in the "
                 f"hand's root frame (origin at the hand points' centroid, lengths / {HAND_SCALE_M} m); "
                 "FPS to num_points; groups = FPS centres + kNN",
        **{f.name: getattr(params, f.name) for f in dataclasses.fields(params)
           if f.name in ("num_points", "groups", "group_size", "token_hidden", "width", "depth", "heads",
                         "head_hidden", "dropout")}})


def _write_confusion(ctx, samples: cloud.Samples, outcome: Outcome) -> None:
    probs, matrices = outcome.probs, {}
    for split in SPLITS:
        idx = samples.where("labelled", split)
        matrices[split] = report.confusion(samples.label[idx], probs[idx].argmax(1)).tolist()
    ctx.write_json(layout.CONFUSION_JSON, {"classes": list(AFFORDANCES), "rows": "true", "columns": "predicted",
                                           **matrices, "errors": misclassified(samples, probs)})
    report.plot_confusion(ctx.out / layout.CONFUSION_PNG, np.array(matrices["test"]),
                          f"test split (unseen instances), {sum(map(sum, matrices['test']))} samples, "
                          f"round {len(outcome.records)} classifier")


def misclassified(samples, probs) -> list[dict]:
    """The labelled val and test samples the last round's classifier gets wrong, for error analysis."""
    out = []
    for split in ("val", "test"):
        for i in samples.where("labelled", split):
            predicted = int(probs[i].argmax())
            if predicted != samples.label[i]:
                out.append({"sample_id": samples.ids[i], "category": samples.category[i], "split": split,
                            "true": AFFORDANCES[samples.label[i]], "predicted": AFFORDANCES[predicted],
                            "confidence": round(float(probs[i, predicted]), 4)})
    return out
