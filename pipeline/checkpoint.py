"""Training checkpoints: weights, optimizer, RNG state and step, as safetensors + JSON.

A checkpoint is a folder `step-<n>/` written under a temporary name and renamed, so the newest
folder is always complete. Restoring it puts the run exactly where it was: a killed training run
resumed from step n gives the same weights as one that never stopped, provided the training loop
draws its randomness only from the RNGs saved here.

`save(..., extra=)` keeps a JSON-serialisable dict beside them in state.json (what a figure of the
run needs that the weights do not hold, e.g. the last steps' losses); `restore` puts it back in
`checkpointer.extra` ({} when nothing was restored or the checkpoint has none).
"""
from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

KEEP = 2


class Checkpointer:
    def __init__(self, folder: Path, every: int, log=None):
        self.folder = folder
        self.every = every
        self.log = log or (lambda message: None)
        self.extra: dict = {}

    def latest(self) -> Path | None:
        steps = sorted(self.folder.glob("step-*"), key=lambda p: int(p.name.split("-")[1]))
        return steps[-1] if steps else None

    def restore(self, model, optimizer=None, generator=None) -> int:
        """Load the newest checkpoint into model/optimizer/generator; returns its step (0 if none).

        The checkpoint's `extra` dict (see `save`) is left in `self.extra`.
        """
        import torch
        from safetensors.torch import load_file

        self.extra = {}
        path = self.latest()
        if path is None:
            return 0
        tensors = load_file(str(path / "tensors.safetensors"))
        meta = json.loads((path / "state.json").read_text())
        model.load_state_dict({k[len("model."):]: v for k, v in tensors.items() if k.startswith("model.")})
        if optimizer is not None:
            optimizer.load_state_dict(unflatten_optimizer(meta["optimizer"], tensors))
        torch.set_rng_state(tensors["rng.torch"])
        if generator is not None:
            generator.set_state(tensors["rng.generator"])
        self.extra = meta.get("extra") or {}
        self.log(f"resumed from checkpoint at step {meta['step']}")
        return int(meta["step"])

    def due(self, step: int) -> bool:
        return step % self.every == 0

    def save(self, step: int, model, optimizer=None, generator=None, extra: dict | None = None) -> None:
        """Write checkpoint `step`; `extra` (JSON-serialisable) goes into state.json and comes back in
        `self.extra` on `restore`."""
        import torch
        from safetensors.torch import save_file

        tensors = {f"model.{k}": v.detach().contiguous() for k, v in model.state_dict().items()}
        meta = {"step": step, "optimizer": None}
        if optimizer is not None:
            meta["optimizer"] = flatten_optimizer(optimizer.state_dict(), tensors)
        if extra is not None:
            meta["extra"] = extra
        tensors["rng.torch"] = torch.get_rng_state()
        if generator is not None:
            tensors["rng.generator"] = generator.get_state()
        tmp = self.folder / f".step-{step}.tmp"
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir(parents=True)
        save_file(tensors, str(tmp / "tensors.safetensors"))
        (tmp / "state.json").write_text(json.dumps(meta, sort_keys=True))
        os.rename(tmp, self.folder / f"step-{step}")
        for old in sorted(self.folder.glob("step-*"), key=lambda p: int(p.name.split("-")[1]))[:-KEEP]:
            shutil.rmtree(old)


def flatten_optimizer(state: dict, tensors: dict) -> dict:
    """Tensors go to the safetensors file under `optim.<param>.<name>`; the rest stays JSON."""
    import torch

    per_param = {}
    for pid, entries in state["state"].items():
        per_param[str(pid)] = {}
        for name, value in entries.items():
            if isinstance(value, torch.Tensor):
                tensors[f"optim.{pid}.{name}"] = value.detach().contiguous()
                per_param[str(pid)][name] = {"tensor": f"optim.{pid}.{name}"}
            else:
                per_param[str(pid)][name] = {"value": value}
    return {"state": per_param, "param_groups": state["param_groups"]}


def unflatten_optimizer(meta: dict, tensors: dict) -> dict:
    state = {
        int(pid): {name: tensors[v["tensor"]] if "tensor" in v else v["value"] for name, v in entries.items()}
        for pid, entries in meta["state"].items()
    }
    return {"state": state, "param_groups": meta["param_groups"]}
