from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class IngestParams:
    source: str = "synthetic"
    """Where samples come from: "synthetic" (the built-in world) or datasets, "<format>:<root>[@role]"
    joined by "+" (formats affordpose, oakink, grab, ho3d; roles labelled, unlabelled): see
    stages/ingest/sources/__init__.py. MANO formats need --mano-model or $GRASPLINE_MANO_MODEL."""
    labelled_instances: int = 7
    """Object instances per category in the labelled pool (AffordPose's role)."""
    unlabelled_instances: int = 7
    """Object instances per category in the unlabelled pool (OakInk's and GRAB's role)."""
    grasps_per_action: int = 8
    """Accepted grasps wanted per (instance, action its parts afford)."""
    candidates_per_action: int = 8
    """Grasps optimised in one batch per (instance, action); the best that pass physics are kept."""
    synthesis_rounds: int = 3
    """Batches per instance: each later round retries only the (action, part) requests that are still
    short of their quota, from new start points (hard actions get more tries, easy ones stop early).
    Default profile: earphone Lift 6 and Wrap-grasp 8 with 2 rounds; 12-16 and 9-12 with 3 (three runs)."""
    rescue_rounds: int = 3
    """Further batches per instance, after synthesis_rounds, only for the (action, part) requests with
    fewer than 2 accepted grasps: the hardest pairs (a bag strap's or a pot handle's Handle-grasp pass
    1 try in 10–50, and on some instances never) then get more grasps where they can be had. Default
    profile, rescuing only requests with none: bag and pot Handle-grasp 9 and 8 with 3 or 5 rounds."""
    optimisation_steps: int = 25
    """Adam steps of the grasp energy (hoi.grasp.energy)."""
    contact_weight: float = 10.0
    """w_c of the grasp energy: pulls each finger group the action needs onto the target part."""
    penetration_weight: float = 200.0
    """w_p of the grasp energy: pushes the hand out of the object, the object out of the hand and the
    hand's links out of each other."""
    prior_weight: float = 0.02
    """w_q of the grasp energy: keeps the joints near the action's closed shape."""
    null_per_instance: int = 2
    """Null samples per instance: contact only on parts that afford nothing."""
    no_grasp_per_instance: int = 2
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
    grab_frame_stride: int = 4
    """GRAB: pose every n-th frame of a 120 fps sequence when looking for grasp frames."""
    grab_frames_per_sequence: int = 4
    """GRAB: grasp frames kept per sequence (those with the most hand–object contact)."""
    grab_min_gap_frames: int = 30
    """GRAB: frames kept from one sequence are at least this far apart (30 = 0.25 s)."""
    grab_min_contact_vertices: int = 20
    """GRAB: a frame is a grasp only if this many hand vertices are within 5 mm of the object."""
    ho3d_frame_stride: int = 10
    """HO-3D: take every n-th frame of a sequence (consecutive frames are nearly the same grasp)."""

    def __post_init__(self):
        if self.synthesis_rounds < 1 or self.rescue_rounds < 0:
            raise ValueError(f"synthesis_rounds must be ≥ 1 and rescue_rounds ≥ 0, got {self.synthesis_rounds}, "
                             f"{self.rescue_rounds}")
        if self.labelled_instances < 1 or self.unlabelled_instances < 0:
            raise ValueError(f"labelled_instances must be ≥ 1 and unlabelled_instances ≥ 0, got "
                             f"{self.labelled_instances}, {self.unlabelled_instances}")
        for name in ("grab_frame_stride", "grab_frames_per_sequence", "grab_min_gap_frames", "ho3d_frame_stride"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be ≥ 1, got {getattr(self, name)}")
        if len(self.split_fractions) != 3 or abs(sum(self.split_fractions) - 1) > 1e-6:
            raise ValueError(f"split_fractions must be 3 shares summing to 1, got {self.split_fractions}")
