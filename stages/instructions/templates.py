"""The template banks: per class, phrasings with part-, object- and purpose-aware slots.

Slots: {obj} the object's everyday name, {part} the part's, {alias} another word for the part,
{purpose} "" or " to <why>" (category-aware where the table has one, e.g. a mug is supported "to
prevent spills"). The phrasings follow the paper's examples ("Grip the handle of the mug.", "Twist the
bottle to open it.", "Support the mug to prevent spills.").

Three banks (PHRASINGS): "seen" (TEMPLATES, the only one training instructions come from), "held_out"
(whole phrasings of the same kind kept out of training) and "handwritten" (a hand-written set that
differs in form: questions, requests, synonyms, no part named).
"""
from __future__ import annotations

import functools
import re
from dataclasses import dataclass

from schemas.instructions import PHRASINGS
from schemas.taxonomy import ACTIONS, HANDLE_GRASP, LEVER, LIFT, NO_GRASP, NULL, PRESS, PULL, SUPPORT, TWIST, WRAP_GRASP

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
        "Close your fingers around the {part} of the {obj}.",
        "Pick up the {obj} using its {part}.",
        "Grasp the {obj} by the {part}{purpose}.",
        "Hook your fingers through the {part} and hold the {obj}.",
    ),
    PRESS: (
        "Press the {part} of the {obj}{purpose}.",
        "Push down on the {obj}'s {part}{purpose}.",
        "Press down on the {part} of the {obj} with your fingertips.",
        "Use your finger to press the {obj}'s {part}.",
        "Push the {part} of the {obj} down{purpose}.",
        "Press on the {obj}'s {part} with one finger.",
        "Give the {part} of the {obj} a firm press{purpose}.",
    ),
    LIFT: (
        "Lift the {obj} by its {part}{purpose}.",
        "Pick the {obj} up by the {part}{purpose}.",
        "Lift the {part} of the {obj}{purpose}.",
        "Raise the {part} of the {obj}{purpose}.",
        "Use the {part} to lift the {obj} up.",
        "Lift up the {obj}'s {part}.",
        "Take the {obj} by the {part} and raise it.",
    ),
    WRAP_GRASP: (
        "Wrap your hand around the {part} of the {obj}{purpose}.",
        "Wrap your fingers around the {obj}{purpose}.",
        "Grasp the {obj} around its {part}{purpose}.",
        "Hold the {obj} with your whole hand around the {part}.",
        "Wrap-grasp the {obj}{purpose}.",
        "Hold the {obj} firmly around the {part}{purpose}.",
        "Clasp the {part} of the {obj} with your palm and fingers.",
    ),
    TWIST: (
        "Twist the {part} of the {obj}{purpose}.",
        "Turn the {obj}'s {part}{purpose}.",
        "Twist the {part} to open the {obj}.",
        "Unscrew the {part} of the {obj}.",
        "Grip the {obj}'s {part} and turn it{purpose}.",
        "Give the {part} of the {obj} a twist{purpose}.",
        "Twist off the {obj}'s {part}.",
    ),
    SUPPORT: (
        "Support the {obj} from below{purpose}.",
        "Support the {obj} by its {part}{purpose}.",
        "Rest the {obj}'s {part} on your palm{purpose}.",
        "Place your palm under the {part} of the {obj}.",
        "Carry the {obj} on your open hand under the {part}.",
        "Balance the {obj} on your palm, holding the {part}.",
        "Steady the {obj} by supporting its {part}.",
    ),
    PULL: (
        "Pull the {part} of the {obj}{purpose}.",
        "Pull the {obj} towards you by the {part}.",
        "Draw the {part} of the {obj} towards you{purpose}.",
        "Pull up on the {part} of the {obj}{purpose}.",
        "Give the {obj}'s {part} a pull.",
        "Yank the {part} of the {obj} gently.",
        "Pull the {obj} by its {part}{purpose}.",
    ),
    LEVER: (
        "Lever the {part} of the {obj}{purpose}.",
        "Flip the {obj}'s {part} up{purpose}.",
        "Tilt the {obj}'s {part}{purpose}.",
        "Move the {obj}'s {part} up and down{purpose}.",
        "Work the {part} of the {obj}{purpose}.",
        "Operate the {obj} with its {part}.",
        "Swing the {part} of the {obj} on its pivot{purpose}.",
    ),
    NULL: (
        "Touch the {part} of the {obj}.",
        "Rest your fingers on the {obj}'s {part}.",
        "Put your fingers against the {part} of the {obj}.",
        "Place your hand on the {obj}'s {part}.",
        "Brush the {part} of the {obj} with your fingers.",
    ),
    NO_GRASP: (
        "Hold your hand near the {obj} without touching it.",
        "Hover your hand next to the {obj}.",
        "Reach towards the {obj} and stop just short of it.",
        "Bring your hand beside the {obj} without making contact.",
        "Position your open hand near the {obj}.",
    ),
}

# Whole phrasings no training instruction uses (3 per class, fixed before any result was seen): the
# val and test splits are evaluated on them as well as on the bank's.
HELD_OUT: dict[int, tuple[str, ...]] = {
    HANDLE_GRASP: (
        "Take hold of the {part} of the {obj}{purpose}.",
        "Clutch the {part} of the {obj}{purpose}.",
        "Seize the {obj} by the {part}.",
    ),
    PRESS: (
        "Tap the {part} of the {obj}{purpose}.",
        "Apply pressure to the {part} of the {obj}.",
        "Depress the {obj}'s {part}{purpose}.",
    ),
    LIFT: (
        "Raise the {obj} using the {part}.",
        "Hold the {part} and lift the {obj} off the table.",
        "Hoist the {obj} by its {part}{purpose}.",
    ),
    WRAP_GRASP: (
        "Enclose the {part} of the {obj} in your palm.",
        "Cup the {obj}'s {part} in your hand and hold it.",
        "Encircle the {obj}'s {part} with your fingers.",
    ),
    TWIST: (
        "Rotate the {part} of the {obj} with your fingers.",
        "Screw the {part} of the {obj} tight.",
        "Turn the {part} on the {obj} counter-clockwise.",
    ),
    SUPPORT: (
        "Hold the {obj} up from underneath at the {part}.",
        "Brace the {part} of the {obj} from below{purpose}.",
        "Keep the {obj} level with your hand under its {part}.",
    ),
    PULL: (
        "Tug on the {obj}'s {part}.",
        "Hook your fingers on the {part} and pull the {obj}.",
        "Drag the {obj} by the {part}.",
    ),
    LEVER: (
        "Pivot the {part} of the {obj}{purpose}.",
        "Use the {part} of the {obj} as a lever.",
        "Rock the {part} of the {obj} back and forth.",
    ),
    NULL: (
        "Lay your hand on the {part} of the {obj} without gripping it.",
        "Make contact with the {part} of the {obj} only.",
        "Touch the {obj} at its {part}, nothing more.",
    ),
    NO_GRASP: (
        "Keep your hand close to the {obj} but do not touch it.",
        "Approach the {obj} without grasping it.",
        "Hold your hand a few centimetres away from the {obj}.",
    ),
}

# A second held-out set, written by hand to differ in form, not just in wording: questions, requests,
# indirect phrasings, the part named by a synonym ({alias}) or not at all. Evaluated on the test split
# only and never used to choose anything. A phrasing without {part} or {alias} names no part: its
# ground truth is every part of the object that affords the action.
HANDWRITTEN: dict[int, tuple[str, ...]] = {
    HANDLE_GRASP: (
        "Could you pick up the {obj} by its {alias}?",
        "I need to carry the {obj}, so grab it where the {alias} is.",
        "Pick it up the way you'd carry it.",
        "Would you mind holding the {obj} by the {part}?",
        "The {obj} should be held by its {alias}, please.",
        "Can you get a grip on the {obj}'s {alias}{purpose}?",
    ),
    PRESS: (
        "Could you press down on the {alias} of the {obj}?",
        "Push the {alias}, please.",
        "I'd like you to give the {obj}'s {part} a push with a fingertip.",
        "Can you press it where it's meant to be pressed?",
        "What I need is a press on the {obj}'s {alias}{purpose}.",
        "Use one finger on the {alias} of the {obj}, pressing down.",
    ),
    LIFT: (
        "Could you raise the {obj} by its {alias}?",
        "Can you lift the {obj} up using the {part}, please?",
        "Lift it off the table, holding the {alias}.",
        "I want the {obj} up in the air; take it by the {alias}.",
        "Would you pick the {obj} up from its {alias}{purpose}?",
        "Lift it up off the counter.",
    ),
    WRAP_GRASP: (
        "Could you wrap your hand around the {obj}?",
        "Hold the {alias} of the {obj} in your fist.",
        "Can you get your whole hand around the {obj}'s {alias}?",
        "I'd like a full-hand grip around the {part}{purpose}.",
        "Close your whole hand around it.",
        "Would you hold the {obj} tightly around the {alias}?",
    ),
    TWIST: (
        "Could you twist the {alias} of the {obj}?",
        "Can you open the {obj} by turning its {alias}?",
        "Unscrew it, please.",
        "The {obj}'s {alias} needs a turn{purpose}.",
        "Would you rotate the {part} a little?",
        "Give the {alias} a quarter turn.",
    ),
    SUPPORT: (
        "Could you hold the {obj} from underneath?",
        "Keep the {obj} up with your palm under its {alias}.",
        "Can you carry it on a flat hand?",
        "Put your hand beneath the {obj}'s {alias}{purpose}.",
        "Would you support the {alias} of the {obj} from below?",
        "Let the {obj} rest on your open palm.",
    ),
    PULL: (
        "Could you pull the {obj}'s {alias}?",
        "Can you tug the {alias} towards you?",
        "Pull it towards yourself by the {part}.",
        "I need the {obj} closer, so pull on its {alias}.",
        "Would you draw the {alias} of the {obj} back{purpose}?",
        "Give it a good pull.",
    ),
    LEVER: (
        "Could you flip up the {alias} of the {obj}?",
        "Can you tilt the {obj}'s {alias}{purpose}?",
        "Work it like a lever, please.",
        "Would you lever the {part} open?",
        "I need the {obj}'s {alias} pivoted.",
        "Push the {alias} of the {obj} up and let it swing back.",
    ),
}
# The val split's hand-written set: the same kinds of form as HANDWRITTEN, other sentences and other
# words for the parts (VAL_PART_ALIASES), so that val can choose for robustness to phrasing without
# choosing on the test split's sentences.
HANDWRITTEN_VAL: dict[int, tuple[str, ...]] = {
    HANDLE_GRASP: (
        "Can you hold the {obj} by the {alias} for me?",
        "Please take the {obj} by its {alias}.",
        "Hold it the way it's meant to be held.",
        "Would you grab hold of the {obj}'s {part}?",
        "The {alias} is where the {obj} should be gripped{purpose}.",
        "Get hold of the {obj} at its {alias}, please.",
    ),
    PRESS: (
        "Can you push on the {obj}'s {alias} with a finger?",
        "Press it down, please.",
        "Would you push the {alias} of the {obj} in{purpose}?",
        "I need the {obj}'s {part} pressed.",
        "Put a fingertip on the {alias} and press.",
        "Could the {alias} of the {obj} be pushed down?",
    ),
    LIFT: (
        "Can you raise the {obj}, holding it at the {alias}?",
        "Please pick the {obj} up by the {alias}.",
        "Lift it, please.",
        "I'd like the {obj} off the table; use its {part}.",
        "Would you hoist the {obj} up by the {alias}{purpose}?",
        "Get the {obj} up in the air by its {alias}.",
    ),
    WRAP_GRASP: (
        "Can you close your fingers all the way around the {obj}'s {alias}?",
        "Please grip the {alias} of the {obj} with your whole hand.",
        "Wrap it in your hand.",
        "I want your palm and fingers around the {part}{purpose}.",
        "Would you put your hand all the way round the {obj}?",
        "Hold the {obj}'s {alias} in a tight fist.",
    ),
    TWIST: (
        "Can you turn the {obj}'s {alias}?",
        "Please twist the {alias} to open it{purpose}.",
        "Twist it open.",
        "I need the {part} of the {obj} turned.",
        "Would you screw the {alias} of the {obj} back on?",
        "Rotate the {alias} a bit, please.",
    ),
    SUPPORT: (
        "Can you hold the {obj} up from below its {alias}?",
        "Please keep the {obj} on your flat palm.",
        "Carry it with your hand underneath.",
        "I'd like your hand under the {obj}'s {part}{purpose}.",
        "Would you prop up the {alias} of the {obj} from underneath?",
        "Let the {alias} rest on your open hand.",
    ),
    PULL: (
        "Can you pull on the {alias} of the {obj}?",
        "Please drag the {obj} towards you by its {alias}.",
        "Pull it closer.",
        "I want the {obj}'s {part} pulled towards me.",
        "Would you tug the {obj} by the {alias}{purpose}?",
        "Draw it back towards yourself with the {alias}.",
    ),
    LEVER: (
        "Can you pivot the {obj}'s {alias}?",
        "Please swing the {alias} of the {obj} open{purpose}.",
        "Flip it up.",
        "I need the {part} of the {obj} tilted.",
        "Would you work the {alias} of the {obj} up and down?",
        "Move the {alias} like a lever.",
    ),
}
# Another everyday word for a part, for the hand-written set: (category, part) -> word.
PART_ALIASES: dict[tuple[str, str], str] = {
    ("bag", "body"): "bottom", ("bag", "strap"): "handles", ("bottle", "body"): "middle", ("bottle", "cap"): "top",
    ("dispenser", "body"): "bottle", ("dispenser", "collar"): "neck", ("dispenser", "pump-head"): "pump",
    ("earphone", "ear-cup"): "ear pad", ("earphone", "headband"): "band", ("faucet", "knob"): "dial",
    ("faucet", "lever"): "handle", ("handle-bottle", "body"): "base", ("handle-bottle", "cap"): "top",
    ("handle-bottle", "handle"): "grip", ("jar", "body"): "sides", ("jar", "lid"): "top",
    ("keyboard", "keys"): "buttons", ("keyboard", "slab"): "base", ("knife", "handle"): "grip",
    ("laptop", "base"): "bottom half", ("laptop", "keys"): "keyboard", ("laptop", "lid"): "screen",
    ("mug", "body"): "cup", ("mug", "bottom"): "base", ("mug", "handle"): "loop", ("pot", "bottom"): "base",
    ("pot", "handle"): "grips", ("pot", "lid-knob"): "knob on the lid", ("scissors", "finger-loop"): "rings",
}
VAL_PART_ALIASES: dict[tuple[str, str], str] = {
    ("bag", "body"): "main compartment", ("bag", "strap"): "straps", ("bottle", "body"): "sides",
    ("bottle", "cap"): "lid", ("dispenser", "body"): "container", ("dispenser", "collar"): "shoulder",
    ("dispenser", "pump-head"): "nozzle", ("earphone", "ear-cup"): "earpiece", ("earphone", "headband"): "arch",
    ("faucet", "knob"): "tap", ("faucet", "lever"): "arm", ("handle-bottle", "body"): "belly",
    ("handle-bottle", "cap"): "lid", ("handle-bottle", "handle"): "carrying handle", ("jar", "body"): "walls",
    ("jar", "lid"): "cap", ("keyboard", "keys"): "keycaps", ("keyboard", "slab"): "case", ("knife", "handle"): "hilt",
    ("laptop", "base"): "lower half", ("laptop", "keys"): "keypad", ("laptop", "lid"): "display",
    ("mug", "body"): "sides", ("mug", "bottom"): "underside", ("mug", "handle"): "handhold",
    ("pot", "bottom"): "underside", ("pot", "handle"): "side handles", ("pot", "lid-knob"): "top knob",
    ("scissors", "finger-loop"): "finger holes",
}
# Training-only text augmentation: a bank phrasing said as a request or a question (instructions'
# frame_rate). The evaluated phrasings are never framed.
FRAMES: tuple[str, ...] = ("Please {}.", "Could you {}?", "Can you {}?", "I need you to {}.", "Go ahead and {}.",
                           "Now {}.")

# Training-only text augmentation (instructions' compose_rate): an instruction built from parts — a
# verb phrase of its class (only verbs the seen bank uses), a reference to the part ({target}: "the
# handle of the mug" / "the mug's handle") or to the object by the part ({whole}: "the mug by its
# handle" / "the mug by the handle"), and a purpose — instead of one of the bank's whole sentences.
VERB_PHRASES: dict[int, tuple[str, ...]] = {
    HANDLE_GRASP: ("grip {target}", "hold {whole}", "grab {target}", "grasp {whole}", "pick up {whole}",
                   "hold {target}", "hold on to {target}", "carry {whole}"),
    PRESS: ("press {target}", "push down on {target}", "press down on {target}", "push {target}",
            "press on {target}"),
    LIFT: ("lift {whole}", "lift {target}", "pick up {whole}", "raise {target}", "lift up {whole}",
           "lift {whole} off the table"),
    WRAP_GRASP: ("wrap your hand around {target}", "wrap your fingers around {target}",
                 "close your hand around {target}", "hold your whole hand around {target}", "clasp {target}"),
    TWIST: ("twist {target}", "turn {target}", "unscrew {target}", "twist off {target}", "grip and turn {target}"),
    SUPPORT: ("support {whole}", "support {target} from below", "rest {target} on your palm",
              "place your palm under {target}", "steady {whole}", "balance {target} on your palm"),
    PULL: ("pull {target}", "pull {whole}", "draw {target} towards you", "yank {target}", "pull up on {target}",
           "give {target} a pull"),
    LEVER: ("lever {target}", "flip {target} up", "tilt {target}", "move {target} up and down", "work {target}",
            "swing {target}"),
}
REFERENCES = {"target": ("the {part} of the {obj}", "the {obj}'s {part}"),
              "whole": ("the {obj} by its {part}", "the {obj} by the {part}")}
# Training-only text augmentation (instructions' partless_rate): a composed instruction that names
# neither the part nor the object ("Twist it."), so its truth is every part of the object that affords
# the action. Not "the {obj}" as well: a sentence naming the part by a word MiniLM does not know ("hold
# the mug by its handhold") then lands nearest "Hold the mug." and the map spreads over every part
# (val's mean aIoU 0.822 / 0.823 with both forms at partless_rate 0.25, seeds 0 / 1; 0.851 with "it" alone).
PARTLESS_REFERENCES = ("it",)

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
assert set(TEMPLATES) == set(HELD_OUT) == set(ACTION_WORDS) == set(GENERIC_PURPOSES)
assert set(HANDWRITTEN) == set(HANDWRITTEN_VAL) == set(VERB_PHRASES) == set(ACTIONS)
assert set(VAL_PART_ALIASES) == set(PART_ALIASES)
BANKS: dict[str, dict[int, tuple[str, ...]]] = {"seen": TEMPLATES, "held_out": HELD_OUT, "handwritten": HANDWRITTEN}
assert tuple(BANKS) == PHRASINGS


@dataclass(frozen=True)
class Bank:
    phrasings: dict[int, tuple[str, ...]]   # per class
    aliases: dict[tuple[str, str], str]     # (category, part) -> the word {alias} fills in


def bank(phrasing: str, split: str = "test") -> Bank:
    """The phrasings of PHRASINGS' `phrasing` on a split: val's hand-written ones are its own."""
    if phrasing == "handwritten" and split == "val":
        return Bank(HANDWRITTEN_VAL, VAL_PART_ALIASES)
    return Bank(BANKS[phrasing], PART_ALIASES)


def object_name(category: str) -> str:
    return OBJECT_NAMES[category]


def part_name(part: str) -> str:
    return PART_NAMES.get(part, part.replace("-", " "))


def purposes(category: str, label: int, part: str) -> tuple[str, ...]:
    return PART_PURPOSES.get((category, label, part)) or PURPOSES.get((category, label), GENERIC_PURPOSES[label])


def fill(template: str, category: str, part: str, purpose: str, aliases=PART_ALIASES) -> str:
    text = template.format(obj=object_name(category), part=part_name(part), purpose=f" {purpose}" if purpose else "",
                           alias=aliases.get((category, part), part_name(part)))
    text = re.sub(r"s's\b", "s'", text)   # the scissors' finger loops
    return text[0].upper() + text[1:]


def names_part(template: str) -> bool:
    return "{part}" in template or "{alias}" in template


@dataclass(frozen=True)
class Written:
    text: str
    part: str        # the part the text names ("" where it names none)


def write(label: int, category: str, part: str, n: int, rng, phrasing: str = "seen",
          split: str = "test") -> list[Written]:
    """`n` instructions from `n` different phrasings of one bank (PHRASINGS, that split's: `bank`); a
    phrasing with a purpose slot gets one half the time."""
    chosen = bank(phrasing, split)
    phrasings = chosen.phrasings[label]
    if n > len(phrasings):
        raise ValueError(f"{n} {phrasing} instructions asked for class {label}, which has {len(phrasings)} phrasings")
    whys = purposes(category, label, part)
    written = []
    for t in rng.choice(len(phrasings), n, replace=False):
        template = phrasings[int(t)]
        why = whys[int(rng.integers(len(whys)))] if whys and "{purpose}" in template and rng.random() < 0.5 else ""
        written.append(Written(fill(template, category, part, why, chosen.aliases),
                               part if names_part(template) else ""))
    return written


def compose(label: int, category: str, part: str, rng, partless: bool = False) -> Written:
    """One instruction from VERB_PHRASES × REFERENCES (PARTLESS_REFERENCES when `partless`) × a purpose
    (half the time), never a held-out or hand-written sentence: "Carry the pot by its handle to move it
    off the stove.", partless "Carry it to move it off the stove."."""
    phrases = VERB_PHRASES[label]
    phrase = phrases[int(rng.integers(len(phrases)))]
    for slot, forms in REFERENCES.items():
        forms = PARTLESS_REFERENCES if partless else forms
        phrase = phrase.replace("{" + slot + "}", forms[int(rng.integers(len(forms)))])
    whys = purposes(category, label, part)
    phrase = re.sub(r"\b(up|off) it\b", r"it \1", phrase)   # "pick up it" -> "pick it up"
    template = phrase[0].upper() + phrase[1:] + "{purpose}."
    why = whys[int(rng.integers(len(whys)))] if whys and rng.random() < 0.5 else ""
    if phrase.split()[0] in why.split():   # not "Pick it up to pick it up."
        why = ""
    text = fill(template, category, part, why)
    if text in evaluated_texts(label, category, part):   # "Flip it up." is one of val's hand-written sentences
        text = fill(template.replace(" it", " the {obj}", 1), category, part, why)
    return Written(text, "" if partless else part)


@functools.cache
def evaluated_texts(label: int, category: str, part: str) -> frozenset[str]:
    """Every text the held-out and hand-written banks (test's and val's) can write for (label, category, part)."""
    banks = (bank("held_out"), bank("handwritten", "test"), bank("handwritten", "val"))
    return frozenset(fill(t, category, part, why, b.aliases) for b in banks for t in b.phrasings.get(label, ())
                     for why in ("",) + purposes(category, label, part))


def frame(text: str, rng) -> str:
    """The instruction as one of FRAMES: "Grip the handle." -> "Could you grip the handle?"."""
    core = text.rstrip(".!?")
    return FRAMES[int(rng.integers(len(FRAMES)))].format(core[0].lower() + core[1:])


def names_object(text: str, category: str) -> bool:
    low = text.lower()
    return any(re.search(rf"\b{re.escape(alias)}\b", low) for alias in OBJECT_ALIASES[category])


def names_action(text: str, label: int) -> bool:
    low = text.lower()
    return any(re.search(rf"\b{word}", low) for word in ACTION_WORDS[label])
