"""Move the float / index tensors of a dataclass to a device and float dtype together."""
import dataclasses

import torch


def to(obj, device=None, dtype=None):
    changes = {}
    for field in dataclasses.fields(obj):
        value = getattr(obj, field.name)
        if isinstance(value, torch.Tensor):
            changes[field.name] = _move(value, device, dtype)
        elif isinstance(value, tuple) and value and all(isinstance(v, torch.Tensor) for v in value):
            changes[field.name] = tuple(_move(v, device, dtype) for v in value)
        elif dataclasses.is_dataclass(value) and not isinstance(value, type):
            changes[field.name] = to(value, device, dtype)
    return dataclasses.replace(obj, **changes)


def _move(t: torch.Tensor, device, dtype) -> torch.Tensor:
    return t.to(device, dtype) if t.is_floating_point() else t.to(device)
