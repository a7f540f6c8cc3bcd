"""point_affordance: train on the train split's (object, seen-phrasing instruction) pairs, map every
instruction (its sentence snapped towards the training sentences nearest it), evaluate on unseen
instances (val and test splits) with seen, held-out and hand-written phrasings and in random poses,
per category and per action, probe with wrong instructions."""
from __future__ import annotations

import time

import numpy as np

from hoi.models.point_affordance import snap_to_bank
from schemas import point_affordance as layout
from schemas.instructions import read_embeddings, read_instructions
from schemas.outputs import arrow_schema
from stages.point_affordance import data


def run(ctx):
    p = ctx.params
    instructions_path = ctx.upstream["instructions"].path
    ctx.log("cutting objects into patches")
    objects = data.load_objects(ctx.upstream["ingest"].path, p.groups, p.group_size, ctx.log)
    embeddings = read_embeddings(instructions_path, mmap=False)
    rows = data.action_rows(read_instructions(instructions_path), objects, str(instructions_path))
    gt = data.ground_truth(objects, rows) if rows else np.zeros((0, objects.xyz.shape[1]), np.float32)
    train_idx = [i for i, r in enumerate(rows) if r["split"] == "train" and r["phrasing"] == "seen"]
    if not train_idx:
        raise ValueError(f"{instructions_path}: no seen-phrasing instruction of an action on a train-split object; "
                         "nothing to train on")
    from stages.point_affordance.evaluation import evaluate, robustness
    from stages.point_affordance.train import predict, train

    model, stats = train(ctx, objects, embeddings, [rows[i] for i in train_idx], gt[train_idx])
    ctx.metrics.update(stats)
    bank = embeddings[0][sorted({rows[i]["text_row"] for i in train_idx})]
    save_model(ctx, model, bank)
    embeddings = (snap_to_bank(embeddings[0], bank, p.text_snap, p.text_snap_temperature), *embeddings[1:])
    t0 = time.perf_counter()
    maps = predict(model, objects, embeddings, rows, p.eval_batch_size, p.yaw_votes, ctx.log)
    ctx.timings["inference_ms_per_map"] = 1000 * (time.perf_counter() - t0) / max(len(rows), 1)
    write_maps(ctx, rows, maps)
    t0 = time.perf_counter()
    items = evaluate(ctx, model, objects, embeddings, rows, maps, gt)
    ctx.timings["evaluation_seconds"] = time.perf_counter() - t0
    ctx.metrics.update(robustness(ctx, model, objects, embeddings, rows, maps, gt))
    write_previews(ctx, objects, rows, maps, gt)
    m = {name: ctx.metrics.get(f"test_{name}", float("nan")) for name in ("aiou", "auc", "sim", "mae")}
    ctx.log(f"{len(rows)} maps; test (seen phrasings, canonical pose): {ctx.metrics.get('test_items', 0)} items, "
            f"aIoU {m['aiou']:.3f}, AUC {m['auc']:.3f}, SIM {m['sim']:.3f}, MAE {m['mae']:.3f}; aIoU with unseen "
            f"phrasings {ctx.metrics.get('test_unseen_phrasing_aiou', float('nan')):.3f}, hand-written "
            f"{ctx.metrics.get('test_handwritten_aiou', float('nan')):.3f}, random yaw "
            f"{ctx.metrics.get('test_yaw_aiou', float('nan')):.3f}, random rotation "
            f"{ctx.metrics.get('test_so3_aiou', float('nan')):.3f} ({len(items)} scored pairs)")


def save_model(ctx, model, bank: np.ndarray) -> None:
    """The weights, the config a reader rebuilds the network from, and the training sentences' bank."""
    import safetensors.numpy
    from safetensors.torch import save_file

    (ctx.out / layout.WEIGHTS).parent.mkdir(parents=True, exist_ok=True)
    save_file({k: v.contiguous() for k, v in model.state_dict().items()}, str(ctx.out / layout.WEIGHTS))
    safetensors.numpy.save_file({"sentences": np.ascontiguousarray(bank, np.float32)}, str(ctx.out / layout.TEXT_BANK))
    p = ctx.params
    ctx.write_json(layout.CONFIG, {"dim": p.dim, "geo_depth": p.geo_depth, "depth": p.depth, "heads": p.heads,
                                   "groups": p.groups, "group_size": p.group_size, "text_dim": 384,
                                   "text_tokens": p.text_tokens, "text_snap": p.text_snap,
                                   "text_snap_temperature": p.text_snap_temperature, "yaw_votes": p.yaw_votes})


def write_maps(ctx, rows, maps) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    (ctx.out / layout.MAPS).parent.mkdir(parents=True, exist_ok=True)
    np.save(ctx.out / layout.MAPS, maps)
    table = [{k: r[k] for k in layout.MAP_COLUMNS} for r in rows]
    pq.write_table(pa.Table.from_pylist(table, schema=arrow_schema(layout.MAP_COLUMNS)), ctx.out / layout.MAPS_TABLE)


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
        mine = [i for i, r in enumerate(rows)
                if r["category"] == category and r["split"] == "test" and r["phrasing"] == "seen"]
        if not mine:
            continue
        for k, i in enumerate(rng.choice(mine, min(ctx.params.preview_per_category, len(mine)), replace=False)):
            r = rows[int(i)]
            render(folder / f"{category}-{k}.png", objects.xyz[r["object_row"]], maps[int(i)], gt[int(i)],
                   f"{r['object_id']}: {text_of[r['text_row']]}")
            written += 1
    ctx.log(f"previews: {written} heat maps")
