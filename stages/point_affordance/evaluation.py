"""Evaluation on unseen instances: the test sets (phrasings × poses) and the wrong-instruction probe."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from hoi.objects.upright import random_rotations
from schemas import point_affordance as layout
from schemas.outputs import arrow_schema
from schemas.taxonomy import ACTIONS, AFFORDANCES
from stages.point_affordance import data, scores
from stages.point_affordance.train import predict


@dataclass(frozen=True)
class TestSet:
    name: str        # metrics are <split>_<name>_<metric> (<split>_<metric> for the seen, canonical set)
    phrasing: str    # the instructions' bank (schemas.instructions.PHRASINGS)
    rotation: str    # the objects' pose: canonical ("none"), or a random turn per pair ("yaw", "so3")


TEST_SETS = (
    TestSet("seen", "seen", "none"),
    TestSet("unseen_phrasing", "held_out", "none"),
    TestSet("handwritten", "handwritten", "none"),
    TestSet("yaw", "seen", "yaw"),
    TestSet("so3", "seen", "so3"),
)
ROTATED_CHUNK = 256   # pairs turned and mapped at a time (each gets its own copy of its object)


def prefix(split: str, test_set: TestSet) -> str:
    return split if test_set.name == "seen" else f"{split}_{test_set.name}"


def evaluate(ctx, model, objects, embeddings, rows, maps, gt) -> list[dict]:
    """Every test set on the val and test splits: overall and per action (per category too for the
    seen, canonical test set); their per-pair scores of the test split, tagged with the set, are returned."""
    items = []
    for test_set in TEST_SETS:
        for split in ("val", "test"):
            chosen = [i for i, r in enumerate(rows) if r["split"] == split and r["phrasing"] == test_set.phrasing]
            if not chosen:
                continue
            predicted = maps[chosen] if test_set.rotation == "none" else rotated_maps(
                ctx, model, objects, embeddings, [rows[i] for i in chosen], test_set, split)
            scored = [{"instruction_id": rows[i]["instruction_id"], "category": rows[i]["category"],
                       "label": rows[i]["label"], "test_set": test_set.name, **scores.score(m, gt[i])}
                      for i, m in zip(chosen, predicted)]
            ctx.metrics.update(summarise(scored, prefix(split, test_set), by_category=test_set.name == "seen"))
            if split == "test":
                items += scored
    if not any(i["test_set"] == "seen" for i in items):
        ctx.log("no test-split instruction of an action: test metrics are empty")
    write_items(ctx, items)
    return items


def rotated_maps(ctx, model, objects, embeddings, rows, test_set: TestSet, split: str) -> np.ndarray:
    """Maps of `rows` with each pair's object turned by its own random rotation (seeded per set and split)."""
    gen = torch.Generator().manual_seed(ctx.torch_seed(f"rotation-{test_set.name}-{split}"))
    rotations = random_rotations(len(rows), test_set.rotation, gen)
    out = np.zeros((len(rows), objects.xyz.shape[1]), np.float32)
    for start in range(0, len(rows), ROTATED_CHUNK):
        stop = min(start + ROTATED_CHUNK, len(rows))
        turned, turned_rows = data.rotated(objects, rows[start:stop], rotations[start:stop])
        out[start:stop] = predict(model, turned, embeddings, turned_rows, ctx.params.eval_batch_size,
                                  ctx.params.yaw_votes)
    return out


def summarise(scored: list[dict], name: str, by_category: bool) -> dict[str, float]:
    out = scores.summarise(scored, name)
    if by_category:
        for category in sorted({i["category"] for i in scored}):
            out.update(scores.summarise([i for i in scored if i["category"] == category], f"{name}_{category}"))
    per_action = []
    for label in ACTIONS:
        mine = [i for i in scored if i["label"] == label]
        if mine:
            summary = scores.summarise(mine, f"{name}_{AFFORDANCES[label]}")
            out.update(summary)
            if f"{name}_{AFFORDANCES[label]}_aiou" in summary:
                per_action.append(summary[f"{name}_{AFFORDANCES[label]}_aiou"])
    if per_action:
        out[f"{name}_action_aiou_min"] = min(per_action)
    return out


def write_items(ctx, items: list[dict]) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    (ctx.out / layout.EVAL_TABLE).parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.Table.from_pylist(items, schema=arrow_schema(layout.EVAL_COLUMNS)), ctx.out / layout.EVAL_TABLE)


def robustness(ctx, model, objects, embeddings, rows, maps, gt) -> dict[str, float]:
    """The paper's Fig. 11 probe on the seen, canonical test pairs: each again with a wrong instruction,
    (a) another action on the same category, (b) the same action on another category; how far the map
    moves and where it goes."""
    seen = [r["phrasing"] == "seen" for r in rows]
    test = [i for i, r in enumerate(rows) if r["split"] == "test" and seen[i]]
    if not test:
        return {}
    rng = ctx.rng("robustness")
    by = {}
    for r, is_seen in zip(rows, seen):
        if is_seen:
            by.setdefault((r["category"], r["label"]), set()).add((r["text_row"], r.get("part", "")))
    bank = {k: sorted(v) for k, v in by.items()}
    out = {}
    for probe in ("wrong_action", "wrong_category"):
        pairs = []
        for i in test:
            r = rows[i]
            if probe == "wrong_action":
                keys = [k for k in bank if k[0] == r["category"] and k[1] != r["label"]] or \
                       [k for k in bank if k[1] != r["label"]]
            else:
                keys = [k for k in bank if k[0] != r["category"] and k[1] == r["label"]] or \
                       [k for k in bank if k[0] != r["category"]]
            if keys:
                key = keys[int(rng.integers(len(keys)))]
                text_row, part = bank[key][int(rng.integers(len(bank[key])))]
                pairs.append((i, {**r, "text_row": text_row, "label": key[1], "part": part}))
        if not pairs:
            continue
        wrong = predict(model, objects, embeddings, [w for _, w in pairs], ctx.params.eval_batch_size,
                        ctx.params.yaw_votes)
        change = [float(np.abs(w - maps[i]).mean()) for (i, _), w in zip(pairs, wrong)]
        to_original = [scores.aiou(w, gt[i]) for (i, _), w in zip(pairs, wrong)]
        new_gt = data.ground_truth(objects, [w for _, w in pairs])
        to_new = [scores.aiou(w, g) for w, g in zip(wrong, new_gt)]
        out[f"robust_{probe}_pairs"] = len(pairs)
        out[f"robust_{probe}_mean_abs_change"] = float(np.mean(change))
        out.update(_nanmean(f"robust_{probe}_aiou_vs_original_truth", to_original))
        out.update(_nanmean(f"robust_{probe}_aiou_vs_instructed_truth", to_new))
        out[f"robust_{probe}_mean_prob_on_original_region"] = float(np.mean(
            [w[gt[i] >= 0.5].mean() for (i, _), w in zip(pairs, wrong) if (gt[i] >= 0.5).any()] or [np.nan]))
    original = [scores.aiou(maps[i], gt[i]) for i in test]
    out.update(_nanmean("robust_correct_instruction_aiou", original))
    return {k: v for k, v in out.items() if not (isinstance(v, float) and np.isnan(v))}


def _nanmean(key: str, values) -> dict[str, float]:
    values = np.array(values, float)
    values = values[~np.isnan(values)]
    return {key: float(values.mean())} if len(values) else {}
