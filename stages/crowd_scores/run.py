"""crowd_scores: ratings from a (simulated or real) crowd, catch-question filtering, means per image."""
from __future__ import annotations

import numpy as np

from schemas import images as layout
from schemas.outputs import arrow_schema
from stages.crowd_scores import crowd


def run(ctx):
    import pyarrow.parquet as pq

    p = ctx.params
    render = ctx.upstream["render_views"].path
    views = pq.read_table(render / layout.VIEWS_TABLE).to_pylist()
    latent = None
    if p.crowd == "synthetic":
        parts = pq.read_table(render / layout.PARTS_TABLE).to_pylist()
        masks = np.load(render / layout.PART_MASKS, mmap_mode="r")
        latent = crowd.latent_plausibility(views, parts, masks, p.visible_share)
        ratings, catch = crowd.simulate(views, latent, p, ctx.rng("crowd"))
        ctx.log(f"simulated {len(catch)} annotators for {len(views)} images")
    else:
        ratings, catch = crowd.read_folder(ctx.inputs["annotations"], {v["image_id"] for v in views})
        ctx.log(f"read {len(ratings)} ratings by {len({r['worker_id'] for r in ratings})} annotators from {p.crowd}")
    workers = sorted({r["worker_id"] for r in ratings} | set(catch))
    failed = {w: catch.get(w, (0, 0)) for w in workers}
    kept = {w for w in workers if failed[w][0] <= layout.MAX_CATCH_FAILED}
    ratings = [r for r in ratings if r["worker_id"] in kept]
    scores = image_means(views, ratings, p.crowd)
    write(ctx, views, scores, ratings, workers, failed, kept, latent)
    ctx.metrics.update(metrics(views, scores, ratings, workers, kept))
    ctx.log(f"kept {len(kept)} of {len(workers)} annotators; "
            f"{ctx.metrics['ratings_per_image_mean']:.1f} ratings per image")


def image_means(views, ratings, source: str) -> list[dict]:
    index = {v["image_id"]: i for i, v in enumerate(views)}
    total = np.zeros((len(views), 4))
    count = np.zeros((len(views), 4))
    familiar = np.zeros(len(views))
    for r in ratings:
        i, a = index[r["image_id"]], layout.HAND_ACTIONS.index(r["action"])
        total[i, a] += r["score"]
        count[i, a] += 1
        familiar[i] += r["familiarity"]
    empty = [views[i]["image_id"] for i in np.flatnonzero(count.min(1) == 0)]
    if empty:
        raise ValueError(f"crowd_scores: {source}: {len(empty)} image(s) have no rating from a kept annotator, "
                         f"e.g. {', '.join(empty[:5])}")
    means = total / count
    return [{"image_id": v["image_id"], **{a: float(means[i, k]) for k, a in enumerate(layout.HAND_ACTIONS)},
             "n_ratings": int(count[i, 0]), "familiarity": float(familiar[i] / count[i].sum())}
            for i, v in enumerate(views)]


def write(ctx, views, scores, ratings, workers, failed, kept, latent) -> None:
    _table(ctx.out / layout.SCORES_TABLE, scores, layout.SCORE_COLUMNS)
    _table(ctx.out / layout.RATINGS_TABLE, ratings, layout.RATING_COLUMNS)
    _table(ctx.out / layout.WORKERS_TABLE, [{"worker_id": w, "catch_failed": failed[w][0], "catch_asked": failed[w][1],
                                             "kept": w in kept} for w in workers], layout.WORKER_COLUMNS)
    if latent is not None:
        rows = [{"image_id": v["image_id"], **{a: float(latent[i, k]) for k, a in enumerate(layout.HAND_ACTIONS)}}
                for i, v in enumerate(views)]
        _table(ctx.out / layout.SEALED_LATENT, rows, layout.LATENT_COLUMNS)


def metrics(views, scores, ratings, workers, kept) -> dict:
    means = np.array([[s[a] for a in layout.HAND_ACTIONS] for s in scores])  # (n_images, 4)
    m = {"images": len(views), "annotators": len(workers), "annotators_kept": len(kept),
         "annotators_dropped": len(workers) - len(kept),
         "ratings_per_image_mean": float(np.mean([s["n_ratings"] for s in scores]))}
    per_image: dict[tuple[str, str], list[float]] = {}
    for r in ratings:
        per_image.setdefault((r["image_id"], r["action"]), []).append(r["score"])
    for k, a in enumerate(layout.HAND_ACTIONS):
        m[f"{a}_mean"] = float(means[:, k].mean())
        m[f"{a}_sd_across_images"] = float(means[:, k].std())
        m[f"{a}_median"] = float(np.median(means[:, k]))
        m[f"{a}_annotator_sd_mean"] = float(np.mean([np.std(v, ddof=1) for (i, act), v in per_image.items()
                                                     if act == a and len(v) > 1]))
    corr = np.corrcoef(means.T)
    for i in range(4):
        for j in range(i + 1, 4):
            m[f"corr_{layout.HAND_ACTIONS[i]}_{layout.HAND_ACTIONS[j]}"] = float(corr[i, j])
    return m


def _table(path, rows, columns) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.Table.from_pylist(rows, schema=arrow_schema(columns)), path)
