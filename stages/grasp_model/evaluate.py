"""Generate grasps for every (object, action it affords) of a split and judge them; the figures."""
from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass

import numpy as np
import torch

from hoi.grasp.intent import group_mask
from hoi.grasp.scene import points_on_links
from hoi.models import grasp_generator
from hoi.models.grasp_generator import EnergyGuidance, GraspGenerator, frame_origin
from hoi.objects.upright import random_rotations
from schemas.taxonomy import AFFORDANCES, HOLDING_ACTIONS
from stages.grasp_model.data import Condition, Grasps, Instructions, Objects
from stages.grasp_model.judging import TARGET_POINTS, GraspResult, ObjectJudge, affordance_region


def object_judge(objects: Objects, o: int, hand, limits) -> ObjectJudge:
    """The judge of object o: a synthetic instance's per-part convex pieces (rebuilt from its
    generator parameters, as ingest simulated it), else V-HACD of the whole mesh."""
    import trimesh

    from hoi.objects import generate
    from hoi.objects.physics import convex_decomposition, convex_parts

    mesh = trimesh.load(objects.meshes[o], force="mesh", process=False)
    params = json.loads(objects.params_json[o] or "{}")
    if params:
        pieces = convex_decomposition(generate(objects.category[o], np.random.default_rng(0), overrides=params))
    else:
        pieces = convex_parts(mesh)
    return ObjectJudge(hand, mesh, objects.points[o], objects.normals[o], objects.part_index[o], pieces, limits)


@dataclass(frozen=True)
class Sampling:
    """How grasps are drawn: classifier-free guidance w, and the steps of the two energy guidances."""
    guidance: float = 0.0
    penetration_step: float = 0.0   # away from the object's points inside the hand
    contact_step: float = 0.0       # the action's finger groups onto the predicted affordance region


@dataclass(frozen=True)
class Frame:
    """What the generator reads for a batch of B conditions, in its own frame."""
    condition: grasp_generator.Condition   # f, encoded
    origin: torch.Tensor    # (B, 3) the frame's origin in the (turned) object's
    points: torch.Tensor    # (B, N, 3) f's object points
    maps: torch.Tensor      # (B, N) their predicted affordance


def condition_inputs(model: GraspGenerator, objects: Objects, instructions: Instructions, conds: list[Condition],
                     per_condition: int, turn: torch.Tensor | None, centre: str) -> Frame:
    """f for `per_condition` copies of each condition (object turned by `turn` (3, 3) when given), in the
    generator's frame."""
    o = np.repeat([c.object_row for c in conds], per_condition)
    rows = [c.instruction for c in conds for _ in range(per_condition)]
    points = torch.from_numpy(objects.points[o][:, objects.subset])
    normals = torch.from_numpy(objects.normals[o][:, objects.subset])
    if turn is not None:
        points, normals = points @ turn.T, normals @ turn.T
    text = np.array([r["text_row"] for r in rows])
    maps = torch.from_numpy(instructions.maps[[r["map_row"] for r in rows]])
    origin = frame_origin(points, maps, centre)
    with torch.no_grad():
        condition = model.condition(points - origin[:, None], normals, maps,
                                    torch.from_numpy(instructions.tokens[text].astype(np.float32)),
                                    torch.from_numpy(instructions.token_mask[text]),
                                    torch.from_numpy(instructions.sentence[text]))
    return Frame(condition, origin, points - origin[:, None], maps)


def energy_guides(model: GraspGenerator, layer, frame: Frame, sampling: Sampling, pads: list | None = None,
                  actions: np.ndarray | None = None) -> tuple[EnergyGuidance, ...]:
    """The energy guidances `sampling` asks for, on the hands ĥ_z decodes to. Penetration: Σ depth (cm)
    of f's points inside the hand (L_penetr of eq. 29 per sample). Contact (needs each grasp's action and
    the judge's finger pads, `pads`: per finger group its (links (P,), points in them (P, 3))): Σ over the
    groups the action needs of the distance (cm) from the group's nearest pad to the predicted region."""
    guides = []
    if sampling.penetration_step:
        guides.append(EnergyGuidance(
            lambda z0: layer.penetration_depth(frame.points, layer(model.decode(z0))).sum(1) * 100,
            sampling.penetration_step))
    if sampling.contact_step:
        targets = torch.stack([region_sample(points, affordance) for points, affordance in
                               zip(frame.points, frame.maps.numpy())])                       # (B, T, 3)
        needed = group_mask(actions).float()                                                   # (B, G)
        guides.append(EnergyGuidance(lambda z0: finger_distance_cm(layer(model.decode(z0)).link_poses, pads, needed,
                                                                   targets), sampling.contact_step))
    return tuple(guides)


def region_sample(points: torch.Tensor, affordance: np.ndarray) -> torch.Tensor:
    """TARGET_POINTS of the predicted region's points (N, 3) → (T, 3), evenly through it."""
    region = points[torch.from_numpy(affordance_region(affordance))]
    return region[np.linspace(0, len(region) - 1, TARGET_POINTS).round().astype(int)]


def finger_distance_cm(link_poses: torch.Tensor, pads: list, needed: torch.Tensor, targets: torch.Tensor):
    """(B,) Σ_g needed_g · min over group g's pads of the distance (cm) to the nearest target point."""
    total = torch.zeros(len(link_poses))
    for g, (link, local) in enumerate(pads):
        if needed[:, g].any():
            group = points_on_links(link_poses, link, local)                                 # (B, P_g, 3)
            total = total + needed[:, g] * torch.cdist(group, targets).amin(2).amin(1) * 100
    return total


def generate_and_judge(ctx, model, layer, objects, instructions, conds: list[Condition], judges: dict,
                       classifier, classifier_hand, sampling: Sampling, yaw: bool, physics: bool,
                       stream: str, refine_steps: int = 0, energy=None,
                       adjust: bool = True) -> tuple[list[dict], np.ndarray, dict]:
    """Per grasp a row (condition, judge's figures, classifier's class), the keypoints (n, 21, 3), and
    timings (generation, refinement and judging seconds), drawn as `sampling` says. refine_steps > 0:
    each grasp refined on ingest's grasp energy (weights `energy`) towards the predicted affordance
    region before it is judged; adjust = False: without the DAM."""
    p = ctx.params
    gen = torch.Generator().manual_seed(ctx.torch_seed("generate", stream))
    by_object: dict[int, list[Condition]] = {}
    for c in conds:
        by_object.setdefault(c.object_row, []).append(c)
    rows, keypoints, timing = [], [], {"generate_seconds": 0.0, "refine_seconds": 0.0, "judge_seconds": 0.0,
                                       "grasps": 0}
    rng = ctx.rng("refine", stream)
    progress = ctx.log.progress(len(conds), f"{stream} conditions")
    for o, mine in sorted(by_object.items()):
        turn = random_rotations(1, "yaw", gen)[0] if yaw else None
        t0 = time.perf_counter()
        frame = condition_inputs(model, objects, instructions, mine, p.grasps_per_condition, turn, p.centre)
        actions = np.repeat([c.action for c in mine], p.grasps_per_condition)
        guides = energy_guides(model, layer, frame, sampling, judges[o].finger_pads(), actions)
        params = layer.translate(model.sample(frame.condition, p.ddim_steps, sampling.guidance, gen, adjust=adjust,
                                              guides=guides), frame.origin)
        if turn is not None:
            params = layer.rotate(params, turn.T.expand(len(params), 3, 3))
        hand = layer(params)
        timing["generate_seconds"] += time.perf_counter() - t0
        targets = [c.target_parts for c in mine for _ in range(p.grasps_per_condition)]
        if refine_steps:
            t0 = time.perf_counter()
            regions = [predicted_region(objects, instructions, o, c)
                       for c in mine for _ in range(p.grasps_per_condition)]
            refined = judges[o].refine(hand.trans, hand.rot, hand.q, actions, regions, refine_steps, energy, rng)
            params = layer.params_from_hand(refined["trans"], refined["rot"], refined["q"])
            hand = layer(params)
            timing["refine_seconds"] += time.perf_counter() - t0
        t0 = time.perf_counter()
        results = judges[o].judge(hand.trans, hand.rot, hand.q, actions, targets, physics=physics)
        predicted = classify(classifier, classifier_hand, objects.points[o], hand)
        timing["judge_seconds"] += time.perf_counter() - t0
        timing["grasps"] += len(actions)
        for k, result in enumerate(results):
            c = mine[k // p.grasps_per_condition]
            rows.append(grasp_row(objects, c, result, int(predicted[k]), params[k]))
        keypoints.append(hand.keypoints.numpy())
        progress.advance(len(mine))
    return rows, np.concatenate(keypoints) if keypoints else np.zeros((0, 21, 3)), timing


def predicted_region(objects: Objects, instructions: Instructions, o: int, c: Condition) -> np.ndarray:
    """The object points (n, 3) that the condition's predicted affordance map (point_affordance's, on f's
    points) says afford the action: what refinement pulls the fingers onto."""
    points = objects.points[o][objects.subset]
    return points[affordance_region(instructions.maps[c.instruction["map_row"]])]


def classify(classifier, classifier_hand, object_points: np.ndarray, hand) -> np.ndarray:
    """The pseudo_label classifier's class (eqs. 31–32) of each generated hand on the object, its
    surface sampled as ingest samples a hand (`classifier_hand`: the ShadowHand with ingest's points)."""
    with torch.no_grad():
        points = classifier_hand.surface_points(classifier_hand.forward_kinematics(hand.trans, hand.rot, hand.q))
    return classifier.probabilities(object_points, points.numpy(), hand.rot.numpy()).argmax(1)


def grasp_row(objects: Objects, c: Condition, result: GraspResult, predicted: int, params) -> dict:
    r = c.instruction
    return {"object_id": objects.ids[c.object_row], "category": objects.category[c.object_row],
            "action": AFFORDANCES[c.action], "label": c.action, "instruction_id": r["instruction_id"],
            "phrasing": r["phrasing"], "part": r["part"], "predicted": predicted,
            "semantic_correct": predicted == c.action, **asdict(result),
            "params": [float(x) for x in params]}


def data_rows(objects: Objects, grasps: Grasps, layer, judges: dict, classifier, classifier_hand,
              instructions: Instructions, split: str) -> tuple[list[dict], np.ndarray]:
    """The split's own grasps judged the same way: the data's ceiling."""
    by_sample = {}
    for r in instructions.rows:
        by_sample.setdefault(r["sample_id"], r)
    rows, keypoints = [], []
    for o in sorted(judges):
        idx = [i for i in np.flatnonzero(grasps.split == split) if grasps.object_row[i] == o
               and grasps.sample_ids[i] in by_sample]
        if not idx:
            continue
        hand = layer(torch.from_numpy(grasps.params[idx]))
        conds = [Condition(o, int(grasps.label[i]), by_sample[grasps.sample_ids[i]],
                           objects.target_parts(o, int(grasps.label[i]), by_sample[grasps.sample_ids[i]]["part"]))
                 for i in idx]
        results = judges[o].judge(hand.trans, hand.rot, hand.q, grasps.label[idx], [c.target_parts for c in conds])
        predicted = classify(classifier, classifier_hand, objects.points[o], hand)
        rows += [grasp_row(objects, c, res, int(k), grasps.params[i])
                 for c, res, k, i in zip(conds, results, predicted, idx)]
        keypoints.append(hand.keypoints.numpy())
    return rows, np.concatenate(keypoints) if keypoints else np.zeros((0, 21, 3))


def summarise(rows: list[dict], keypoints: np.ndarray, prefix: str, seed: int = 0) -> dict[str, float]:
    """Overall, per action and per category: the paper's figures and ours."""
    from hoi.metrics import diversity

    out: dict[str, float] = {}

    def put(scope: str, group: list[dict]):
        if not group:
            return
        name = f"{prefix}{scope}"
        holding = [r["displacement_cm"] for r in group if r["label"] in HOLDING_ACTIONS
                   and not np.isnan(r["displacement_cm"])]
        out.update({f"{name}grasps": len(group),
                    f"{name}semantic_acc": float(np.mean([r["semantic_correct"] for r in group])),
                    f"{name}part_hit": float(np.mean([r["part_hit"] for r in group])),
                    f"{name}pass_rate": float(np.mean([r["accepted"] for r in group])),
                    f"{name}contact_ratio": float(np.mean([r["contact"] for r in group])),
                    f"{name}penetration_cm3_mean": float(np.mean([r["penetration_volume_cm3"] for r in group])),
                    f"{name}penetration_cm3_median": float(np.median([r["penetration_volume_cm3"] for r in group])),
                    f"{name}max_depth_mm_mean": float(np.mean([r["max_depth_mm"] for r in group]))})
        if holding:
            out[f"{name}displacement_cm_median"] = float(np.median(holding))
            out[f"{name}displacement_cm_mean"] = float(np.mean(holding))

    put("", rows)
    for action in sorted({r["action"] for r in rows}):
        put(f"{action}_", [r for r in rows if r["action"] == action])
    for category in sorted({r["category"] for r in rows}):
        put(f"{category}_", [r for r in rows if r["category"] == category])
    if len(keypoints) >= 2:
        out[f"{prefix}entropy"], out[f"{prefix}cluster_size"] = diversity(keypoints, seed=seed)
    return out
