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

PROFILES = ("tiny", "default", "full")
DEFAULT_SEED = 0


class ProfileError(ValueError):
    pass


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


def build_params(stage, profiles: dict, profile: str, overrides: dict[str, str], source: str):
    """Dataclass defaults, then the profile's table for this stage, then `--param` overrides."""
    if profile not in PROFILES:
        raise ProfileError(f"unknown profile {profile!r}; expected one of {', '.join(PROFILES)}")
    values = dict(profiles.get(profile, {}).get(stage.name, {}))
    values.update(overrides)
    fields = {f.name: f for f in dataclasses.fields(stage.params)}
    hints = typing.get_type_hints(stage.params)
    kwargs = {}
    for name, value in values.items():
        if name not in fields:
            raise ProfileError(f"{source}: stage {stage.name!r} has no param {name!r}; "
                               f"known: {', '.join(fields)}")
        kwargs[name] = _coerce(value, hints[name], f"{source}: {stage.name}.{name}")
    try:
        return stage.params(**kwargs)
    except (TypeError, ValueError) as e:
        raise ProfileError(f"{source}: {stage.name}: {e}") from None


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
