"""The template bank: per class, phrasings with part-, object- and purpose-aware slots.

Slots: {obj} the object's everyday name, {part} the part's, {purpose} "" or " to <why>" (category-
aware where the table has one, e.g. a mug is supported "to prevent spills"). The phrasings follow the
paper's examples ("Grip the handle of the mug.", "Twist the bottle to open it.", "Support the mug to
prevent spills.").
"""
from __future__ import annotations

import re

from schemas.taxonomy import HANDLE_GRASP, LEVER, LIFT, NO_GRASP, NULL, PRESS, PULL, SUPPORT, TWIST, WRAP_GRASP

OBJECT_NAMES: dict[str, str] = {
    "bag": "bag", "bottle": "bottle", "dispenser": "soap dispenser", "earphone": "headset", "faucet": "faucet",
    "handle-bottle": "jug", "jar": "jar", "keyboard": "keyboard", "knife": "knife", "laptop": "laptop",
    "mug": "mug", "pot": "pot", "scissors": "scissors",
}
# Words that count as naming the object in an LLM reply (the everyday name is always one).
OBJECT_ALIASES: dict[str, tuple[str, ...]] = {
    "bag": ("bag", "handbag", "tote"), "bottle": ("bottle",), "dispenser": ("dispenser", "pump bottle"),
    "earphone": ("headset", "headphone", "headphones", "earphone", "earphones"), "faucet": ("faucet", "tap", "mixer"),
    "handle-bottle": ("jug", "bottle", "container"), "jar": ("jar",), "keyboard": ("keyboard",),
    "knife": ("knife",), "laptop": ("laptop", "notebook", "computer"), "mug": ("mug", "cup"),
    "pot": ("pot", "saucepan", "pan"), "scissors": ("scissors", "shears"),
}
PART_NAMES: dict[str, str] = {"pump-head": "pump head", "ear-cup": "ear cup", "lid-knob": "lid knob",
                              "finger-loop": "finger loops", "slab": "frame"}

TEMPLATES: dict[int, tuple[str, ...]] = {
    HANDLE_GRASP: (
        "Grip the {part} of the {obj}{purpose}.",
        "Hold the {obj} by its {part}{purpose}.",
        "Grab the {obj}'s {part} firmly.",
        "Take hold of the {part} of the {obj}{purpose}.",
        "Close your fingers around the {part} of the {obj}.",
        "Pick up the {obj} using its {part}.",
        "Grasp the {obj} by the {part}{purpose}.",
        "Hook your fingers through the {part} and hold the {obj}.",
        "Clutch the {part} of the {obj}{purpose}.",
        "Seize the {obj} by the {part}.",
    ),
    PRESS: (
        "Press the {part} of the {obj}{purpose}.",
        "Push down on the {obj}'s {part}{purpose}.",
        "Press down on the {part} of the {obj} with your fingertips.",
        "Use your finger to press the {obj}'s {part}.",
        "Push the {part} of the {obj} down{purpose}.",
        "Tap the {part} of the {obj}{purpose}.",
        "Apply pressure to the {part} of the {obj}.",
        "Press on the {obj}'s {part} with one finger.",
        "Give the {part} of the {obj} a firm press{purpose}.",
        "Depress the {obj}'s {part}{purpose}.",
    ),
    LIFT: (
        "Lift the {obj} by its {part}{purpose}.",
        "Raise the {obj} using the {part}.",
        "Pick the {obj} up by the {part}{purpose}.",
        "Lift the {part} of the {obj}{purpose}.",
        "Hold the {part} and lift the {obj} off the table.",
        "Raise the {part} of the {obj}{purpose}.",
        "Use the {part} to lift the {obj} up.",
        "Lift up the {obj}'s {part}.",
        "Take the {obj} by the {part} and raise it.",
        "Hoist the {obj} by its {part}{purpose}.",
    ),
    WRAP_GRASP: (
        "Wrap your hand around the {part} of the {obj}{purpose}.",
        "Wrap your fingers around the {obj}{purpose}.",
        "Grasp the {obj} around its {part}{purpose}.",
        "Hold the {obj} with your whole hand around the {part}.",
        "Enclose the {part} of the {obj} in your palm.",
        "Wrap-grasp the {obj}{purpose}.",
        "Cup the {obj}'s {part} in your hand and hold it.",
        "Hold the {obj} firmly around the {part}{purpose}.",
        "Clasp the {part} of the {obj} with your palm and fingers.",
        "Encircle the {obj}'s {part} with your fingers.",
    ),
    TWIST: (
        "Twist the {part} of the {obj}{purpose}.",
        "Turn the {obj}'s {part}{purpose}.",
        "Twist the {part} to open the {obj}.",
        "Rotate the {part} of the {obj} with your fingers.",
        "Unscrew the {part} of the {obj}.",
        "Screw the {part} of the {obj} tight.",
        "Grip the {obj}'s {part} and turn it{purpose}.",
        "Give the {part} of the {obj} a twist{purpose}.",
        "Turn the {part} on the {obj} counter-clockwise.",
        "Twist off the {obj}'s {part}.",
    ),
    SUPPORT: (
        "Support the {obj} from below{purpose}.",
        "Support the {obj} by its {part}{purpose}.",
        "Hold the {obj} up from underneath at the {part}.",
        "Rest the {obj}'s {part} on your palm{purpose}.",
        "Place your palm under the {part} of the {obj}.",
        "Carry the {obj} on your open hand under the {part}.",
        "Brace the {part} of the {obj} from below{purpose}.",
        "Balance the {obj} on your palm, holding the {part}.",
        "Steady the {obj} by supporting its {part}.",
        "Keep the {obj} level with your hand under its {part}.",
    ),
    PULL: (
        "Pull the {part} of the {obj}{purpose}.",
        "Pull the {obj} towards you by the {part}.",
        "Tug on the {obj}'s {part}.",
        "Draw the {part} of the {obj} towards you{purpose}.",
        "Hook your fingers on the {part} and pull the {obj}.",
        "Pull up on the {part} of the {obj}{purpose}.",
        "Give the {obj}'s {part} a pull.",
        "Yank the {part} of the {obj} gently.",
        "Pull the {obj} by its {part}{purpose}.",
        "Drag the {obj} by the {part}.",
    ),
    LEVER: (
        "Lever the {part} of the {obj}{purpose}.",
        "Flip the {obj}'s {part} up{purpose}.",
        "Pivot the {part} of the {obj}{purpose}.",
        "Tilt the {obj}'s {part}{purpose}.",
        "Use the {part} of the {obj} as a lever.",
        "Move the {obj}'s {part} up and down{purpose}.",
        "Work the {part} of the {obj}{purpose}.",
        "Operate the {obj} with its {part}.",
        "Rock the {part} of the {obj} back and forth.",
        "Swing the {part} of the {obj} on its pivot{purpose}.",
    ),
    NULL: (
        "Touch the {part} of the {obj}.",
        "Rest your fingers on the {obj}'s {part}.",
        "Lay your hand on the {part} of the {obj} without gripping it.",
        "Put your fingers against the {part} of the {obj}.",
        "Place your hand on the {obj}'s {part}.",
        "Make contact with the {part} of the {obj} only.",
        "Brush the {part} of the {obj} with your fingers.",
        "Touch the {obj} at its {part}, nothing more.",
    ),
    NO_GRASP: (
        "Hold your hand near the {obj} without touching it.",
        "Hover your hand next to the {obj}.",
        "Keep your hand close to the {obj} but do not touch it.",
        "Reach towards the {obj} and stop just short of it.",
        "Bring your hand beside the {obj} without making contact.",
        "Position your open hand near the {obj}.",
        "Approach the {obj} without grasping it.",
        "Hold your hand a few centimetres away from the {obj}.",
    ),
}

GENERIC_PURPOSES: dict[int, tuple[str, ...]] = {
    HANDLE_GRASP: ("to pick it up",), PRESS: ("to operate it",), LIFT: ("to move it",),
    WRAP_GRASP: ("to hold it steady",), TWIST: ("to open it",), SUPPORT: ("to keep it steady",),
    PULL: ("to move it",), LEVER: ("to operate it",), NULL: (), NO_GRASP: (),
}
PURPOSES: dict[tuple[str, int], tuple[str, ...]] = {
    ("mug", HANDLE_GRASP): ("to drink from it",), ("mug", SUPPORT): ("to prevent spills",),
    ("mug", WRAP_GRASP): ("to keep it steady", "to warm your hand"),
    ("bottle", TWIST): ("to open it", "to close it"), ("bottle", WRAP_GRASP): ("to pour from it", "to prevent spills"),
    ("dispenser", PRESS): ("to dispense soap", "to avoid over-pouring"), ("dispenser", TWIST): ("to unscrew it",),
    ("dispenser", WRAP_GRASP): ("for a secure hold",),
    ("jar", TWIST): ("to open it",), ("jar", LIFT): ("to take the lid off",), ("jar", WRAP_GRASP): ("to open it",),
    ("handle-bottle", HANDLE_GRASP): ("to pour from it",), ("handle-bottle", LIFT): ("to carry it",),
    ("handle-bottle", TWIST): ("to open it",), ("handle-bottle", WRAP_GRASP): ("to prevent spills",),
    ("handle-bottle", SUPPORT): ("to steady it while pouring",),
    ("faucet", LEVER): ("to turn on the water",), ("faucet", PRESS): ("to shut off the water",),
    ("faucet", PULL): ("to turn on the water",), ("faucet", TWIST): ("to adjust the water",),
    ("laptop", LEVER): ("to open it",), ("laptop", LIFT): ("to open the screen",),
    ("laptop", SUPPORT): ("to carry it",), ("laptop", PRESS): ("to type",),
    ("keyboard", PRESS): ("to type",), ("keyboard", SUPPORT): ("to carry it",), ("keyboard", LIFT): ("to move it",),
    ("knife", HANDLE_GRASP): ("to cut with it",), ("scissors", HANDLE_GRASP): ("to cut paper",),
    ("scissors", LEVER): ("to cut",), ("bag", HANDLE_GRASP): ("to carry it",), ("bag", LIFT): ("to carry it",),
    ("bag", SUPPORT): ("to keep it from tipping",), ("bag", PULL): ("to bring it closer",),
    ("pot", HANDLE_GRASP): ("to move it off the stove",), ("pot", LIFT): ("to move it",),
    ("pot", PULL): ("to take the lid off",), ("pot", SUPPORT): ("to carry it",),
    ("earphone", HANDLE_GRASP): ("to pick it up",), ("earphone", PRESS): ("to adjust the fit",),
}

# Where one action has another purpose on another part: a pot lifted by its lid knob loses its lid,
# lifted by its handles it moves (the purpose must not point at a part the hand is not on).
PART_PURPOSES: dict[tuple[str, int, str], tuple[str, ...]] = {
    ("pot", LIFT, "lid-knob"): ("to take the lid off",),
}

# Verbs (regexes, word-bounded) that make a sentence an instruction of each class: an LLM reply passes
# only if it uses one of its class's.
ACTION_WORDS: dict[int, tuple[str, ...]] = {
    HANDLE_GRASP: ("grip", "grab", "grasp", "hold", "clutch", "take hold", "pick (it |them )?up", "hook", "seize",
                   "carry", "close your fingers"),
    PRESS: ("press", "push", "tap", "depress", "pump", "click"),
    LIFT: ("lift", "raise", "pick .*up", "hoist", "elevate"),
    WRAP_GRASP: ("wrap", "encircle", "enclose", "clasp", "cup", "around"),
    TWIST: ("twist", "turn", "rotate", "unscrew", "screw"),
    SUPPORT: ("support", "underneath", "from below", "under", "brace", "cradle", "balance", "palm", "steady"),
    PULL: ("pull", "tug", "draw", "yank", "drag"),
    LEVER: ("lever", "flip", "pivot", "tilt", "swing", "rock", "open", "operate", "work", "move"),
    NULL: ("touch", "rest", "place", "lay", "contact", "brush", "put", "against"),
    NO_GRASP: ("near", "hover", "without touching", "close to", "approach", "beside", "away from", "short of"),
}
assert set(TEMPLATES) == set(ACTION_WORDS) == set(GENERIC_PURPOSES)


def object_name(category: str) -> str:
    return OBJECT_NAMES[category]


def part_name(part: str) -> str:
    return PART_NAMES.get(part, part.replace("-", " "))


def purposes(category: str, label: int, part: str) -> tuple[str, ...]:
    return PART_PURPOSES.get((category, label, part)) or PURPOSES.get((category, label), GENERIC_PURPOSES[label])


def fill(template: str, category: str, part: str, purpose: str) -> str:
    text = template.format(obj=object_name(category), part=part_name(part), purpose=f" {purpose}" if purpose else "")
    text = re.sub(r"s's\b", "s'", text)   # the scissors' finger loops
    return text[0].upper() + text[1:]


def write(label: int, category: str, part: str, n: int, rng) -> list[str]:
    """`n` instructions from `n` different phrasings; a phrasing with a purpose slot gets one half the time."""
    bank = TEMPLATES[label]
    if n > len(bank):
        raise ValueError(f"{n} instructions asked for class {label}, which has {len(bank)} phrasings")
    whys = purposes(category, label, part)
    texts = []
    for t in rng.choice(len(bank), n, replace=False):
        template = bank[int(t)]
        why = whys[int(rng.integers(len(whys)))] if whys and "{purpose}" in template and rng.random() < 0.5 else ""
        texts.append(fill(template, category, part, why))
    return texts


def names_object(text: str, category: str) -> bool:
    low = text.lower()
    return any(re.search(rf"\b{re.escape(alias)}\b", low) for alias in OBJECT_ALIASES[category])


def names_action(text: str, label: int) -> bool:
    low = text.lower()
    return any(re.search(rf"\b{word}", low) for word in ACTION_WORDS[label])
