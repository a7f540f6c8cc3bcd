"""What a grasp of each action must touch: the finger groups (hoi.grasp.scene.FINGER_LINKS) the judge
requires on the target part. Ingest builds its grasps with these groups (stages/ingest/actions.py's
ACTION_SHAPES, checked equal by a test); a generated grasp is judged against the same."""
from __future__ import annotations

import numpy as np
import torch

from hoi.grasp.scene import FINGER_LINKS
from schemas.taxonomy import HANDLE_GRASP, LEVER, LIFT, NO_GRASP, NULL, PRESS, PULL, SUPPORT, TWIST, WRAP_GRASP

_POWER = ("palm", "thumb", "index", "middle", "ring")
_HOOK = ("index", "middle", "ring")
REQUIRED_GROUPS: dict[int, tuple[str, ...]] = {
    HANDLE_GRASP: _POWER, WRAP_GRASP: _POWER, TWIST: ("thumb_tip", "index_tip", "middle_tip"),
    PRESS: ("index_tip",), SUPPORT: ("palm",), PULL: _HOOK, LIFT: _HOOK, LEVER: ("finger_pads",),
    NULL: ("thumb_tip", "index_tip"),
    NO_GRASP: (),   # touches nothing: judged on contact alone (no_grasp_verdict)
}


def no_grasp_verdict(contact: bool) -> tuple[bool, str]:
    """(accepted, reason) of a No-grasp hand: it must not touch the object."""
    return (not contact, "" if not contact else "a No-grasp hand touches the object")


def group_mask(actions) -> torch.Tensor:
    """(B,) actions → (B, G) bool: the groups, in FINGER_LINKS order, each action's grasp must touch the part with."""
    names = tuple(FINGER_LINKS)
    mask = np.array([[g in REQUIRED_GROUPS[int(a)] for g in names] for a in actions], dtype=bool)
    return torch.from_numpy(mask.reshape(-1, len(names)))
