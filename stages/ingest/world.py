"""The synthetic world: which object instances exist, and the grasps built on each (one shard each)."""
from __future__ import annotations

import functools
import json
from collections import Counter
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from schemas.ingest import POOLS, SPLITS
from schemas.taxonomy import AFFORDANCES, CATEGORIES, HOLDING_ACTIONS, HOOK_ACTIONS, NO_GRASP, NULL

if TYPE_CHECKING:
    import torch

    from hoi.grasp.judge import Verdict

NO_GRASP_CLEARANCE_M = (0.01, 0.08)  # a No-grasp hand is this far from the object: near, not touching
RESCUE_QUOTA = 2  # rescue rounds retry a request until it has this many accepted grasps


def plan_instances(params) -> list[dict]:
    """Every instance to build: id, category, pool, split. Each pool's instances of a category take
    consecutive places of a 10-long split pattern, from a place that moves on by 3 per category (so
    one instance per category still covers every split) and by half the pattern for the unlabelled
    pool; the pattern spreads each split's places evenly, so that 7 consecutive ones always hold a
    test and a val instance (with the splits in blocks, a category could get none)."""
    pattern = split_pattern(params.split_fractions)
    plan = []
    for c, category in enumerate(CATEGORIES):
        for k, (pool, count) in enumerate(zip(POOLS, (params.labelled_instances, params.unlabelled_instances))):
            start = 3 * c + k * len(pattern) // 2
            for i in range(count):
                plan.append({"object_id": f"{category}-{pool[0]}{i:03d}", "category": category, "pool": pool,
                             "split": pattern[(start + i) % len(pattern)]})
    return plan


def split_pattern(fractions, length: int = 10) -> list[str]:
    """`length` splits in the given shares, each split's places spread evenly: (0.6, 0.2, 0.2) gives
    train train val test train train train val test train."""
    counts = [round(length * f) for f in fractions]
    places = [((k + 0.5) / n, s) for s, n in zip(SPLITS, counts) for k in range(n)]
    return [s for _, s in sorted(places, key=lambda x: (x[0], SPLITS.index(x[1])))]


@functools.lru_cache(maxsize=2)
def _hand(points: int):
    from hoi.shadowhand import ShadowHand

    return ShadowHand.load(n_surface_points=points)


def build_instance(shard) -> dict:
    """One object instance and its accepted samples (shard size 1)."""
    import torch

    from hoi import metrics
    from hoi.grasp.scene import GraspScene
    from hoi.objects import generate, point_affordance, sample_surface
    from hoi.objects.sdf import ObjectSDF

    (spec,) = shard.items
    params, rng = shard.params, shard.rng()
    torch.manual_seed(shard.torch_seed())
    instance = generate(spec["category"], rng)
    points, normals, part_index = sample_surface(instance, params.object_points, rng)
    sdf = ObjectSDF(instance.mesh)
    scene = GraspScene(_hand(params.hand_points), points, normals, part_index, sdf)
    voxels = metrics.voxel_centres(instance.mesh.bounds)
    tried = _synthesise(scene, instance, voxels[sdf.contains(voxels)], spec["pool"], params, rng)
    chosen = _choose(tried, params) + _no_grasps(scene, params.no_grasp_per_instance, rng)
    return _pack(spec, instance, points, normals, part_index, point_affordance(instance, part_index),
                 scene.hand, chosen, tried)


def _requests(instance, params) -> list[tuple]:
    """(action, part, candidates per round) for every action a part affords, and Null on the parts
    that afford nothing (all of them in one request)."""
    per_round = params.candidates_per_action
    requests = [(a, i, per_round) for i, part in enumerate(instance.parts) for a in part.affordances]
    null_parts = np.array([i for i, part in enumerate(instance.parts) if not part.affordances])
    if len(null_parts) and params.null_per_instance:
        requests.append((NULL, null_parts, per_round))
    return requests


def _synthesise(scene, instance, voxels: np.ndarray, pool: str, params, rng) -> list[Tried]:
    """Rounds of place, close, refine and judge (stages.ingest.synthesis) until every request has
    its grasps or the rounds run out; every judged candidate."""
    from hoi.grasp.energy import EnergyWeights
    from hoi.grasp.judge import Limits, judge
    from hoi.objects.physics import convex_decomposition
    from hoi.physics import GraspSimulator
    from stages.ingest.synthesis import GraspSynthesizer

    weights = EnergyWeights(params.contact_weight, params.penetration_weight, params.prior_weight)
    synth = GraspSynthesizer(scene, params.optimisation_steps, weights)
    limits = Limits(params.max_penetration_cm3, params.max_displacement_cm)
    requests = _requests(instance, params)
    simulator = GraspSimulator(convex_decomposition(instance), instance.mesh.center_mass)
    tried: list[Tried] = []
    try:
        for round_ in range(params.synthesis_rounds + params.rescue_rounds):
            candidates = synth.close(synth.candidates(requests, rng))
            iterates = synth.optimise(candidates, rng)
            if pool == "unlabelled":
                iterates = _add_pose_noise(scene.hand, iterates, params.unlabelled_pose_noise_mm, rng)
            grasp, verdicts = judge(scene, iterates, candidates.intent(), voxels, simulator, limits)
            tried += [Tried(int(candidates.action[b]), candidates.part[b], grasp["trans"][b], grasp["rot"][b],
                            grasp["q"][b], float(grasp["energy"][b]), v) for b, v in enumerate(verdicts)]
            accepted = Counter(t.request for t in tried if t.verdict.accepted)
            requests = still_wanted(requests, accepted, round_ + 1, params)
            if not requests:
                break
    finally:
        simulator.close()
    return tried


def still_wanted(requests: list[tuple], accepted: Counter, rounds_done: int, params) -> list[tuple]:
    """The requests the next round retries: those short of their quota during the synthesis rounds,
    after them (the rescue rounds) only those with fewer than RESCUE_QUOTA accepted grasps."""
    def have(request):
        return accepted[_request(request[0], request[1])]

    if rounds_done < params.synthesis_rounds:
        return [r for r in requests if have(r) < _quota(r[0], params)]
    return [r for r in requests if have(r) < min(RESCUE_QUOTA, _quota(r[0], params))]


@dataclass(frozen=True)
class Tried:
    """One optimised and judged candidate grasp."""
    action: int
    part: int | np.ndarray     # target part index, or the Null parts' indices
    trans: torch.Tensor        # (3,)
    rot: torch.Tensor          # (3, 3)
    q: torch.Tensor            # (24,)
    energy: float
    verdict: Verdict

    @property
    def request(self) -> tuple[int, str]:
        return _request(self.action, self.part)


def _request(action: int, part) -> tuple[int, str]:
    """The (action, part) request a grasp was made for, as a dict key (a part may be an index array)."""
    return int(action), str(part)


def _quota(action: int, params) -> int:
    return params.null_per_instance if action == NULL else params.grasps_per_action


def _choose(tried: list[Tried], params) -> list[dict]:
    """Per request (action, part): the accepted grasps with the lowest energy, up to the quota."""
    by_request: dict[tuple[int, str], list[Tried]] = {}
    for t in tried:
        by_request.setdefault(t.request, []).append(t)
    chosen = []
    for members in by_request.values():
        accepted = sorted((t for t in members if t.verdict.accepted), key=lambda t: t.energy)
        for t in accepted[:_quota(members[0].action, params)]:
            v = t.verdict
            chosen.append({"label": t.action, "part": t.part, "trans": t.trans, "rot": t.rot, "q": t.q,
                           "sim_displacement_cm": v.sim_displacement_cm,
                           "penetration_volume_cm3": v.penetration_volume_cm3, "contact": v.contact,
                           "held_6dir": v.held_6dir})
    return chosen


def _no_grasps(scene, count: int, rng) -> list[dict]:
    """Hands near the object without touching it: palm towards a random surface point, 2–6 cm off."""
    import torch

    from stages.ingest.actions import fingers, joints
    from stages.ingest.placement import FINGER_AXIS, PALM_NORMAL, frame

    out, tries = [], 0
    while len(out) < count and tries < 20 * count:
        tries += 1
        k = int(rng.integers(len(scene.points)))
        x, n = scene.points[k], scene.normals[k]
        u = np.cross(n, rng.normal(size=3))
        rot = frame(torch.tensor(-n), torch.tensor(u / np.linalg.norm(u), dtype=torch.float32),
                    PALM_NORMAL, FINGER_AXIS).float()
        q = joints(scene.hand, fingers(*rng.uniform(0.0, 0.6, 2)))
        trans = (torch.tensor(x + n * rng.uniform(0.04, 0.09), dtype=torch.float32)
                 - rot @ torch.tensor([0.0, -0.01, 0.04]))
        poses = scene.hand.forward_kinematics(trans[None], rot[None], q[None])
        clearance = scene.sdf.signed_distance(scene.hand.surface_points(poses)[0].numpy()).min()
        if NO_GRASP_CLEARANCE_M[0] <= clearance <= NO_GRASP_CLEARANCE_M[1]:
            out.append({"label": NO_GRASP, "part": "", "trans": trans, "rot": rot, "q": q,
                        "sim_displacement_cm": float("nan"), "penetration_volume_cm3": 0.0, "contact": False,
                        "held_6dir": False})
    return out


def _add_pose_noise(hand, iterates: list[dict], sigma_mm: float, rng) -> list[dict]:
    """Capture noise of the unlabelled pool: translation σ mm, rotation σ/2 degrees, joints 0.03σ rad;
    one draw per grasp, the same for each of its optimisation iterates."""
    import torch

    from hoi.shadowhand import axis_angle_to_matrix

    B, J = iterates[0]["q"].shape
    shift = torch.tensor(rng.normal(0, sigma_mm / 1000, (B, 3)), dtype=torch.float32)
    turn = axis_angle_to_matrix(torch.tensor(rng.normal(0, np.radians(sigma_mm / 2), (B, 3)), dtype=torch.float32))
    bend = torch.tensor(rng.normal(0, 0.03 * sigma_mm, (B, J)), dtype=torch.float32)
    return [{**g, "trans": g["trans"] + shift, "rot": turn @ g["rot"], "q": hand.couple(g["q"] + bend)}
            for g in iterates]


def _pack(spec, instance, points, normals, part_index, point_label, hand, chosen, tried) -> dict:
    import torch

    n = len(chosen)
    if n:
        with torch.no_grad():
            poses = hand.forward_kinematics(torch.stack([s["trans"] for s in chosen]),
                                            torch.stack([s["rot"] for s in chosen]),
                                            torch.stack([s["q"] for s in chosen]))
            hand_points = hand.surface_points(poses).numpy().astype(np.float32)
            keypoints = hand.keypoints(poses).numpy().astype(np.float32)
    else:
        hand_points = np.zeros((0, len(hand.surface.link), 3), np.float32)
        keypoints = np.zeros((0, 21, 3), np.float32)
    samples = []
    for i, s in enumerate(chosen):
        part = s["part"]
        samples.append({
            "sample_id": f"{spec['object_id']}-{i:03d}", "object_id": spec["object_id"], "category": spec["category"],
            "pool": spec["pool"], "split": spec["split"], "hand_model": "shadowhand", "label": int(s["label"]),
            "target_part": ("" if isinstance(part, str)
                            else "+".join(instance.parts[j].name for j in np.atleast_1d(part))),
            "hand_pose_json": json.dumps({"root_trans": s["trans"].tolist(), "root_rot": s["rot"].reshape(-1).tolist(),
                                          "q": s["q"].tolist()}),
            "sim_displacement_cm": s["sim_displacement_cm"], "penetration_volume_cm3": s["penetration_volume_cm3"],
            "contact": s["contact"], "held_6dir": s["held_6dir"]})
    accepted = Counter(AFFORDANCES[t.action] for t in tried if t.verdict.accepted)
    rejected = Counter(f"{AFFORDANCES[t.action]}|{t.verdict.reason}" for t in tried if not t.verdict.accepted)
    return {
        "object": {"object_id": spec["object_id"], "category": spec["category"], "pool": spec["pool"],
                   "split": spec["split"], "params_json": json.dumps(instance.params, sort_keys=True),
                   "part_names_json": json.dumps(list(instance.part_names)),
                   "part_affordances_json": json.dumps([list(part.affordances) for part in instance.parts])},
        "mesh_vertices": np.asarray(instance.mesh.vertices, dtype=np.float64),
        "mesh_faces": np.asarray(instance.mesh.faces, dtype=np.int64),
        "points": points, "normals": normals, "part_index": part_index, "point_label": point_label,
        "hand_points": hand_points, "keypoints": keypoints, "samples": samples,
        "tried": dict(Counter(AFFORDANCES[t.action] for t in tried)), "accepted": dict(accepted),
        "rejected": dict(rejected),
    }


def metrics(objects: list[dict], samples: list[dict], results: list[dict], seed: int) -> dict[str, float]:
    """metrics.json of ingest: counts, acceptance and rejections, quality figures, diversity."""
    from hoi.metrics import diversity

    out: dict[str, float] = {"objects": len(objects), "samples": len(samples),
                             "samples_labelled": sum(s["pool"] == "labelled" for s in samples),
                             "samples_unlabelled": sum(s["pool"] == "unlabelled" for s in samples)}

    def label(s):
        return s.get("true_label", s["label"])

    for (category, cls), n in sorted(Counter((s["category"], label(s)) for s in samples).items()):
        out[f"count_{category}_{AFFORDANCES[cls]}"] = n
    tried, accepted, rejected = Counter(), Counter(), Counter()
    for r in results:
        tried.update(r["tried"]), accepted.update(r["accepted"]), rejected.update(r["rejected"])
    for name, n in sorted(tried.items()):
        out[f"acceptance_rate_{name}"] = accepted[name] / n
    for key, n in sorted(rejected.items()):
        name, reason = key.split("|")
        out[f"rejected_{name}_{reason.replace(' ', '_')}"] = n
    holding = [s for s in samples if label(s) in HOLDING_ACTIONS]
    hooks = [s for s in samples if label(s) in HOOK_ACTIONS]
    grasps = [s for s in samples if label(s) != NO_GRASP]
    if holding:
        d = np.array([s["sim_displacement_cm"] for s in holding])
        out.update(sim_displacement_median_cm=float(np.median(d)), sim_displacement_p90_cm=float(np.percentile(d, 90)),
                   held_6dir_share_of_holding=float(np.mean([s["held_6dir"] for s in holding])))
    if hooks:
        d = np.array([s["sim_displacement_cm"] for s in hooks])
        out.update(hook_displacement_median_cm=float(np.median(d)),
                   hook_displacement_p90_cm=float(np.percentile(d, 90)))
    if grasps:
        v = np.array([s["penetration_volume_cm3"] for s in grasps])
        out.update(penetration_volume_median_cm3=float(np.median(v)),
                   penetration_volume_p90_cm3=float(np.percentile(v, 90)))
    for cls in sorted({label(s) for s in samples}):
        members = [s for s in samples if label(s) == cls]
        out[f"contact_ratio_{AFFORDANCES[cls]}"] = float(np.mean([s["contact"] for s in members]))
    if len(grasps) >= 2:
        rows = {s["sample_id"]: (s["shard"], s["row"]) for s in grasps}
        keypoints = np.stack([results[sh]["keypoints"][row] for sh, row in rows.values()])
        out["diversity_entropy"], out["diversity_cluster_size"] = diversity(keypoints, seed=seed)
    return out
