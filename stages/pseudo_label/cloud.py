"""The pseudo_label samples: the ingest table as columns, and every sample's joint hand–object cloud
canonicalised, FPS-sampled and grouped (`hoi.models.grasp_classifier` defines the cloud)."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hoi.models.grasp_classifier import CHANNELS, canonicalise, sample_and_group
from schemas import ingest as layout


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
