from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class IngestParams:
    source: str = "synthetic"
    """Where samples come from: "synthetic" (the built-in world) or "<format>:<dataset root>"."""
    labelled_instances: int = 7
    """Object instances per category in the labelled pool (AffordPose's role)."""
    unlabelled_instances: int = 7
    """Object instances per category in the unlabelled pool (OakInk's and GRAB's role)."""
    grasps_per_action: int = 3
    """Accepted grasps wanted per (instance, action its parts afford)."""
    candidates_per_action: int = 16
    """Grasps optimised in one batch per (instance, action); the best that pass physics are kept."""
    optimisation_steps: int = 150
    """Adam steps of the grasp energy."""
    null_per_instance: int = 1
    """Null samples per instance: contact only on parts that afford nothing."""
    no_grasp_per_instance: int = 1
    """No-grasp samples per instance: hand near the object without contact."""
    object_points: int = 2048
    """Surface points sampled per object."""
    hand_points: int = 1024
    """Hand surface points per sample."""
    split_fractions: tuple[float, ...] = (0.6, 0.2, 0.2)
    """train / val / test shares of each pool's instances per category (test objects are unseen)."""
    unlabelled_pose_noise_mm: float = 2.0
    """Std of the extra hand translation noise in the unlabelled pool (capture noise); rotation gets
    the same in degrees / 2, joints 0.03 rad per mm."""
    max_penetration_cm3: float = 2.0
    """Accept a grasp only if its penetration volume is below this."""
    max_displacement_cm: float = 2.0
    """Accept a holding grasp only if its simulated object displacement is below this."""
    preview_samples: int = 1
    """Rendered samples per (category, class) in previews/."""

    def __post_init__(self):
        if self.labelled_instances < 1 or self.unlabelled_instances < 0:
            raise ValueError(f"labelled_instances must be ≥ 1 and unlabelled_instances ≥ 0, got "
                             f"{self.labelled_instances}, {self.unlabelled_instances}")
        if len(self.split_fractions) != 3 or abs(sum(self.split_fractions) - 1) > 1e-6:
            raise ValueError(f"split_fractions must be 3 shares summing to 1, got {self.split_fractions}")
