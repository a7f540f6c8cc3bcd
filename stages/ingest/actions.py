"""The hand shape each action needs: which finger groups touch the part, where the hand is placed,
how it opens and closes (ACTION_SHAPES)."""
from __future__ import annotations

from dataclasses import dataclass, field

import torch

from schemas.taxonomy import HANDLE_GRASP, LEVER, LIFT, NULL, PRESS, PULL, SUPPORT, TWIST, WRAP_GRASP

SPREAD_THUMB = {"THJ4": 0.6, "THJ3": 0.9, "THJ1": 0.3}          # thumb swung in front of the palm
OPPOSED_THUMB = {"THJ4": 1.0, "THJ3": 1.2, "THJ1": -0.5, "THJ0": -1.2}
RESTING_THUMB = {"THJ3": 0.3}
ABDUCTED_THUMB = {"THJ4": 1.0, "THJ3": 0.0}                     # out to the side, in the palm's plane


def fingers(mcp: float, pip: float, which=("FF", "MF", "RF", "LF")) -> dict[str, float]:
    """MCP (J2) and PIP (J1) flexion in radians for the named fingers; J0 follows J1 (tendon)."""
    return {f"{finger}J{joint}": angle for finger in which for joint, angle in ((2, mcp), (1, pip))}


@dataclass(frozen=True)
class ActionShape:
    groups: tuple[str, ...]         # pad groups (hoi.grasp.scene.FINGER_LINKS) that must touch the target part
    anchor: str                     # the pad group placed at the target point
    standoff_m: float               # anchor distance from the surface when placed
    open: dict = field(default_factory=dict)     # joint angles by name (others 0)
    closed: dict = field(default_factory=dict)   # where closing fingers head
    closing: tuple[str, ...] = ()   # fingers that close until contact
    wrap_axis: bool = False         # fingers curl around the part's long axis
    normal_z: tuple[float, float] = (-1.0, 1.0)  # allowed z of the start point's surface normal

    @property
    def needs_thumb(self) -> bool:
        return bool(set(self.groups) & {"thumb", "thumb_tip"})


# Power wrap (Handle-grasp, Wrap-grasp), fingertip precision (Twist), extended index (Press), flat
# palm (Support), hook (Pull, Lift), lateral push (Lever). Null grasps touch parts that afford
# nothing with the fingertips.
_POWER = dict(groups=("palm", "thumb", "index", "middle", "ring"), anchor="palm", standoff_m=0.003,
              open={**fingers(0.2, 0.2), **ABDUCTED_THUMB}, closed={**fingers(1.5, 1.5), **OPPOSED_THUMB},
              closing=("FF", "MF", "RF", "LF"), wrap_axis=True)
_HOOK = dict(groups=("index", "middle", "ring"), anchor="finger_pads", standoff_m=0.003,
             open={**fingers(0.2, 0.3), **RESTING_THUMB}, closed={**fingers(0.4, 1.55), **RESTING_THUMB},
             closing=("FF", "MF", "RF", "LF"), wrap_axis=True)
_PINCH = dict(groups=("thumb_tip", "index_tip", "middle_tip"), anchor="index_tip", standoff_m=0.0,
              open={**fingers(0.5, 0.5, ("FF", "MF")), **fingers(1.5, 1.5, ("RF", "LF")), **SPREAD_THUMB},
              closed={**fingers(1.2, 1.2, ("FF", "MF")), **fingers(1.5, 1.5, ("RF", "LF")), **OPPOSED_THUMB},
              closing=("FF", "MF"))
ACTION_SHAPES = {
    HANDLE_GRASP: ActionShape(**_POWER),
    WRAP_GRASP: ActionShape(**_POWER),
    TWIST: ActionShape(**_PINCH),
    PRESS: ActionShape(("index_tip",), "index_tip", 0.002,
                       open={**fingers(1.5, 1.5, ("MF", "RF", "LF")), **RESTING_THUMB},
                       closed={**fingers(1.5, 1.5, ("MF", "RF", "LF")), **RESTING_THUMB}),
    SUPPORT: ActionShape(("palm",), "palm", 0.002, open=dict(RESTING_THUMB), closed=dict(RESTING_THUMB)),
    # The same hook, told apart by its direction: Lift hangs the object below the hand (the fingers
    # come from above, the start normal points up), Pull draws it sideways (a horizontal normal).
    PULL: ActionShape(**_HOOK, normal_z=(-0.5, 0.5)),
    LIFT: ActionShape(**_HOOK, normal_z=(0.5, 1.0)),
    LEVER: ActionShape(("finger_pads",), "finger_pads", 0.002, open={**fingers(0.1, 0.1), **RESTING_THUMB},
                       closed={**fingers(0.1, 0.1), **RESTING_THUMB}),
    NULL: ActionShape(**{**_PINCH, "groups": ("thumb_tip", "index_tip")}),
}


def joints(hand, by_name: dict[str, float]) -> torch.Tensor:
    """(24,) coupled joint vector from {joint name: angle}, others 0, clamped to the limits."""
    q = torch.zeros(len(hand.joint_names))
    for name, value in by_name.items():
        q[hand.joint_names.index(name)] = value
    return hand.couple(q[None])[0]
