"""Where ingest's samples come from: the synthetic world, or one or more datasets, each in a role.

    source   := "synthetic" | item ("+" item)*
    item     := format ":" root ["@" role]
    format   := affordpose | oakink | grab | ho3d
    role     := labelled | unlabelled

    affordpose:/data/AffordPose                          AffordPose as the labelled pool
    affordpose:/data/AffordPose+oakink:/data/OakInk      ... plus OakInk as the unlabelled pool
    oakink:/data/OakInk+grab:/data/GRAB+ho3d:/data/HO3D  three unlabelled datasets
    affordpose:/data/AffordPose@unlabelled               AffordPose with its labels sealed (for
                                                         measuring pseudo-label precision)

A role defaults to `labelled` for AffordPose (the only format with affordance labels) and to
`unlabelled` for the others; asking for a labelled OakInk, GRAB or HO-3D is an error. A root may hold
"+" or "@" except where they would read as the start of another item or as a role suffix. Relative
roots are taken from the repository root.

The key of ingest depends on each dataset's content (an external input, hashed with the store's
(size, mtime, inode) cache), its format and role, and, for MANO formats, the MANO model file's content;
never on where the dataset lives (`key_params` drops the roots).

The engine reads this module to plan a run, so it imports only the standard library (and
`hoi.mano.model_path`, which does too).
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

from hoi.mano import MODEL_ENV, model_path
from pipeline.registry import resolve_input

SYNTHETIC = "synthetic"
ROLES = ("labelled", "unlabelled")


@dataclass(frozen=True)
class Format:
    name: str
    module: str          # the importer: a module with `read(spec, params, ...)`
    hand_model: str      # hoi.hands name
    has_labels: bool     # affordance class per sample in the data
    uses_mano: bool      # needs the MANO model file


FORMATS = {
    "affordpose": Format("affordpose", "stages.ingest.sources.affordpose", "graspit16", True, False),
    "oakink": Format("oakink", "stages.ingest.sources.oakink", "mano", False, True),
    "grab": Format("grab", "stages.ingest.sources.grab", "mano", False, True),
    "ho3d": Format("ho3d", "stages.ingest.sources.ho3d", "mano", False, True),
}
_ITEM_START = re.compile(r"\+(?=(?:%s):)" % "|".join(FORMATS))


@dataclass(frozen=True)
class SourceSpec:
    format: str
    root: str
    role: str

    @property
    def path(self) -> Path:
        return resolve_input(self.root)

    def __str__(self) -> str:
        return f"{self.format}:{self.root}@{self.role}"


def parse(source: str) -> list[SourceSpec]:
    """The datasets named by a source string (empty for "synthetic"); a clear error for a bad one."""
    if source == SYNTHETIC:
        return []
    specs = []
    for item in _ITEM_START.split(source):
        fmt, colon, rest = item.partition(":")
        if not colon or fmt not in FORMATS:
            raise ValueError(f"source {source!r}: item {item!r} is not <format>:<root>[@role] with format one of "
                             f"{', '.join(FORMATS)} (or the whole source is 'synthetic')")
        root, at, role = rest.rpartition("@")
        if not at or role not in ROLES:
            root, role = rest, ("labelled" if FORMATS[fmt].has_labels else "unlabelled")
        if not root:
            raise ValueError(f"source {source!r}: item {item!r} names no dataset root")
        if role == "labelled" and not FORMATS[fmt].has_labels:
            raise ValueError(f"source {source!r}: {fmt} has no affordance labels, so it can only be unlabelled "
                             f"(drop '@labelled')")
        specs.append(SourceSpec(fmt, root, role))
    seen = set()
    for s in specs:
        if s.path in seen:
            raise ValueError(f"source {source!r}: the dataset {s.path} is named twice")
        seen.add(s.path)
    return specs


def describe(specs: list[SourceSpec]) -> str:
    """The source without its roots: what the key holds ("affordpose@labelled+oakink@unlabelled")."""
    return "+".join(f"{s.format}@{s.role}" for s in specs) or SYNTHETIC


def needs_mano(specs: list[SourceSpec]) -> bool:
    return any(FORMATS[s.format].uses_mano for s in specs)


def input_name(i: int, spec: SourceSpec) -> str:
    return f"dataset{i}-{spec.format}"


def inputs(params) -> dict[str, str]:
    """External inputs of ingest: each dataset root, and the MANO model file when a format needs it."""
    specs = parse(params.source)
    out = {}
    for i, spec in enumerate(specs):
        if not spec.path.is_dir():
            raise ValueError(f"ingest: source {spec.format}:{spec.root}: no such folder ({spec.path})")
        out[input_name(i, spec)] = str(spec.path)
    if needs_mano(specs):
        out["mano_model"] = str(model_path())
    return out


def key_params(params) -> dict:
    """Ingest's params as they enter its key: the source without the roots."""
    import dataclasses

    values = dataclasses.asdict(params)
    values["source"] = describe(parse(params.source))
    return values


__all__ = ["FORMATS", "MODEL_ENV", "ROLES", "SYNTHETIC", "SourceSpec", "describe", "inputs", "key_params", "parse"]
