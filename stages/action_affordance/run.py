"""action_affordance: 5-fold cross-validation of the affordance network; predictions, saliency, bounds."""
from __future__ import annotations

import numpy as np

from schemas import images as layout
from stages.action_affordance import evaluate
from stages.action_affordance.train import train_fold


def run(ctx):
    import pyarrow.parquet as pq

    p = ctx.params
    views = pq.read_table(ctx.upstream["render_views"].path / layout.VIEWS_TABLE).to_pylist()
    crowd = ctx.upstream["crowd_scores"].path
    scores = {s["image_id"]: s for s in pq.read_table(crowd / layout.SCORES_TABLE).to_pylist()}
    missing = [v["image_id"] for v in views if v["image_id"] not in scores]
    if missing:
        raise ValueError(f"crowd_scores {layout.SCORES_TABLE}: no scores for {len(missing)} image(s), "
                         f"e.g. {missing[:3]}")
    rows = [i for i, v in enumerate(views) if p.views_per_object == 0 or v["view"] < p.views_per_object]
    used = [views[i] for i in rows]
    fold_of = assign_folds(used, p.folds, ctx.rng("folds"))
    truth = np.array([[scores[v["image_id"]][a] for a in layout.HAND_ACTIONS] for v in used])
    sizes = np.log1p([[v["size_pixels"], v["size_long_px"], v["size_short_px"]] for v in used])
    common = {"image_rows": rows, "scores": truth.tolist(), "sizes": sizes.tolist(),
              "category": [v["category"] for v in used]}
    items = []
    for k in range(p.folds):
        val = (k + 1) % p.folds
        items.append({"fold": k, **common, "test": np.flatnonzero(fold_of == k).tolist(),
                      "val": np.flatnonzero(fold_of == val).tolist(),
                      "train": np.flatnonzero((fold_of != k) & (fold_of != val)).tolist()})
    ctx.log(f"{len(used)} images of {len({v['object_id'] for v in used})} objects, {p.folds} folds, "
            f"{p.pathways} pathway(s), size head {'on' if p.size_head else 'off'}, {p.train_size}px")
    results = ctx.map(train_fold, items, shard_size=1, name="folds", unit="folds")
    pred = np.zeros_like(truth)
    saliency = np.zeros((len(used), 4, p.train_size, p.train_size), dtype=np.float16)
    for r in results:
        pred[r["test"]] = r["pred"]
        saliency[r["test"]] = r["saliency"]
    write(ctx, used, fold_of, pred, saliency, results)
    ratings = pq.read_table(crowd / layout.RATINGS_TABLE).to_pylist()
    ctx.metrics.update(metrics(ctx, used, truth, pred, ratings, results, crowd))
    ctx.timings["fold_train_seconds_mean"] = float(np.mean([x["seconds"] for x in results]))
    ctx.log(f"accuracy {ctx.metrics['accuracy_mean']:.3f} (random {ctx.metrics['random_accuracy_mean']:.3f}, "
            f"ceiling {ctx.metrics['ceiling_accuracy_mean']:.3f}), RMSE {ctx.metrics['rmse_mean']:.2f}, "
            f"r {ctx.metrics['pearson_r_mean']:.3f}")


def assign_folds(views: list[dict], folds: int, rng) -> np.ndarray:
    """(n_images,) fold per image: objects, shuffled within each category, dealt round the folds from
    a random start, so every fold sees most categories and an object's views never straddle folds."""
    objects_by_category: dict[str, list[str]] = {}
    for v in views:
        objects_by_category.setdefault(v["category"], [])
        if v["object_id"] not in objects_by_category[v["category"]]:
            objects_by_category[v["category"]].append(v["object_id"])
    fold_of_object, start = {}, int(rng.integers(folds))
    for category in sorted(objects_by_category):
        for o in rng.permutation(objects_by_category[category]):
            fold_of_object[str(o)] = start % folds
            start += 1
    return np.array([fold_of_object[v["object_id"]] for v in views])


def write(ctx, used, fold_of, pred, saliency, results) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq
    from safetensors.numpy import save_file

    for path in (layout.FOLDS_TABLE, layout.PREDICTIONS_TABLE, layout.SALIENCY, layout.FOLD_WEIGHTS.format(fold=0)):
        (ctx.out / path).parent.mkdir(parents=True, exist_ok=True)
    ids = [v["image_id"] for v in used]
    pq.write_table(pa.table({"image_id": ids, "fold": pa.array(fold_of, pa.int16())}), ctx.out / layout.FOLDS_TABLE)
    columns = {"image_id": ids, "fold": pa.array(fold_of, pa.int16()),
               **{a: pa.array(pred[:, k], pa.float32()) for k, a in enumerate(layout.HAND_ACTIONS)}}
    pq.write_table(pa.table(columns), ctx.out / layout.PREDICTIONS_TABLE)
    np.save(ctx.out / layout.SALIENCY, saliency)
    for r in results:
        save_file({k[2:]: np.ascontiguousarray(v) for k, v in r.items() if k.startswith("w.")},
                  str(ctx.out / layout.FOLD_WEIGHTS.format(fold=r["fold"])))


def metrics(ctx, used, truth, pred, ratings, results, crowd_path) -> dict:
    p = ctx.params
    medians = np.median(truth, axis=0)
    acc, err, r = evaluate.accuracy(truth, pred, medians), evaluate.rmse(truth, pred), evaluate.pearson(truth, pred)
    ids = [v["image_id"] for v in used]
    rng = ctx.rng("bounds")
    random = evaluate.random_agent(truth, medians, rng, p.bound_simulations)
    ceiling, measurement = evaluate.noise_ceiling(truth, ratings, ids, medians, rng, p.bound_simulations)
    evaluate.plot_bounds(ctx.out / layout.BOUNDS_PLOT, acc, random, ceiling)
    m = {"images": len(used), "folds": p.folds,
         "accuracy_mean": float(acc.mean()), "rmse_mean": float(err.mean()), "pearson_r_mean": float(r.mean()),
         "random_accuracy_mean": float(random.mean()),
         "random_accuracy_p97_5": float(np.percentile(random.mean(1), 97.5)),
         "ceiling_accuracy_mean": float(ceiling.mean()),
         "ceiling_accuracy_p2_5": float(np.percentile(ceiling.mean(1), 2.5)),
         "measurement_error_sd": float(np.sqrt(measurement)),
         "epochs_mean": float(np.mean([x["epochs"] for x in results])),
         "best_epoch_mean": float(np.mean([x["best_epoch"] for x in results]))}
    for k, a in enumerate(layout.HAND_ACTIONS):
        m.update({f"accuracy_{a}": float(acc[k]), f"rmse_{a}": float(err[k]), f"pearson_r_{a}": float(r[k]),
                  f"median_{a}": float(medians[k]), f"random_accuracy_{a}": float(random[:, k].mean()),
                  f"ceiling_accuracy_{a}": float(ceiling[:, k].mean())})
    latent = evaluate.latent_accuracy(crowd_path, ids, truth, medians)
    if latent is not None:
        m["latent_accuracy_mean"] = float(latent.mean())
    return m
