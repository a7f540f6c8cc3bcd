"""Which grasps are executed, and everything an episode needs: the object and the target grasp."""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from pipeline.shards import seed_sequence
from schemas import ingest as ingest_layout
from schemas.taxonomy import AFFORDANCE_ID
from stages.execute.scene import TABLE_BLIND_LINKS, ObjectModel
from stages.execute.script import Target

LIMIT_SLACK_RAD = 1e-3  # float32 round-off of a joint stored at its limit


@dataclass(frozen=True)
class EpisodeSpec:
    episode_id: str
    object_id: str
    category: str
    action: str
    source: str                 # "generated" | "data" (grasp_model's `source`)
    grasp_row: int              # row in grasp_model's params.npy
    part: str                   # the part the instruction names ("" for none)


def plan_episodes(grasps: list[dict], per_condition: int, seed: int, stage: str) -> list[EpisodeSpec]:
    """For every (test object, action) with generated grasps: `per_condition` of them drawn at random
    (seeded by the condition, not the best judged) and as many of the test split's own grasps of that
    (object, action) as there are, up to `per_condition`. Ordered by object, then action."""
    pools: dict[tuple, dict[str, list[dict]]] = {}
    for row in grasps:
        if row["test_set"] == "canonical":
            pools.setdefault((row["object_id"], row["action"]), {}).setdefault(row["source"], []).append(row)
    episodes = []
    for (object_id, action), by_source in sorted(pools.items()):
        if "generated" not in by_source:
            continue
        for source in ("generated", "data"):
            rows = sorted(by_source.get(source, []), key=lambda r: r["row"])
            rng = np.random.default_rng(seed_sequence(seed, stage, "draw", object_id, action, source))
            for k, i in enumerate(sorted(rng.permutation(len(rows))[:per_condition])):
                r = rows[i]
                episodes.append(EpisodeSpec(f"{object_id}/{action}/{source}/{k}", object_id, r["category"], action,
                                            source, int(r["row"]), r["part"]))
    return episodes


def load_object(ingest: Path, row: dict) -> ObjectModel:
    """An ingest object with its simulation pieces: a synthetic instance's per-part convex pieces (rebuilt
    from its generator parameters, as ingest simulated it), else V-HACD of the whole mesh."""
    import trimesh

    from hoi.objects import generate
    from hoi.objects.physics import convex_decomposition, convex_parts

    mesh = trimesh.load(ingest / row["mesh"], force="mesh", process=False)
    generator = json.loads(row["params_json"] or "{}")
    if generator:
        pieces = convex_decomposition(generate(row["category"], np.random.default_rng(0), overrides=generator))
    else:
        pieces = convex_parts(mesh)
    points = np.load(ingest / ingest_layout.OBJECT_POINTS, mmap_mode="r")[row["row"]].astype(np.float64)
    normals = np.load(ingest / ingest_layout.OBJECT_NORMALS, mmap_mode="r")[row["row"]].astype(np.float64)
    part_index = np.load(ingest / ingest_layout.OBJECT_PART_INDEX, mmap_mode="r")[row["row"]].astype(np.int64)
    return ObjectModel(row["object_id"], row["category"], mesh, pieces, points, normals, part_index,
                       json.loads(row["part_names_json"]))


def target_parts(object_row: dict, action: str, part_name: str) -> np.ndarray:
    """Part indices an instruction points at: the part it names when that part affords the action, else
    every part that does (as grasp_model and point_affordance read an instruction)."""
    names = json.loads(object_row["part_names_json"])
    affords = json.loads(object_row["part_affordances_json"])
    action_id = AFFORDANCE_ID[action]
    affording = [j for j, a in enumerate(affords) if action_id in a]
    named = [j for j in affording if names[j] == part_name]
    return np.array(named or affording, dtype=int)


def targets(layer, params: np.ndarray, specs: list[EpisodeSpec], object_row: dict) -> list[Target]:
    """The target grasps of `specs` (one object) decoded from their hand parameters (n, param_dim), object
    frame, by the layer grasp_model judged them with (its joints are clamped to the limits there)."""
    for spec, row in zip(specs, params):
        if not np.isfinite(row).all():
            raise ValueError(f"grasp_model params.npy row {spec.grasp_row} (episode {spec.episode_id}): "
                             f"non-finite hand parameters")
    with torch.no_grad():
        hand = layer(torch.as_tensor(params, dtype=torch.float32))
    palms = np.tile(np.eye(4), (len(specs), 1, 1))
    palms[:, :3, :3], palms[:, :3, 3] = hand.rot.double().numpy(), hand.trans.double().numpy()
    surface = layer.hand.surface.link
    clear = ~torch.isin(surface, torch.tensor([layer.hand.link_names.index(n) for n in TABLE_BLIND_LINKS]))
    goals = [Target(palms[i], hand.q[i].double().numpy(), hand.keypoints[i].double().numpy(),
                    hand.points[i][clear].double().numpy(), AFFORDANCE_ID[s.action],
                    target_parts(object_row, s.action, s.part)) for i, s in enumerate(specs)]
    for spec, goal in zip(specs, goals):
        check_target(goal, layer.hand, f"episode {spec.episode_id} (grasp_model params.npy row {spec.grasp_row})")
    return goals


def check_target(target: Target, hand, where: str) -> None:
    """Refuse a target the hand cannot take: non-finite values, or joints outside the hand's limits."""
    if not all(np.isfinite(a).all() for a in (target.palm, target.q, target.keypoints)):
        raise ValueError(f"{where}: the target grasp holds NaN or infinite values")
    lower, upper = hand.lower.double().numpy(), hand.upper.double().numpy()
    outside = np.flatnonzero((target.q < lower - LIMIT_SLACK_RAD) | (target.q > upper + LIMIT_SLACK_RAD))
    if len(outside):
        names = ", ".join(f"{hand.joint_names[j]}={target.q[j]:.3f} (limits {lower[j]:.3f}..{upper[j]:.3f})"
                          for j in outside)
        raise ValueError(f"{where}: target joint(s) outside the hand's limits: {names}")

