"""grasp_model: train the generator on the train split's grasps, choose the guidance scale on val,
generate and judge grasps for every (test object, action it affords), in the canonical pose and in a
random yaw, beside the test split's own grasps judged the same way."""
from __future__ import annotations

import json
import time
from dataclasses import replace

import numpy as np
import torch

from hoi.grasp.energy import EnergyWeights
from hoi.grasp.judge import Limits
from hoi.hand_layers import LEARNABLE, hand_layer
from schemas import grasp_model as layout
from schemas import ingest as ingest_layout
from schemas import pseudo_label as label_layout
from schemas.outputs import arrow_schema
from stages.grasp_model import data
from stages.grasp_model.evaluate import Sampling, data_rows, generate_and_judge, object_judge, summarise
from stages.grasp_model.train import Sampler, train


def run(ctx):
    p = ctx.params
    ingest, labels = ctx.upstream["ingest"], ctx.upstream["pseudo_label"]
    layer = hand_layer(_hand_model(ingest.path), p.hand_points)
    objects = data.load_objects(ingest.path, p.object_points)
    grasps = data.load_grasps(ingest.path, labels.path, objects, layer)
    instructions = data.load_instructions(ctx.upstream["instructions"].path, ctx.upstream["point_affordance"].path,
                                          objects)
    for model_name, count in sorted(grasps.left_out.items()):
        ctx.log(f"left out {count} samples of hand model {model_name}: no kinematic layer")
        ctx.metrics[f"samples_left_out_{model_name}"] = count
    sampler = Sampler(objects, grasps, instructions, layer, p.rotation, p.centre)
    if not len(sampler):
        raise ValueError(f"{ctx.upstream['instructions'].path}: no seen-phrasing instruction of a train-split grasp "
                         "of the 8 actions; nothing to train on")
    ctx.metrics.update(train_pairs=len(sampler), grasps_train=int((grasps.split == "train").sum()))
    model, stats = train(ctx, sampler, layer)
    ctx.metrics.update(stats)
    model.eval()

    from hoi.models.grasp_classifier import GraspClassifier
    from hoi.shadowhand import ShadowHand

    classifier = GraspClassifier(labels.path / label_layout.CLASSIFIER,
                                 json.loads((labels.path / label_layout.CLASSIFIER_CONFIG).read_text()))
    ingest_hand = ShadowHand.load(n_surface_points=_ingest_hand_points(ingest.path))
    ingest_params = ingest.manifest["params"]
    limits = Limits(ingest_params["max_penetration_cm3"], ingest_params["max_displacement_cm"])
    args = (model, layer, objects, instructions)

    val, _ = data.conditions(objects, instructions, "val")
    val_judges = {o: object_judge(objects, o, ingest_hand, limits) for o in sorted({c.object_row for c in val})}
    sampling = choose_sampling(ctx, args, val, val_judges, classifier, ingest_hand)
    save_model(ctx, model, layer, sampling, objects, len(ingest_hand.surface.link), limits)

    test, missing = data.conditions(objects, instructions, "test")
    ctx.metrics.update(test_conditions=len(test), test_conditions_without_instruction=missing)
    ctx.log(f"judging {len(test)} test conditions × {p.grasps_per_condition} grasps ({sampling})")
    judges = {o: object_judge(objects, o, ingest_hand, limits) for o in sorted({c.object_row for c in test})}
    energy = EnergyWeights(ingest_params["contact_weight"], ingest_params["penetration_weight"],
                           ingest_params["prior_weight"])
    tables = []
    # (name, random yaw, refinement steps, DAM): the no-DAM set decodes the same weights' DDIM estimate;
    # the canonical, no-DAM and refined sets start from the same noise, so each is a paired comparison
    test_sets = [("canonical", False, 0, True), ("yaw", True, 0, True)]
    if model.dam is not None:
        test_sets.append(("no_dam", False, 0, False))
    if p.refine_steps:
        test_sets.append(("refined", False, p.refine_steps, True))
    for test_set, yaw, refine_steps, adjust in test_sets:
        rows, keypoints, timing = generate_and_judge(ctx, *args, test, judges, classifier, ingest_hand, sampling,
                                                     yaw=yaw, physics=True, stream="yaw" if yaw else "test",
                                                     refine_steps=refine_steps, energy=energy, adjust=adjust)
        prefix = "test_" if test_set == "canonical" else f"test_{test_set}_"
        ctx.metrics.update(summarise(rows, keypoints, prefix))
        ctx.timings[f"{prefix}generate_ms_per_grasp"] = 1000 * timing["generate_seconds"] / max(timing["grasps"], 1)
        ctx.timings[f"{prefix}refine_ms_per_grasp"] = 1000 * timing["refine_seconds"] / max(timing["grasps"], 1)
        ctx.timings[f"{prefix}judge_seconds"] = timing["judge_seconds"]
        tables += [{**r, "source": "generated", "test_set": test_set} for r in rows]
    t0 = time.perf_counter()
    rows, keypoints = data_rows(objects, grasps, layer, judges, classifier, ingest_hand, instructions, "test")
    ctx.timings["test_data_judge_seconds"] = time.perf_counter() - t0
    ctx.metrics.update(summarise(rows, keypoints, "test_data_"))
    tables += [{**r, "source": "data", "test_set": "canonical"} for r in rows]
    write_grasps(ctx, tables)
    write_previews(ctx, objects, layer, tables)
    m = ctx.metrics
    ctx.log(f"test: {m.get('test_grasps', 0)} grasps, semantic ACC {m.get('test_semantic_acc', np.nan):.3f}, "
            f"part hit {m.get('test_part_hit', np.nan):.3f}, pass {m.get('test_pass_rate', np.nan):.3f}, "
            f"penetration median {m.get('test_penetration_cm3_median', np.nan):.2f} cm³, contact "
            f"{m.get('test_contact_ratio', np.nan):.3f}, entropy {m.get('test_entropy', np.nan):.2f}; "
            f"data: ACC {m.get('test_data_semantic_acc', np.nan):.3f}, pass {m.get('test_data_pass_rate', np.nan):.3f}")


def choose_sampling(ctx, args, val, judges, classifier, hand) -> Sampling:
    """The classifier-free guidance scale of `guidance_grid`, then with it the penetration guidance step of
    `penetration_guidance_grid`, then with both the contact guidance step of `contact_guidance_grid`, each
    the one whose val grasps score best: the share that the classifier reads as the instructed class,
    touching the instructed part, within the penetration limit (the geometry alone; no physics on val).
    Every candidate starts from the same noise, so the comparison sees the sampling, not the draw (on
    draws of their own one scale's score moved by 0.04)."""
    p = ctx.params
    if p.guidance < 0 or not val:
        return Sampling(max(p.guidance, 0.0))

    def score(sampling: Sampling, name: str) -> float:
        rows, _, _ = generate_and_judge(ctx, *args, val, judges, classifier, hand, sampling, yaw=False,
                                        physics=False, stream="val")
        value = float(np.mean([r["semantic_correct"] and r["part_hit"] and r["reason"] != "penetration"
                               for r in rows]))
        ctx.metrics[f"val_{name}_score"] = value
        ctx.metrics[f"val_{name}_semantic_acc"] = float(np.mean([r["semantic_correct"] for r in rows]))
        ctx.metrics[f"val_{name}_penetration_cm3_median"] = float(np.median([r["penetration_volume_cm3"]
                                                                              for r in rows]))
        ctx.log(f"val: {name.replace('_', ' ')}: score {value:.3f}")
        return value

    def best(grid, make, name: str, scores: dict | None = None) -> Sampling:
        scores = dict(scores or {})
        for value in grid:
            if value not in scores:
                scores[value] = score(make(value), f"{name}_{value:g}")
        return make(max(scores, key=scores.get)), scores

    chosen, scores = best(p.guidance_grid, lambda w: Sampling(w), "guidance")
    chosen, scores = best(p.penetration_guidance_grid, lambda s: replace(chosen, penetration_step=s),
                          "penetration_guidance", {chosen.penetration_step: max(scores.values())})
    chosen, _ = best(p.contact_guidance_grid, lambda s: replace(chosen, contact_step=s), "contact_guidance",
                     {chosen.contact_step: max(scores.values())})
    ctx.metrics.update(guidance=chosen.guidance, penetration_guidance=chosen.penetration_step,
                       contact_guidance=chosen.contact_step)
    return chosen


def _hand_model(ingest) -> str:
    import pyarrow.parquet as pq

    models = set(pq.read_table(ingest / ingest_layout.SAMPLES_TABLE, columns=["hand_model"])["hand_model"].to_pylist())
    learnable = sorted(models & set(LEARNABLE))
    if not learnable:
        raise ValueError(f"{ingest / ingest_layout.SAMPLES_TABLE}: no samples of a hand model with a kinematic layer "
                         f"(have {sorted(models)}; learnable: {', '.join(LEARNABLE)})")
    return learnable[0]


def _ingest_hand_points(ingest) -> int:
    first = sorted(ingest.glob(ingest_layout.HAND_POINTS.replace("{shard:05d}", "*")))[0]
    return int(np.load(first, mmap_mode="r").shape[1])


def save_model(ctx, model, layer, sampling: Sampling, objects, ingest_hand_points: int, limits: Limits) -> None:
    from safetensors.torch import save_file

    (ctx.out / layout.WEIGHTS).parent.mkdir(parents=True, exist_ok=True)
    save_file({k: v.contiguous() for k, v in model.state_dict().items()}, str(ctx.out / layout.WEIGHTS))
    ctx.write_json(layout.CONFIG, {"generator": model.config.to_json(), "hand_model": layer.name,
                                   "hand_points": ctx.params.hand_points, "object_points": ctx.params.object_points,
                                   "ddim_steps": ctx.params.ddim_steps, "guidance": sampling.guidance,
                                   "penetration_guidance": sampling.penetration_step,
                                   "contact_guidance": sampling.contact_step,
                                   "centre": ctx.params.centre,
                                   "ingest_points": int(objects.points.shape[1]),
                                   "ingest_hand_points": ingest_hand_points,
                                   "limits": [limits.max_penetration_cm3, limits.max_displacement_cm],
                                   "frame": "the object's own frame (ingest's), metres, +z up; the generator's "
                                            "origin moved to `centre` (hoi.models.grasp_generator.frame_origin)"})


def write_grasps(ctx, rows: list[dict]) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    (ctx.out / layout.GRASPS_TABLE).parent.mkdir(parents=True, exist_ok=True)
    np.save(ctx.out / layout.PARAMS, np.array([r["params"] for r in rows], dtype=np.float32).reshape(len(rows), -1))
    table = [{**{k: r[k] for k in layout.GRASP_COLUMNS if k != "row"}, "row": i} for i, r in enumerate(rows)]
    pq.write_table(pa.Table.from_pylist(table, schema=arrow_schema(layout.GRASP_COLUMNS)),
                   ctx.out / layout.GRASPS_TABLE)


def write_previews(ctx, objects, layer, rows: list[dict]) -> None:
    from stages.grasp_model.previews import contact_sheet

    folder = ctx.out / layout.PREVIEWS
    folder.mkdir(parents=True, exist_ok=True)
    written = 0
    for category in sorted({r["category"] for r in rows})[:ctx.params.preview_categories]:
        mine = [r for r in rows if r["category"] == category and r["test_set"] == "canonical"]
        object_id = mine[0]["object_id"]
        pairs = []
        for action in sorted({r["action"] for r in mine if r["object_id"] == object_id}):
            pick = [next((r for r in mine if r["object_id"] == object_id and r["action"] == action
                          and r["source"] == source), None) for source in ("generated", "data")]
            points = [None if r is None else layer(torch.tensor([r["params"]], dtype=torch.float32)).points[0].numpy()
                      for r in pick]
            pairs.append([(f"{action}: generated", points[0]), (f"{action}: data", points[1])])
        o = objects.ids.index(object_id)
        contact_sheet(folder / f"{category}.png", objects.points[o][objects.subset], pairs, object_id)
        written += 1
    ctx.log(f"previews: {written} contact sheets")
