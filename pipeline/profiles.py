"""Profiles: one TOML file overrides stage params by name (tiny for tests, default, full).

    [tiny]              # profile-wide settings
    seed = 0
    [tiny.ingest]       # params of one stage
    instances_per_category = 1
"""
from __future__ import annotations

import dataclasses
import tomllib
import typing
from pathlib import Path

from schemas.errors import ProfileError

PROFILES = ("tiny", "default", "full")
DEFAULT_SEED = 0
SEED = "seed"  # every stage's seed param: the profile's seed unless a profile table or --param sets it

__all__ = ["PROFILES", "ProfileError", "build_params", "load_profiles", "profile_seed", "stage_seed"]


def load_profiles(path: Path) -> dict:
    try:
        with open(path, "rb") as f:
            data = tomllib.load(f)
    except FileNotFoundError:
        return {}
    except tomllib.TOMLDecodeError as e:
        raise ProfileError(f"{path}: {e}") from None
    unknown = set(data) - set(PROFILES)
    if unknown:
        raise ProfileError(f"{path}: unknown profile(s) {', '.join(sorted(unknown))}; expected {', '.join(PROFILES)}")
    return data


def profile_seed(profiles: dict, profile: str) -> int:
    return int(profiles.get(profile, {}).get("seed", DEFAULT_SEED))


def stage_seed(profiles: dict, profile: str, stage: str, override: str | None) -> int:
    """A stage's seed: `--param STAGE.seed=K`, else the profile's `[profile.stage] seed`, else the profile's."""
    table = profiles.get(profile, {}).get(stage, {})
    value, where = (override, "--param") if override is not None else (table.get(SEED), f"profile [{profile}.{stage}]")
    if value is None:
        return profile_seed(profiles, profile)
    return _coerce(value, int, f"{where}: {stage}.{SEED}")


def build_params(stage, profiles: dict, profile: str, overrides: dict[str, str], profiles_file: str):
    """Dataclass defaults, then the profile's table for this stage, then `--param` overrides.

    A bad value names where it came from: the profile file's table or `--param`. `seed` is not a
    field of the dataclass: it is every stage's, read by `stage_seed`.
    """
    if profile not in PROFILES:
        raise ProfileError(f"unknown profile {profile!r}; expected one of {', '.join(PROFILES)}")
    from_profile = {k: v for k, v in profiles.get(profile, {}).get(stage.name, {}).items() if k != SEED}
    from_override = {k: v for k, v in overrides.items() if k != SEED}
    sources = {**{k: f"{profiles_file} [{profile}.{stage.name}]" for k in from_profile},
               **{k: "--param" for k in from_override}}
    values = {**from_profile, **from_override}
    fields = {f.name: f for f in dataclasses.fields(stage.params)}
    hints = typing.get_type_hints(stage.params)
    kwargs = {}
    for name, value in values.items():
        if name not in fields:
            raise ProfileError(f"{sources[name]}: stage {stage.name!r} has no param {name!r}; "
                               f"known: {', '.join([*fields, SEED])}")
        kwargs[name] = _coerce(value, hints[name], f"{sources[name]}: {stage.name}.{name}")
    try:
        return stage.params(**kwargs)
    except (TypeError, ValueError) as e:
        where = " and ".join(sorted(set(sources.values()))) or "the defaults"
        raise ProfileError(f"{where}: {stage.name}: {e}") from None


def _coerce(value, hint, where: str):
    """Give a value the field's type, so `lr = 1` in TOML and `lr: float` key the same as 1.0."""
    origin = typing.get_origin(hint) or hint
    try:
        if origin is bool:
            if isinstance(value, str):
                if value.lower() not in ("true", "false", "1", "0"):
                    raise ValueError(value)
                return value.lower() in ("true", "1")
            return bool(value)
        if origin in (int, float, str):
            if origin is int and isinstance(value, float) and not value.is_integer():
                raise ValueError(value)
            return origin(value)
        if origin is tuple:
            items = value.split(",") if isinstance(value, str) else list(value)
            args = typing.get_args(hint)
            item_type = args[0] if args else str
            return tuple(_coerce(v, item_type, where) for v in items)
    except (TypeError, ValueError):
        raise ProfileError(f"{where}: {value!r} is not a valid {getattr(hint, '__name__', hint)}") from None
    return value
