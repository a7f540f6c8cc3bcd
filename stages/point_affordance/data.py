"""Inputs of the network: objects as patch geometry, (object, instruction) pairs with their ground truth."""
from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np

from hoi.models.point_affordance import normalise, patches, turned
from schemas import ingest as ingest_layout
from schemas.taxonomy import ACTIONS


@dataclass
class Objects:
    """Every ingest object, normalised to its bounding box and cut into patches (arrays row = object row)."""
    ids: list[str]
    category: list[str]
    split: list[str]
    xyz: np.ndarray        # (O, P, 3) float32, bbox centre at 0, largest half-extent 1
    normals: np.ndarray    # (O, P, 3) float32
    centres: np.ndarray    # (O, M) int64 FPS point indices
    groups: np.ndarray     # (O, M, K) int64 nearest points of each centre
    nearest: np.ndarray    # (O, P, 3) int64 the 3 nearest centres of each point (index into M)
    weights: np.ndarray    # (O, P, 3) float32 inverse-distance weights, rows sum to 1
    affords: np.ndarray    # (O, P, 10) bool: the point's part affords class c
    part_index: np.ndarray | None = None      # (O, P) int: the point's part, into part_names[o]
    part_names: list[list[str]] | None = None  # per object, its part names in part-index order

    def row(self, object_id: str) -> int:
        return self._rows[object_id]

    def __post_init__(self):
        self._rows = {o: i for i, o in enumerate(self.ids)}


def load_objects(path, groups: int, group_size: int, log) -> Objects:
    import pyarrow.parquet as pq

    table = pq.read_table(path / ingest_layout.OBJECTS_TABLE).to_pylist()
    points = np.load(path / ingest_layout.OBJECT_POINTS).astype(np.float32)
    normals = np.load(path / ingest_layout.OBJECT_NORMALS).astype(np.float32)
    part_index = np.load(path / ingest_layout.OBJECT_PART_INDEX)
    if not (len(table) == len(points) == len(normals) == len(part_index)):
        raise ValueError(f"{path}: objects.parquet has {len(table)} rows but points/normals/part_index have "
                         f"{len(points)}/{len(normals)}/{len(part_index)}")
    affords = np.zeros((*part_index.shape, 10), bool)
    for o in table:
        parts = json.loads(o["part_affordances_json"])
        r = o["row"]
        if part_index[r].max(initial=0) >= len(parts):
            raise ValueError(f"{path / ingest_layout.OBJECT_PART_INDEX}: object {o['object_id']}: part index "
                             f"{int(part_index[r].max())} but the object has {len(parts)} parts")
        table_of_part = np.zeros((len(parts), 10), bool)
        for j, a in enumerate(parts):
            table_of_part[j, list(a)] = True
            table_of_part[j, 0] = not a    # Null: the part affords nothing
        affords[r] = table_of_part[part_index[r]]
    order = np.argsort([o["row"] for o in table])
    table = [table[i] for i in order]
    xyz = normalise(points)
    M, K = min(groups, points.shape[1]), min(group_size, points.shape[1])
    centres, grouped, nearest, weights = [], [], [], []
    progress = log.progress(len(table), "objects")
    for cloud in xyz:
        c, g, n, w = patches(cloud, M, K)
        centres.append(c), grouped.append(g), nearest.append(n), weights.append(w)
        progress.advance()
    return Objects([o["object_id"] for o in table], [o["category"] for o in table], [o["split"] for o in table],
                   xyz, normals, np.stack(centres), np.stack(grouped), np.stack(nearest), np.stack(weights), affords,
                   part_index, [json.loads(o["part_names_json"]) for o in table])


def rotated(objects: Objects, rows: list[dict], rotations) -> tuple[Objects, list[dict]]:
    """One object per row: the row's object turned by its rotation (n, 3, 3), rows pointing at them.
    Patches carry over: a rotation and the re-normalisation's uniform scale keep every distance order."""
    import torch

    o = np.array([r["object_row"] for r in rows])
    xyz, normals = turned(torch.from_numpy(objects.xyz[o]), torch.from_numpy(objects.normals[o]), rotations)
    each = Objects([objects.ids[i] for i in o], [objects.category[i] for i in o], [objects.split[i] for i in o],
                   xyz.numpy(), normals.numpy(), objects.centres[o], objects.groups[o], objects.nearest[o],
                   objects.weights[o], objects.affords[o])
    return each, [{**r, "object_row": i} for i, r in enumerate(rows)]


def action_rows(instructions: list[dict], objects: Objects, where: str) -> list[dict]:
    """Instruction rows of the 8 actions, each with its object's row; an unknown object is an error."""
    rows = []
    for r in instructions:
        if r["label"] not in ACTIONS:
            continue
        if r["object_id"] not in objects._rows:
            raise ValueError(f"{where}: instruction {r['instruction_id']}: field 'object_id' = {r['object_id']!r} "
                             f"is not an ingest object")
        rows.append({**r, "object_row": objects.row(r["object_id"])})
    return rows


def ground_truth(objects: Objects, rows: list[dict]) -> np.ndarray:
    """(n, P) float32: 1 on the points of the part the instruction points at: the part it names when
    that part affords the instructed action (a pot is lifted by its handle or by its lid's knob, and
    the instruction says which), else every part of the object that affords the action."""
    out = np.zeros((len(rows), objects.xyz.shape[1]), np.float32)
    for i, r in enumerate(rows):
        o = r["object_row"]
        affords = objects.affords[o, :, r["label"]]
        named = np.zeros_like(affords)
        if objects.part_names is not None:
            ids = [j for j, n in enumerate(objects.part_names[o]) if n == r.get("part")]
            named = np.isin(objects.part_index[o], ids) & affords
        out[i] = named if named.any() else affords
    return out


def batch(objects: Objects, embeddings, rows: list[dict], xyz=None, repeats: int = 1):
    """The network's inputs for `rows` as torch tensors (xyz may be given: augmented coordinates).
    With repeats = k, rows come in runs of k on one object, whose geometry is passed once."""
    import torch

    sentence, tokens, mask = embeddings
    o = np.array([r["object_row"] for r in rows[::repeats]])
    t = np.array([r["text_row"] for r in rows])

    def as_t(a, dtype=None):
        tensor = torch.from_numpy(np.ascontiguousarray(a))
        return tensor.to(dtype) if dtype else tensor

    return dict(xyz=as_t(objects.xyz[o] if xyz is None else xyz), normals=as_t(objects.normals[o]),
                centres=as_t(objects.centres[o]), groups=as_t(objects.groups[o]), nearest=as_t(objects.nearest[o]),
                weights=as_t(objects.weights[o]), tokens=as_t(np.asarray(tokens[t]), torch.float32),
                token_mask=as_t(np.asarray(mask[t])), sentence=as_t(np.asarray(sentence[t]), torch.float32))
