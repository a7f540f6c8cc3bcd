"""The affordance taxonomy (AffordPose ids) and the 13 AffordGrasp object categories."""

AFFORDANCES: tuple[str, ...] = (
    "Null",          # 0: per-point "no affordance"; as a grasp class: contact only on such parts
    "Handle-grasp",  # 1
    "No-grasp",      # 2: a hand-pose class only (hand near the object, no contact)
    "Press",         # 3
    "Lift",          # 4
    "Wrap-grasp",    # 5
    "Twist",         # 6
    "Support",       # 7
    "Pull",          # 8
    "Lever",         # 9
)
NUM_CLASSES = len(AFFORDANCES)
AFFORDANCE_ID: dict[str, int] = {name: i for i, name in enumerate(AFFORDANCES)}

NULL, HANDLE_GRASP, NO_GRASP, PRESS, LIFT, WRAP_GRASP, TWIST, SUPPORT, PULL, LEVER = range(NUM_CLASSES)

# The eight actions a part can afford (every class but Null and No-grasp).
ACTIONS: tuple[int, ...] = (HANDLE_GRASP, PRESS, LIFT, WRAP_GRASP, TWIST, SUPPORT, PULL, LEVER)
# Force-closure grasps: they must hold the object against gravity from all 6 directions
# (DexGraspNet's test; GraspTTA's displacement).
HOLDING_ACTIONS: tuple[int, ...] = (HANDLE_GRASP, WRAP_GRASP)
# Hook grasps carry the object hanging from the fingers: gravity along the pull, one direction (a hook
# has no opposing contact, so no hook passes the 6-direction test, however well it is placed).
HOOK_ACTIONS: tuple[int, ...] = (LIFT, PULL)
# Press, Support, Lever and Twist act on an object that something else holds (a table, the other hand
# round the bottle): they are judged on contact and penetration only.

CATEGORIES: tuple[str, ...] = (
    "bag", "bottle", "dispenser", "earphone", "faucet", "handle-bottle", "jar",
    "keyboard", "knife", "laptop", "mug", "pot", "scissors",
)


def affordance_id(name: str) -> int:
    """The id of an affordance name; a clear error for an unknown one."""
    try:
        return AFFORDANCE_ID[name]
    except KeyError:
        raise ValueError(f"unknown affordance {name!r}; expected one of {', '.join(AFFORDANCES)}") from None
