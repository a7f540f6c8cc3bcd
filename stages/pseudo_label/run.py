"""pseudo_label: classify grasps on the labelled pool, pseudo-label the unlabelled pool with the 3σ rule,
self-train until it is covered, and write a 100-item validation sheet per round (§10.1)."""
from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np

from schemas import pseudo_label as layout
from schemas.ingest import UNLABELLED
from schemas.outputs import arrow_schema
from schemas.taxonomy import AFFORDANCES, NUM_CLASSES
from stages.pseudo_label import cloud, evaluate, filtering, report, sheet, verdicts

PENDING = ""  # status of an unlabelled sample no round has decided yet


@dataclasses.dataclass
class Labels:
    """The output table's columns over all ingest samples, updated round by round."""

    label: np.ndarray       # (n,) int64
    status: np.ndarray      # (n,) object: STATUSES or PENDING
    confidence: np.ndarray  # (n,) float32
    round: np.ndarray       # (n,) int64

    @classmethod
    def start(cls, samples: cloud.Samples) -> "Labels":
        labelled = samples.pool == "labelled"
        return cls(np.where(labelled, samples.label, UNLABELLED),
                   np.where(labelled, "labelled", PENDING).astype(object),
                   np.where(labelled, 1.0, 0.0).astype(np.float32), np.where(labelled, 0, -1).astype(np.int64))

    def accepted(self, among: np.ndarray) -> np.ndarray:
        return among[np.isin(self.status[among], ("pseudo", "validated", "corrected"))]


def run(ctx):
    p = ctx.params
    ingest = ctx.upstream["ingest"].path
    review_files = verdicts.find_rounds(ctx.inputs["reviews"])
    samples, rows = cloud.read_samples(ingest)
    unlabelled = samples.where("unlabelled")
    ctx.log(f"{len(samples)} samples: {len(samples) - len(unlabelled)} labelled, {len(unlabelled)} unlabelled; "
            f"verdict files for round(s) {sorted(review_files) or 'none'}")
    cloud.group_all(samples, ingest, rows, p, ctx.log)
    purpose = "pseudo_label: precision of pseudo-labels, metrics only"
    ctx.log(f"reads the sealed truth of the unlabelled pool ({purpose})")
    truth = evaluate.true_labels(ingest, [samples.ids[i] for i in unlabelled], purpose=purpose)
    labels = Labels.start(samples)
    model, probs, history, stop = self_train(ctx, samples, labels, unlabelled, truth, review_files)
    extra = sorted(k for k in review_files if k > len(history))
    if extra:
        raise verdicts.VerdictError(f"{review_files[extra[0]]}: there is no round {extra[0]}; this run had "
                                    f"{len(history)} round(s) ({stop})")
    for i in np.flatnonzero(labels.status == PENDING):
        labels.status[i] = "unresolved"
    write_outputs(ctx, samples, labels, model, probs, history, stop)
    final_metrics(ctx, samples, labels, probs, unlabelled, truth, history)
    m = ctx.metrics
    precision, accuracy = m.get("precision_accepted", float("nan")), m.get("accuracy_test", float("nan"))
    ctx.log(f"{len(history)} round(s), {stop}: coverage {m['coverage']:.3f}, precision of accepted "
            f"{precision:.3f}, test accuracy {accuracy:.3f}")


def self_train(ctx, samples, labels: Labels, unlabelled, truth, review_files):
    """Rounds of train → predict the rest → accept by the rule → sheet → verdicts, until a stop condition."""
    import torch

    from stages.pseudo_label.model import PointBertClassifier

    p = ctx.params
    torch.manual_seed(ctx.torch_seed("init"))
    model = PointBertClassifier.from_params(p, NUM_CLASSES).to("cuda" if torch.cuda.is_available() else "cpu")
    history, stop = [], f"reached max_rounds = {p.max_rounds}"
    for k in range(1, p.max_rounds + 1):
        record, probs = one_round(ctx, k, model, samples, labels, unlabelled, truth, review_files.get(k))
        history.append(record)
        if record["accepted_new"] == 0:
            stop = "no new sample accepted"
            break
        if not (labels.status[unlabelled] == PENDING).any():
            stop = "every unlabelled sample decided"
            break
    return model, probs, history, stop


def one_round(ctx, k: int, model, samples, labels: Labels, unlabelled, truth, review_file) -> tuple[dict, np.ndarray]:
    """One round; returns its record (for rounds.json) and the class probabilities of every sample."""
    from stages.pseudo_label.train import predict, train_round

    p = ctx.params
    t0 = time.perf_counter()
    train_idx = np.concatenate([samples.where("labelled", "train"), labels.accepted(unlabelled)])
    epochs = p.epochs if k == 1 else p.round_epochs
    ctx.log(f"round {k}: training on {len(train_idx)} samples for {epochs} epochs")
    fit = {}
    if epochs:
        fit = train_round(model, samples.neighbourhoods[train_idx], samples.centres[train_idx],
                          labels.label[train_idx], epochs, p, ctx.checkpointer(f"round-{k}", p.checkpoint_every),
                          ctx.torch_seed("train", k), ctx.log)
        ctx.timings[f"round{k}_resumed_from_step"] = fit.pop("resumed_from_step")   # a fact of this run
    probs = predict(model, samples.neighbourhoods, samples.centres, p.eval_batch_size)   # (n, C)
    val = samples.where("labelled", "val")
    limits = filtering.thresholds(p, NUM_CLASSES, probs[val], samples.label[val])
    pending = unlabelled[labels.status[unlabelled] == PENDING]
    new = pending[filtering.accept(probs[pending], limits)]
    labels.label[new], labels.status[new] = probs[new].argmax(1), "pseudo"
    labels.confidence[pending], labels.round[new] = probs[pending].max(1), k
    items = write_sheet(ctx, k, samples, labels, new)
    review = apply_verdicts(review_file, items, labels, samples) if review_file else {}
    record = {"round": k, "train_samples": int(len(train_idx)), "epochs": epochs, "accepted_new": int(len(new)),
              "sheet_items": len(items), **fit,
              "thresholds": [_threshold_record(c, t) for c, t in enumerate(limits)],
              "verdicts": review}
    # the round's time is a fact of this run (a resumed round takes less): the manifest's timings, not rounds.json
    seconds = ctx.timings[f"round{k}_seconds"] = round(time.perf_counter() - t0, 1)
    round_metrics(ctx, k, record, samples, labels, probs, unlabelled, new, truth)
    ctx.log(f"round {k}: accepted {len(new)} of {len(pending)} pending; coverage "
            f"{ctx.metrics[f'round{k}_coverage']:.3f}; {seconds:.0f} s")
    return record, probs


def _threshold_record(c: int, t: filtering.Threshold) -> dict:
    """JSON of one threshold: undefined mean/std (non-sigma sources) become null."""
    return {"class": c, "name": AFFORDANCES[c], "value": t.value, "source": t.source, "n": t.n,
            "mean": None if np.isnan(t.mean) else t.mean, "std": None if np.isnan(t.std) else t.std}


def write_sheet(ctx, k: int, samples, labels: Labels, new: np.ndarray) -> dict[str, int]:
    """Sheet of up to `sheet_size` of the round's accepted samples, drawn at random; {sample_id: predicted}."""
    p = ctx.params
    if not len(new):
        return {}
    picked = ctx.rng("sheet", k).choice(new, min(p.sheet_size, len(new)), replace=False)  # seeded, in random order
    ids = [samples.ids[i] for i in picked]
    ingest = ctx.upstream["ingest"].path
    _, rows = cloud.read_samples(ingest)
    full = [cloud.canonicalise(*joint) for joint in cloud.joint_clouds(ingest, [rows[i] for i in picked])]
    items = sheet.make_items(ids, [samples.category[i] for i in picked], labels.label[picked],
                             labels.confidence[picked], full, p.sheet_image_px)
    html_path = ctx.out / layout.SHEET_HTML.format(round=k)
    html_path.parent.mkdir(parents=True, exist_ok=True)
    sheet.write_html(html_path, items, k, "graspline pseudo_label validation sheet")
    sheet.write_csv_template(ctx.out / layout.SHEET_CSV.format(round=k), items)
    return {it.sample_id: it.predicted for it in items}


def apply_verdicts(path: Path, sheet_items: dict[str, int], labels: Labels, samples) -> dict:
    """correct → validated; wrong + class → corrected; wrong without class → dropped (unresolved); unsure → kept."""
    rows = verdicts.read_round(path, sheet_items)
    index = {s: i for i, s in enumerate(samples.ids)}
    counts = dict.fromkeys(("correct", "wrong", "unsure", "corrected", "dropped"), 0)
    for v in rows:
        i = index[v.sample_id]
        counts[v.verdict] += 1
        if v.verdict == "correct":
            labels.status[i] = "validated"
        elif v.verdict == "wrong" and v.corrected_label is not None:
            labels.label[i], labels.status[i] = v.corrected_label, "corrected"
            counts["corrected"] += 1
        elif v.verdict == "wrong":
            labels.label[i], labels.status[i], labels.round[i] = UNLABELLED, "unresolved", -1
            counts["dropped"] += 1
    judged = counts["correct"] + counts["wrong"]
    low, high = verdicts.wilson(counts["correct"], judged)
    return {"file": path.name, "annotators": sorted({v.annotator for v in rows}), **counts,
            "validated_precision": counts["correct"] / judged if judged else 0.0,
            "wilson95_low": low, "wilson95_high": high}


def _split_accuracy(samples, probs, split: str) -> float | None:
    idx = samples.where("labelled", split)
    return report.accuracy(samples.label[idx], probs[idx].argmax(1))


def _put(metrics: dict, name: str, value) -> None:
    """Set a metric unless it is undefined (None: an empty split or no accepted sample)."""
    if value is not None:
        metrics[name] = value


def round_metrics(ctx, k, record, samples, labels: Labels, probs, unlabelled, new, truth) -> None:
    m, pos = ctx.metrics, {s: j for j, s in enumerate(unlabelled)}
    accepted = labels.accepted(unlabelled)

    def at(idx):
        return truth[[pos[i] for i in idx]]

    m[f"round{k}_train_samples"] = record["train_samples"]
    m[f"round{k}_accepted_new"] = len(new)
    m[f"round{k}_accepted_total"] = len(accepted)
    m[f"round{k}_coverage"] = len(accepted) / max(len(unlabelled), 1)
    for split in ("train", "val", "test"):
        _put(m, f"round{k}_accuracy_{split}", _split_accuracy(samples, probs, split))
    for c, t in enumerate(record["thresholds"]):
        m[f"round{k}_threshold_class{c}"] = t["value"]
        m[f"round{k}_threshold_val_n_class{c}"] = t["n"]
    # measured against the sealed truth: these numbers never feed back into training or acceptance
    _put(m, f"round{k}_precision_accepted", evaluate.precision(labels.label[accepted], at(accepted)))
    _put(m, f"round{k}_precision_new", evaluate.precision(probs[new].argmax(1), at(new)))
    _put(m, f"round{k}_precision_all_predictions", evaluate.precision(probs[unlabelled].argmax(1), truth))
    review = record["verdicts"]
    if review:
        for name in ("correct", "wrong", "unsure", "corrected", "dropped"):
            m[f"round{k}_verdicts_{name}"] = review[name]
        for name in ("validated_precision", "wilson95_low", "wilson95_high"):
            m[f"round{k}_{name}"] = review[name]


def final_metrics(ctx, samples, labels: Labels, probs, unlabelled, truth, history) -> None:
    m = ctx.metrics
    accepted = labels.accepted(unlabelled)
    pos = {s: j for j, s in enumerate(unlabelled)}
    m["rounds"] = len(history)
    for split in ("train", "val", "test"):
        _put(m, f"accuracy_{split}", _split_accuracy(samples, probs, split))
        m[f"samples_{split}"] = len(samples.where("labelled", split))
    test = samples.where("labelled", "test")
    for c, r in report.recall_per_class(report.confusion(samples.label[test], probs[test].argmax(1))).items():
        m[f"recall_test_class{c}"] = r
    m["unlabelled"] = len(unlabelled)
    m["accepted"] = len(accepted)
    m["unresolved"] = int((labels.status[unlabelled] == "unresolved").sum())
    m["coverage"] = len(accepted) / max(len(unlabelled), 1)
    _put(m, "precision_accepted", evaluate.precision(labels.label[accepted], truth[[pos[i] for i in accepted]]))
    _put(m, "precision_all_predictions", evaluate.precision(probs[unlabelled].argmax(1), truth))
    # the rule compared with accepting everything: round 1's classifier labelling the whole pool
    m["baseline_accept_all_coverage"] = 1.0 if len(unlabelled) else 0.0
    _put(m, "baseline_accept_all_precision", m.get("round1_precision_all_predictions"))
    for status in layout.STATUSES:
        m[f"status_{status}"] = int((labels.status == status).sum())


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


def write_outputs(ctx, samples, labels: Labels, model, probs, history, stop) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq
    from safetensors.torch import save_file

    p = ctx.params
    (ctx.out / "labels").mkdir(parents=True, exist_ok=True)
    schema = arrow_schema(layout.LABEL_COLUMNS)
    table = pa.table({"sample_id": samples.ids, "label": labels.label.astype(np.int16),
                      "status": [str(s) for s in labels.status], "confidence": labels.confidence.astype(np.float32),
                      "round": labels.round.astype(np.int16)}, schema=schema)
    pq.write_table(table, ctx.out / layout.LABELS_TABLE)
    (ctx.out / "model").mkdir(exist_ok=True)
    weights = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    save_file(weights, str(ctx.out / layout.CLASSIFIER))
    ctx.write_json(layout.CLASSIFIER_CONFIG, {
        "architecture": "PointBertClassifier", "num_classes": NUM_CLASSES, "classes": list(AFFORDANCES),
        "input": "joint hand–object cloud; origin = object bbox centre, object-frame axes (z up), lengths / object "
                 "radius; channel 3 = 1 for hand points; channel 4 = contact; channels 5-7 = the point in the "
                 f"hand's root frame (origin at the hand points' centroid, lengths / {cloud.HAND_SCALE_M} m); "
                 "FPS to num_points; groups = FPS centres + kNN",
        **{f.name: getattr(p, f.name) for f in dataclasses.fields(p)
           if f.name in ("num_points", "groups", "group_size", "token_hidden", "width", "depth", "heads",
                         "head_hidden", "dropout")}})
    ctx.write_json(layout.ROUNDS, {"rounds": history, "stop": stop, "rule": p.rule, "sigma_k": p.sigma_k})
    matrices = {}
    for split in ("train", "val", "test"):
        idx = samples.where("labelled", split)
        matrices[split] = report.confusion(samples.label[idx], probs[idx].argmax(1)).tolist()
    ctx.write_json(layout.CONFUSION_JSON, {"classes": list(AFFORDANCES), "rows": "true", "columns": "predicted",
                                           **matrices, "errors": misclassified(samples, probs)})
    report.plot_confusion(ctx.out / layout.CONFUSION_PNG, np.array(matrices["test"]),
                          f"test split (unseen instances), {sum(map(sum, matrices['test']))} samples, "
                          f"round {len(history)} classifier")
