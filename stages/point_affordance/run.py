"""point_affordance: train on the train split's (object, instruction) pairs, map every instruction,
evaluate on unseen instances (test split) per category and per action, probe with wrong instructions."""
from __future__ import annotations

import time

import numpy as np

from schemas import point_affordance as layout
from schemas.instructions import read_embeddings, read_instructions
from schemas.outputs import arrow_schema
from schemas.taxonomy import ACTIONS, AFFORDANCES
from stages.point_affordance import data, scores


def run(ctx):
    p = ctx.params
    instructions_path = ctx.upstream["instructions"].path
    ctx.log("cutting objects into patches")
    objects = data.load_objects(ctx.upstream["ingest"].path, p.groups, p.group_size, ctx.log)
    embeddings = read_embeddings(instructions_path, mmap=False)
    rows = data.action_rows(read_instructions(instructions_path), objects, str(instructions_path))
    gt = data.ground_truth(objects, rows) if rows else np.zeros((0, objects.xyz.shape[1]), np.float32)
    train_idx = [i for i, r in enumerate(rows) if r["split"] == "train"]
    if not train_idx:
        raise ValueError(f"{instructions_path}: no instruction of an action on a train-split object; "
                         "nothing to train on")
    from stages.point_affordance.train import predict, train

    model, stats = train(ctx, objects, embeddings, [rows[i] for i in train_idx], gt[train_idx])
    ctx.metrics.update(stats)
    save_model(ctx, model)
    t0 = time.perf_counter()
    maps = predict(model, objects, embeddings, rows, p.eval_batch_size, ctx.log)
    ctx.timings["inference_ms_per_map"] = 1000 * (time.perf_counter() - t0) / max(len(rows), 1)
    write_maps(ctx, rows, maps)
    items = evaluate(ctx, rows, maps, gt)
    ctx.metrics.update(robustness(ctx, model, objects, embeddings, rows, maps, gt))
    write_previews(ctx, objects, rows, maps, gt)
    m = {name: ctx.metrics.get(f"test_{name}", float("nan")) for name in ("aiou", "auc", "sim", "mae")}
    ctx.log(f"{len(rows)} maps; test: {len(items)} items, aIoU {m['aiou']:.3f}, AUC {m['auc']:.3f}, "
            f"SIM {m['sim']:.3f}, MAE {m['mae']:.3f}")


def save_model(ctx, model) -> None:
    from safetensors.torch import save_file

    (ctx.out / layout.WEIGHTS).parent.mkdir(parents=True, exist_ok=True)
    save_file({k: v.contiguous() for k, v in model.state_dict().items()}, str(ctx.out / layout.WEIGHTS))
    p = ctx.params
    ctx.write_json(layout.CONFIG, {"dim": p.dim, "geo_depth": p.geo_depth, "depth": p.depth, "heads": p.heads,
                                   "groups": p.groups,
                                   "group_size": p.group_size, "text_dim": 384})


def write_maps(ctx, rows, maps) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    (ctx.out / layout.MAPS).parent.mkdir(parents=True, exist_ok=True)
    np.save(ctx.out / layout.MAPS, maps)
    table = [{k: r[k] for k in layout.MAP_COLUMNS} for r in rows]
    pq.write_table(pa.Table.from_pylist(table, schema=arrow_schema(layout.MAP_COLUMNS)), ctx.out / layout.MAPS_TABLE)


def evaluate(ctx, rows, maps, gt) -> list[dict]:
    """Scores of every test-split (sample, instruction): overall, per category, per action; val overall."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    scored = {split: [] for split in ("val", "test")}
    for r, m, g in zip(rows, maps, gt):
        if r["split"] in scored:
            scored[r["split"]].append({"instruction_id": r["instruction_id"], "category": r["category"],
                                       "label": r["label"], **scores.score(m, g)})
    items = scored["test"]
    (ctx.out / layout.EVAL_TABLE).parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.Table.from_pylist(items, schema=arrow_schema(layout.EVAL_COLUMNS)), ctx.out / layout.EVAL_TABLE)
    ctx.metrics.update(scores.summarise(scored["val"], "val"))
    ctx.metrics.update(scores.summarise(items, "test"))
    for category in sorted({i["category"] for i in items}):
        ctx.metrics.update(scores.summarise([i for i in items if i["category"] == category], f"test_{category}"))
    per_action = []
    for label in ACTIONS:
        mine = [i for i in items if i["label"] == label]
        if mine:
            summary = scores.summarise(mine, f"test_{AFFORDANCES[label]}")
            ctx.metrics.update(summary)
            if f"test_{AFFORDANCES[label]}_aiou" in summary:
                per_action.append(summary[f"test_{AFFORDANCES[label]}_aiou"])
    if per_action:
        ctx.metrics["test_action_aiou_min"] = min(per_action)
    if not items:
        ctx.log("no test-split instruction of an action: test metrics are empty")
    return items


def robustness(ctx, model, objects, embeddings, rows, maps, gt) -> dict[str, float]:
    """The paper's Fig. 11 probe: each test pair again with a wrong instruction, (a) another action on the
    same category, (b) the same action on another category; how far the map moves and where it goes."""
    from stages.point_affordance.train import predict

    test = [i for i, r in enumerate(rows) if r["split"] == "test"]
    if not test:
        return {}
    rng = ctx.rng("robustness")
    by = {}
    for r in rows:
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
        wrong = predict(model, objects, embeddings, [w for _, w in pairs], ctx.params.eval_batch_size)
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


def write_previews(ctx, objects, rows, maps, gt) -> None:
    """Per category, a few test objects: the predicted heat map beside the ground truth, with the text."""
    from stages.point_affordance.previews import render

    folder = ctx.out / layout.PREVIEWS
    folder.mkdir(parents=True, exist_ok=True)
    texts = ctx.upstream["instructions"].path
    import pyarrow.parquet as pq

    from schemas.instructions import TEXTS_TABLE

    text_of = pq.read_table(texts / TEXTS_TABLE)["text"].to_pylist()
    rng = ctx.rng("previews")
    written = 0
    for category in sorted({r["category"] for r in rows}):
        mine = [i for i, r in enumerate(rows) if r["category"] == category and r["split"] == "test"]
        if not mine:
            continue
        for k, i in enumerate(rng.choice(mine, min(ctx.params.preview_per_category, len(mine)), replace=False)):
            r = rows[int(i)]
            render(folder / f"{category}-{k}.png", objects.xyz[r["object_row"]], maps[int(i)], gt[int(i)],
                   f"{r['object_id']}: {text_of[r['text_row']]}")
            written += 1
    ctx.log(f"previews: {written} heat maps")
