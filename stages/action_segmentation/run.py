"""action_segmentation: GrabCut masks per action for every cross-validated image, IoU against the
parts that afford each action, the human-evaluation sheet and its verdicts."""
from __future__ import annotations

import numpy as np

from schemas import images as layout
from schemas.outputs import arrow_schema
from stages.action_segmentation import segment, sheet


def run(ctx):
    import pyarrow.parquet as pq

    p = ctx.params
    render, affordance = ctx.upstream["render_views"].path, ctx.upstream["action_affordance"].path
    views = pq.read_table(render / layout.VIEWS_TABLE).to_pylist()
    preds = pq.read_table(affordance / layout.PREDICTIONS_TABLE).to_pylist()
    row_of = {v["image_id"]: i for i, v in enumerate(views)}
    unknown = [q["image_id"] for q in preds if q["image_id"] not in row_of]
    if unknown:
        raise ValueError(f"action_affordance {layout.PREDICTIONS_TABLE}: images not rendered: {unknown[:3]}")
    items = [{"row": row_of[q["image_id"]], "saliency_row": k} for k, q in enumerate(preds)]
    ctx.log(f"segmenting {len(items)} images x {len(layout.HAND_ACTIONS)} actions")
    results = ctx.map(segment_images, items, shard_size=p.images_per_shard, name="images", unit="images")
    masks = np.concatenate([r["masks"] for r in results])            # (n, 4, S, S // 8) packed
    ious = [row for r in results for row in r["iou"]]
    write_masks(ctx, masks, ious)
    size = np.load(render / layout.IMAGES, mmap_mode="r").shape[1]
    stimuli = sheet.write_sheet(ctx, views, preds, masks, size)
    ctx.metrics.update(iou_metrics(ious, preds))
    ctx.metrics.update(sheet.score_verdicts(ctx, stimuli))
    sheet.write_preview(ctx, views, preds, masks, size)
    ctx.log(f"mean IoU {ctx.metrics['iou_mean']:.3f} over {len(ious)} (image, action) pairs (whole-object mask "
            f"{ctx.metrics['iou_whole_object_mean']:.3f}, map AUC {ctx.metrics['map_auc_mean']:.3f}, candidate region "
            f"{ctx.metrics['iou_candidate_mean']:.3f}, masks cover {ctx.metrics['mask_object_share_mean']:.0%} "
            f"of the object); sheet with {len(stimuli)} stimuli")


def segment_images(shard) -> dict:
    """Shard function: masks and IoUs of a slice of the images."""
    import pyarrow.parquet as pq

    render, affordance = shard.upstream["render_views"], shard.upstream["action_affordance"]
    images = np.load(render / layout.IMAGES, mmap_mode="r")
    part_masks = np.load(render / layout.PART_MASKS, mmap_mode="r")
    saliency = np.load(affordance / layout.SALIENCY, mmap_mode="r")
    views = pq.read_table(render / layout.VIEWS_TABLE, columns=["image_id", "object_id"]).to_pylist()
    parts = pq.read_table(render / layout.PARTS_TABLE).to_pylist()
    packed, ious = [], []
    for item in shard.items:
        view, rgb = views[item["row"]], np.asarray(images[item["row"]])
        sal = np.asarray(saliency[item["saliency_row"]], dtype=np.float32)
        masks, maps, fg = segment.segment(rgb, sal, shard.params)
        truth = true_masks(np.asarray(part_masks[item["row"]]), parts, view["object_id"])
        for a, action in enumerate(layout.HAND_ACTIONS):
            if truth[a].any():
                ious.append({"image_id": view["image_id"], "action": action, "iou": segment.iou(masks[a], truth[a]),
                             "true_pixels": int(truth[a].sum()), "mask_pixels": int(masks[a].sum()),
                             "whole_object_iou": segment.iou(fg, truth[a]),
                             "candidate_iou": segment.iou(fg & (maps[a] > shard.params.candidate), truth[a]),
                             "mask_object_share": float(masks[a].sum() / max(fg.sum(), 1)),
                             "map_auc": segment.map_auc(maps[a], truth[a], fg)})
        packed.append(np.packbits(masks, axis=-1))
    return {"masks": np.stack(packed), "iou": ious}


def true_masks(part_mask: np.ndarray, parts: list[dict], object_id: str) -> np.ndarray:
    """(4, S, S) bool: pixels of the parts that afford each action (degree ≥ AFFORDS_THRESHOLD)."""
    own = [q for q in parts if q["object_id"] == object_id]
    return np.stack([np.isin(part_mask, [q["part"] for q in own if q[a] >= layout.AFFORDS_THRESHOLD])
                     for a in layout.HAND_ACTIONS])


def write_masks(ctx, masks, ious) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    (ctx.out / layout.MASKS).parent.mkdir(parents=True, exist_ok=True)
    np.save(ctx.out / layout.MASKS, masks)
    pq.write_table(pa.Table.from_pylist(ious, schema=arrow_schema(layout.IOU_COLUMNS)), ctx.out / layout.IOU_TABLE)


# metric name -> column of the IoU table, averaged per action and overall
DIAGNOSTICS = {"map_auc": "map_auc", "iou_candidate": "candidate_iou", "mask_object_share": "mask_object_share"}


def iou_metrics(ious, preds) -> dict:
    """Mean IoU per action and overall over (image, action) pairs with a non-empty true mask, and for
    each image's top predicted action alone (the mask the paper's sheet shows); the whole-object mask's
    IoU beside it (what a map that localises nothing earns), the normalised maps' AUC at telling the
    true parts from the rest of the object (0.5: no localisation), the IoU of the candidate region
    alone (the map above `candidate`, before GrabCut) and the share of the object a mask covers (near
    1 for every action when GrabCut grows the seeds into the whole object)."""
    m = {"iou_pairs": len(ious)}
    by_pair = {(r["image_id"], r["action"]): r["iou"] for r in ious}
    top = [by_pair.get((q["image_id"], max(layout.HAND_ACTIONS, key=lambda a: q[a]))) for q in preds]
    top = [t for t in top if t is not None]
    m["iou_top_action_mean"] = float(np.mean(top)) if top else 0.0
    m["iou_top_action_pairs"] = len(top)
    values = [r["iou"] for r in ious]
    m["iou_mean"] = float(np.mean(values)) if values else 0.0
    m["iou_whole_object_mean"] = float(np.mean([r["whole_object_iou"] for r in ious])) if ious else 0.0
    for key, column in DIAGNOSTICS.items():
        m[f"{key}_mean"] = _nanmean([r[column] for r in ious])
    for a in layout.HAND_ACTIONS:
        v = [r["iou"] for r in ious if r["action"] == a]
        m[f"iou_{a}"] = float(np.mean(v)) if v else 0.0
        m[f"iou_{a}_pairs"] = len(v)
        m[f"empty_masks_{a}"] = sum(r["mask_pixels"] == 0 for r in ious if r["action"] == a)
        whole = [r["whole_object_iou"] for r in ious if r["action"] == a]
        m[f"iou_whole_object_{a}"] = float(np.mean(whole)) if whole else 0.0
        for key, column in DIAGNOSTICS.items():
            m[f"{key}_{a}"] = _nanmean([r[column] for r in ious if r["action"] == a])
    return m


def _nanmean(values) -> float:
    finite = [v for v in values if np.isfinite(v)]
    return float(np.mean(finite)) if finite else float("nan")
