"""The classifier's input: the joint hand–object cloud, canonicalised, FPS-sampled and grouped.

Canonical frame: origin at the centre of the object's bounding box, the axes of the object's own
frame (ingest writes every sample in it), and lengths divided by the object's radius (the largest
distance of an object point from that origin), so every object fits the unit sphere and the hand
keeps its pose relative to it. Each point carries more channels: a flag (1 hand, 0 object); its
contact, exp(−d / CONTACT_SCALE_M) with d the metric distance to the nearest point of the other cloud,
so the network sees which part of the object the hand touches and which of the hand touches it; and
its position in the hand's own frame (axes: the hand model's root orientation; origin: the hand
points' centroid; lengths / HAND_SCALE_M). The hand frame shows the hand's shape, and the object
around it, apart from where the hand is: in the object frame alone the two are confounded, and the
classifier learnt a category's grasps from their placement on its few training instances.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from schemas import ingest as layout

HAND, OBJECT = 1.0, 0.0
CONTACT_SCALE_M = 0.01   # 1 cm: touching points ~1, a finger's width away ~0.2
HAND_SCALE_M = 0.1       # hand-frame lengths in units of 10 cm (a hand spans about 2)
CHANNELS = 8             # x, y, z, hand flag, contact, x, y, z in the hand frame


@dataclass
class Samples:
    """The ingest samples table as columns, plus the grouped clouds (filled by `group_all`)."""

    ids: list[str]
    category: list[str]
    pool: np.ndarray       # (n,) str
    split: np.ndarray      # (n,) str
    label: np.ndarray      # (n,) int64, UNLABELLED in the unlabelled pool
    neighbourhoods: np.ndarray | None = None  # (n, G, k, CHANNELS) float32: xyz − centre, flag, contact, hand frame
    centres: np.ndarray | None = None         # (n, G, 3) float32
    clouds: np.ndarray | None = None          # (n, N, CHANNELS) float32: the sampled joint clouds (for the sheet)

    def __len__(self):
        return len(self.ids)

    def where(self, pool: str, split: str | None = None) -> np.ndarray:
        mask = self.pool == pool
        if split is not None:
            mask &= self.split == split
        return np.flatnonzero(mask)


def read_samples(ingest: Path) -> tuple[Samples, list[dict]]:
    """The samples table and its rows (as dicts), ingest's row order."""
    import pyarrow.parquet as pq

    path = ingest / layout.SAMPLES_TABLE
    rows = pq.read_table(path).to_pylist()
    if not rows:
        raise ValueError(f"{path}: no samples")
    for i, r in enumerate(rows):
        if r["pool"] not in layout.POOLS:
            raise ValueError(f"{path}: row {i} ({r['sample_id']}): field 'pool' is {r['pool']!r}, "
                             f"expected one of {layout.POOLS}")
    samples = Samples(
        ids=[r["sample_id"] for r in rows], category=[r["category"] for r in rows],
        pool=np.array([r["pool"] for r in rows]), split=np.array([r["split"] for r in rows]),
        label=np.array([r["label"] for r in rows], dtype=np.int64))
    return samples, rows


def joint_clouds(ingest: Path, rows: list[dict]):
    """Yield (object points (P, 3), hand points (H, 3), hand root rotation (3, 3)) per sample row, in the
    object frame."""
    import pyarrow.parquet as pq

    from hoi.hands import hand_model

    objects = pq.read_table(ingest / layout.OBJECTS_TABLE, columns=["object_id", "row"]).to_pylist()
    object_row = {o["object_id"]: o["row"] for o in objects}
    object_points = np.load(ingest / layout.OBJECT_POINTS, mmap_mode="r")
    shards: dict[int, np.ndarray] = {}
    for i, r in enumerate(rows):
        if r["object_id"] not in object_row:
            raise ValueError(f"{ingest / layout.SAMPLES_TABLE}: row {i} ({r['sample_id']}): field 'object_id' "
                             f"{r['object_id']!r} is not in {layout.OBJECTS_TABLE}")
        if r["shard"] not in shards:
            shards = {r["shard"]: np.load(ingest / layout.HAND_POINTS.format(shard=r["shard"]), mmap_mode="r")}
        try:
            rotation = hand_model(r["hand_model"]).root_rotation(r["hand_pose_json"])
        except ValueError as e:
            raise ValueError(f"{ingest / layout.SAMPLES_TABLE}: row {i} ({r['sample_id']}): field 'hand_pose_json': "
                             f"{e}") from None
        yield (np.asarray(object_points[object_row[r["object_id"]]]), np.asarray(shards[r["shard"]][r["row"]]),
               rotation)


def canonicalise(object_points: np.ndarray, hand_points: np.ndarray, hand_rotation: np.ndarray) -> np.ndarray:
    """(P + H, CHANNELS) float32: both clouds in the canonical frame, with the hand flag, contact and the
    position in the hand frame (hand_rotation (3, 3): the hand's axes in the object frame)."""
    from scipy.spatial import cKDTree

    centre = (object_points.min(0) + object_points.max(0)) / 2
    radius = max(float(np.linalg.norm(object_points - centre, axis=1).max()), 1e-6)
    points = np.concatenate([object_points, hand_points])
    flag = np.concatenate([np.full(len(object_points), OBJECT), np.full(len(hand_points), HAND)])
    gap = np.concatenate([cKDTree(hand_points).query(object_points)[0], cKDTree(object_points).query(hand_points)[0]])
    contact = np.exp(-gap / CONTACT_SCALE_M)
    in_hand = (points - hand_points.mean(0)) @ hand_rotation / HAND_SCALE_M
    channels = [(points - centre) / radius, flag[:, None], contact[:, None], in_hand]
    return np.concatenate(channels, axis=1).astype(np.float32)


def fps(points: np.ndarray, n: int) -> np.ndarray:
    """Indices of n farthest points of (M, 3) points, starting from point 0 (deterministic)."""
    import fpsample

    if n >= len(points):
        return np.arange(len(points))
    height = 3 if len(points) <= 4096 else 7
    return np.sort(fpsample.bucket_fps_kdline_sampling(np.ascontiguousarray(points, dtype=np.float32), n, h=height,
                                                       start_idx=0)).astype(np.int64)


def sample_and_group(cloud: np.ndarray, num_points: int, groups: int, group_size: int):
    """FPS the (M, C) cloud to N points, then Point-BERT's grouping: G FPS centres, k nearest each.

    Returns the sampled cloud (N, C), neighbourhoods (G, k, C) with xyz relative to their centre, and
    centres (G, 3). A cloud with fewer than N points is padded by repeating points.
    """
    idx = fps(cloud[:, :3], num_points)
    if len(idx) < num_points:
        idx = np.resize(idx, num_points)
    sampled = cloud[idx]                                              # (N, C)
    centre_idx = fps(sampled[:, :3], groups)
    centres = sampled[centre_idx, :3]                                 # (G, 3)
    d2 = ((centres[:, None, :] - sampled[None, :, :3]) ** 2).sum(-1)  # (G, N)
    knn = np.argpartition(d2, group_size - 1, axis=1)[:, :group_size]  # (G, k), unordered
    knn = np.take_along_axis(knn, np.argsort(np.take_along_axis(d2, knn, 1), axis=1, kind="stable"), 1)
    neighbourhoods = sampled[knn].copy()                              # (G, k, C)
    neighbourhoods[..., :3] -= centres[:, None, :]
    return sampled, neighbourhoods, centres


def group_all(samples: Samples, ingest: Path, rows: list[dict], params, log) -> None:
    """Canonicalise, sample and group every sample's joint cloud (fills the arrays of `samples`)."""
    n, G, k = len(rows), params.groups, params.group_size
    samples.neighbourhoods = np.zeros((n, G, k, CHANNELS), np.float32)
    samples.centres = np.zeros((n, G, 3), np.float32)
    samples.clouds = np.zeros((n, params.num_points, CHANNELS), np.float32)
    progress = log.progress(n, "clouds")
    for i, (obj, hand, rotation) in enumerate(joint_clouds(ingest, rows)):
        cloud = canonicalise(obj, hand, rotation)
        samples.clouds[i], samples.neighbourhoods[i], samples.centres[i] = sample_and_group(
            cloud, params.num_points, G, k)
        progress.advance()
