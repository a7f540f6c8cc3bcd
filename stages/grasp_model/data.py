"""The grasp model's data: objects (points, normals, parts, meshes), grasps with a known class of the 8
actions as hand parameters, their instructions and those instructions' affordance maps."""
from __future__ import annotations

import json
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hoi.hand_layers import LEARNABLE
from schemas import ingest as ingest_layout
from schemas import point_affordance as affordance_layout
from schemas.instructions import PHRASINGS, read_embeddings, read_instructions
from schemas.pseudo_label import read_labels
from schemas.taxonomy import ACTIONS


@dataclass
class Objects:
    """Every ingest object (arrays row = ingest's object row), in its own frame, metres."""
    ids: list[str]
    category: list[str]
    split: list[str]
    params_json: list[str]
    meshes: list[Path]
    points: np.ndarray          # (O, P, 3) float32 ingest's surface sample
    normals: np.ndarray         # (O, P, 3)
    part_index: np.ndarray      # (O, P) int
    part_names: list[list[str]]
    part_affordances: list[list[list[int]]]
    subset: np.ndarray          # (N,) the points f and the losses use: an even subset of the P

    def affords(self, o: int) -> list[int]:
        """The actions some part of object o affords, in ACTIONS order."""
        have = {a for part in self.part_affordances[o] for a in part}
        return [a for a in ACTIONS if a in have]

    def target_parts(self, o: int, action: int, part_name: str) -> np.ndarray:
        """Part indices an instruction points at: the part it names when that part affords the action,
        else every part that does (as point_affordance's ground truth)."""
        affording = [j for j, a in enumerate(self.part_affordances[o]) if action in a]
        named = [j for j in affording if self.part_names[o][j] == part_name]
        return np.array(named or affording, dtype=int)


@dataclass
class Grasps:
    """Grasps of a known class of the 8 actions on hands with a kinematic model."""
    sample_ids: list[str]
    object_row: np.ndarray      # (S,)
    label: np.ndarray           # (S,)
    split: np.ndarray           # (S,) str
    params: np.ndarray          # (S, param_dim) float32 in the object frame
    left_out: Counter = field(default_factory=Counter)   # hand model -> samples without a layer


@dataclass
class Instructions:
    """Instruction rows of the 8 actions with their text embedding row and affordance map row."""
    rows: list[dict]            # instructions.parquet rows, plus `map_row`, `object_row`
    sentence: np.ndarray        # (n_texts, 384)
    tokens: np.ndarray          # (n_texts, T, 384) float16
    token_mask: np.ndarray      # (n_texts, T)
    maps: np.ndarray            # (n_maps, N) float32 at Objects.subset


def load_objects(ingest: Path, n_points: int) -> Objects:
    import pyarrow.parquet as pq

    table = sorted(pq.read_table(ingest / ingest_layout.OBJECTS_TABLE).to_pylist(), key=lambda o: o["row"])
    points = np.load(ingest / ingest_layout.OBJECT_POINTS).astype(np.float32)
    return Objects([o["object_id"] for o in table], [o["category"] for o in table], [o["split"] for o in table],
                   [o["params_json"] for o in table], [ingest / o["mesh"] for o in table], points,
                   np.load(ingest / ingest_layout.OBJECT_NORMALS).astype(np.float32),
                   np.load(ingest / ingest_layout.OBJECT_PART_INDEX).astype(np.int64),
                   [json.loads(o["part_names_json"]) for o in table],
                   [json.loads(o["part_affordances_json"]) for o in table],
                   even_subset(points.shape[1], n_points))


def even_subset(total: int, n: int) -> np.ndarray:
    """(≤ n,) every k-th of `total` points (ingest's are drawn at random over the surface, so any
    stride is an even sample of it)."""
    return np.arange(0, total, max(1, total // n))[:n]


def load_grasps(ingest: Path, pseudo_label: Path, objects: Objects, layer) -> Grasps:
    """Every sample whose pseudo_label class (labelled, accepted, validated, corrected; never
    `unresolved`, never the sealed truth) is one of the 8 actions, of a hand model with a layer."""
    import pyarrow.parquet as pq

    labels = read_labels(pseudo_label)
    path = ingest / ingest_layout.SAMPLES_TABLE
    rows = pq.read_table(path).to_pylist()
    object_row = {o: i for i, o in enumerate(objects.ids)}
    kept, left_out = [], Counter()
    for i, r in enumerate(rows):
        label, status = labels.get(r["sample_id"], (-1, "unresolved"))
        if status == "unresolved" or label not in ACTIONS:
            continue
        if r["hand_model"] not in LEARNABLE:
            left_out[r["hand_model"]] += 1
            continue
        if r["object_id"] not in object_row:
            raise ValueError(f"{path}: row {i} ({r['sample_id']}): field 'object_id' = {r['object_id']!r} "
                             f"is not in {ingest_layout.OBJECTS_TABLE}")
        kept.append({**r, "label": label})
    models = {r["hand_model"] for r in kept}
    if len(models) > 1:
        raise ValueError(f"{path}: samples of several hand models with a layer ({sorted(models)}); "
                         "one grasp model learns one hand")
    try:
        params = layer.params_from_poses([r["hand_pose_json"] for r in kept])
    except (KeyError, ValueError) as e:
        raise ValueError(f"{path}: field 'hand_pose_json': {e}") from None
    return Grasps([r["sample_id"] for r in kept], np.array([object_row[r["object_id"]] for r in kept]),
                  np.array([r["label"] for r in kept]), np.array([r["split"] for r in kept]),
                  params, left_out)


def load_instructions(instructions: Path, point_affordance: Path, objects: Objects) -> Instructions:
    import pyarrow.parquet as pq

    maps_table = pq.read_table(point_affordance / affordance_layout.MAPS_TABLE, columns=["instruction_id"])
    map_row = {i: k for k, i in enumerate(maps_table["instruction_id"].to_pylist())}
    object_row = {o: i for i, o in enumerate(objects.ids)}
    rows = []
    for r in read_instructions(instructions):
        if r["label"] not in ACTIONS:
            continue
        if r["instruction_id"] not in map_row:
            raise ValueError(f"{point_affordance / affordance_layout.MAPS_TABLE}: no map for instruction "
                             f"{r['instruction_id']!r} of {instructions}")
        rows.append({**r, "map_row": map_row[r["instruction_id"]], "object_row": object_row[r["object_id"]]})
    maps = np.load(point_affordance / affordance_layout.MAPS, mmap_mode="r")[:, objects.subset].astype(np.float32)
    sentence, tokens, mask = read_embeddings(instructions, mmap=False)
    return Instructions(rows, sentence, tokens, mask, maps)


@dataclass(frozen=True)
class Condition:
    """One (object, action) to generate grasps for, with the instruction that asks for them."""
    object_row: int
    action: int
    instruction: dict          # an Instructions row
    target_parts: np.ndarray   # part indices the instruction points at


def conditions(objects: Objects, instructions: Instructions, split: str) -> tuple[list[Condition], int]:
    """Per object of the split and action it affords, one of that action's instructions on it; the
    phrasing rotates across the split's objects (seen, held-out, hand-written) where the object has
    one of that phrasing. Returns the conditions and how many (object, action) pairs had no instruction."""
    by_pair: dict[tuple[int, int], list[dict]] = {}
    for r in instructions.rows:
        by_pair.setdefault((r["object_row"], r["label"]), []).append(r)
    out, missing = [], 0
    rows = [o for o in range(len(objects.ids)) if objects.split[o] == split]
    for k, o in enumerate(rows):
        for action in objects.affords(o):
            candidates = sorted(by_pair.get((o, action), []), key=lambda r: r["instruction_id"])
            if not candidates:
                missing += 1
                continue
            wanted = PHRASINGS[k % len(PHRASINGS)]
            chosen = next((r for r in candidates if r["phrasing"] == wanted), candidates[0])
            out.append(Condition(o, action, chosen, objects.target_parts(o, action, chosen["part"])))
    return out, missing
