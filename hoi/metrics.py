"""Grasp quality metrics as GraspTTA / FastGrasp define them (REFERENCE.md, "Metric definitions")."""
from __future__ import annotations

import numpy as np

PENETRATION_PITCH_M = 0.005
CONTACT_THRESHOLD_M = 0.005
DIVERSITY_CLUSTERS = 20


def voxel_centres(bounds: np.ndarray, pitch: float = PENETRATION_PITCH_M) -> np.ndarray:
    """(M, 3) centres of a regular grid covering `bounds` ((2, 3) min/max corners)."""
    axes = [np.arange(lo + pitch / 2, hi, pitch) for lo, hi in zip(bounds[0], bounds[1])]
    return np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)


def penetration_volume_cm3(object_voxels: np.ndarray, inside_hand: np.ndarray,
                           pitch: float = PENETRATION_PITCH_M) -> float:
    """Object voxel centres (inside the object) that also lie inside the hand, × pitch³, in cm³.

    object_voxels: (M, 3) centres of the object's voxelisation; inside_hand: (M,) bool for them."""
    assert inside_hand.shape == object_voxels.shape[:1]
    return float(inside_hand.sum()) * pitch ** 3 * 1e6


def in_contact(hand_to_object_sdf: np.ndarray, threshold: float = CONTACT_THRESHOLD_M) -> bool:
    """Any hand point inside the object or within `threshold` of its surface (signed distances, m)."""
    return bool(np.any(hand_to_object_sdf <= threshold))


def diversity(keypoints: np.ndarray, seed: int = 0, k: int = DIVERSITY_CLUSTERS) -> tuple[float, float]:
    """(entropy, cluster size) of k-means on whitened, flattened 21-keypoint sets.

    keypoints: (N, 21, 3). entropy is the natural-log entropy of the cluster counts; cluster size the
    mean distance (in whitened units) of each grasp to its assigned centroid."""
    from scipy.cluster.vq import kmeans2, whiten

    x = whiten(keypoints.reshape(len(keypoints), -1).astype(np.float64))
    k = min(k, len(x))
    if k < 2:
        return 0.0, 0.0
    centroids, assignment = kmeans2(x, k, minit="++", seed=np.random.default_rng(seed))
    counts = np.bincount(assignment, minlength=k).astype(np.float64)
    p = counts[counts > 0] / counts.sum()
    entropy = float(-(p * np.log(p)).sum())
    size = float(np.linalg.norm(x - centroids[assignment], axis=1).mean())
    return entropy, size
