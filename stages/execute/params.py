"""The execute stage's settings. Every physical constant of the scene is here, with why."""
from __future__ import annotations

from dataclasses import dataclass

# PyBullet's default step; the ShadowHand URDF is stable at it (hoi/shadowhand/urdf.py on armature).
TIME_STEP_S = 1 / 240
GRAVITY = 9.8

# Masses of the synthetic categories, kg: plausible empty household objects of the sizes ingest builds
# (hoi/objects/categories.py), kept light enough for the ShadowHand's actuators (≤ 0.9 N m per finger
# joint, so ≈ 9 N at a 10 cm lever). A dataset object of another category gets DEFAULT_MASS_KG.
CATEGORY_MASS_KG = {
    "bag": 0.30, "bottle": 0.25, "dispenser": 0.30, "earphone": 0.25, "faucet": 0.40, "handle-bottle": 0.35,
    "jar": 0.30, "keyboard": 0.60, "knife": 0.10, "laptop": 1.40, "mug": 0.30, "pot": 0.60, "scissors": 0.10,
}
DEFAULT_MASS_KG = 0.30
# Coulomb friction of hand–object contacts. PyBullet combines two bodies' coefficients by product; the
# hand's links get 1, so this is the pair's coefficient. Silicone-padded fingertips on plastic, glass,
# fabric measure 0.6–1.5; the rigid capsules touch at a point where a pad spreads, which a little more
# friction stands in for. DexGraspNet and GraspTTA test with 3 (hoi/physics.py).
CATEGORY_FRICTION = {"bag": 1.5, "knife": 1.2, "scissors": 1.2, "keyboard": 1.0, "laptop": 1.0}
DEFAULT_FRICTION = 1.3
TABLE_FRICTION = 0.6          # wood or laminate under plastic
TABLE_HALF_EXTENT_M = (0.6, 0.6, 0.05)
# Spinning and rolling friction keep a round object from rolling away on the table forever.
ROLLING_FRICTION = 1e-4
SPINNING_FRICTION = 1e-3

# The wrist is pulled by a fixed constraint towards its scripted pose: the limit is what it can push
# with — enough to carry the hand (~4.3 kg with the forearm) and a lifted object up at 20 cm/s, not so
# much that a hand pressed into the table or the object could crush through it.
WRIST_MAX_FORCE_N = 250.0
# Pre-grasp: the target palm backed off along the palm's outward normal (+y of the palm frame: the
# fingers curl towards −y), and raised if that would put the hand under the table.
BACK_OFF_M = 0.08
# A target grasp is feasible on a table in a placement that keeps its hand (forearm aside) at most this
# deep in the table: UniDexGrasp keeps proposals with table penetration < 1 cm.
TABLE_PENETRATION_M = 0.01
TABLE_CLEARANCE_M = 0.003     # the pre-grasp hand is raised to clear the table by this much
HAND_POINTS = 512             # hand surface points of the table-clearance test
STABLE_POSES = 4              # trimesh's most probable stable poses tried for each grasp...
STABLE_POSE_MIN_TIP_DEG = 10.0  # ... that topple only when tilted this far: a keyboard on its long edge
# (6–8°) is a stable pose by trimesh's measure and falls at the first touch; a bottle upright tips at ~16°


@dataclass(frozen=True)
class ExecuteParams:
    episodes_per_condition: int = 2
    """Generated grasps per (test object, action), drawn at random (not the best judged), and as many of
    the test split's own grasps on the same (object, action) as the reference row."""
    settle_s: float = 0.3
    """The object rests on the table alone before the hand appears."""
    approach_s: float = 0.6
    """Pre-grasp → target palm pose, fingers open."""
    close_s: float = 0.6
    """Open → the target joints past contact (`squeeze`), palm held."""
    approach_collisions: bool = False
    """The hand collides with the object on its way in. False (default): it passes through, as along a
    planned collision-free path, and collides from the close on. Coming straight in along the palm's
    normal, the fingers of an enclosing grasp hit the object's near side: on val data grasps, Wrap-grasp
    succeeded 0 of 12 with collisions on the way in, 9 of 12 without."""
    preshape: float = 0.9
    """The open hand of the pre-grasp and approach: this share of the target's finger joints (0: flat).
    Closing from far open sweeps the fingertips over the free object and shoves it out of the grasp
    (val, holding classes, collision-free approach: 0.5 → Wrap-grasp 5 of 12, 0.8 → 8, 0.9 → 9)."""
    squeeze: float = 0.2
    """Close past the target: finger joints (1 + squeeze) q_target (DexGraspNet pushes its contacts 1 mm in;
    scaling each joint from the flat hand squeezes flexion and leaves a joint the grasp hardly moves)."""
    press_m: float = 0.01
    """Contact classes that touch with a placed palm or finger (Press, Support, Lever): during the close the
    palm also advances this far past the target along its inward normal, as `squeeze` presses a closing
    finger past its contact. The judge counts a hand within 5 mm of the surface as touching; PyBullet
    only one that touches (val, 120 data grasps of the contact classes, 0 → 5 → 10 mm: Press 28 → 35 → 37
    of 40, Support 34 → 38 → 38 of 40, Lever 14 → 13 → 14 of 15; Twist, whose fingertips close onto
    the part, 19 → 17 → 16 of 25, so Twist is not pressed)."""
    lift_m: float = 0.20
    """Holding and hooking classes: the wrist rises this far (UniDexGrasp's goal: 0.2 m)."""
    lift_s: float = 1.0
    hold_s: float = 2.0
    """After the lift (or, for contact classes, after closing), the hand holds still this long."""
    lift_success_m: float = 0.15
    """Holding and hooking classes succeed when the object ends this far above its rest pose, touching the hand."""
    contact_success_s: float = 0.5
    """Contact classes succeed when the hand keeps contact with the instructed part this long..."""
    contact_max_move_m: float = 0.02
    """... while the object moves less than this from its rest pose."""
    record_hz: float = 30.0
    """Frames per second written to the rollouts (MCAP) and checked for contacts."""
    policy_timesteps: int = 10000
    """PPO's budget of env steps (ticks) for the learned residual policy (0: the script alone); 10000 is what
    the 10-minute budget of the stage leaves it (~40 iterations of 2 episodes)."""
    policy_envs: int = 2
    """PPO's environments, each a SubprocVecEnv worker with its own PyBullet."""
    policy_val_episodes: int = 30
    """Val grasps (ingest's val split) the script and the policy both run, to compare them."""
    shard_objects: int = 1
    """Test objects per shard (one MCAP file each)."""

    def __post_init__(self):
        if self.episodes_per_condition < 1:
            raise ValueError(f"episodes_per_condition must be ≥ 1, got {self.episodes_per_condition}")
        for name in ("approach_s", "close_s", "lift_s", "hold_s", "record_hz", "lift_m"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.settle_s < 0 or self.squeeze < 0 or self.press_m < 0:
            raise ValueError(f"settle_s, squeeze and press_m must be ≥ 0, got {self.settle_s}, {self.squeeze}, "
                             f"{self.press_m}")
        if self.contact_success_s > self.hold_s:
            raise ValueError(f"contact_success_s ({self.contact_success_s}) cannot exceed hold_s ({self.hold_s})")
