"""Training one self-training round (cross-entropy, eq. 12), checkpointed; prediction."""
from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F


def _lr(step: int, total: int, peak: float) -> float:
    """Linear warm-up over the first 10% of steps, then cosine decay to zero."""
    warmup = max(1, total // 10)
    if step < warmup:
        return peak * (step + 1) / warmup
    return peak * 0.5 * (1 + math.cos(math.pi * (step - warmup) / max(1, total - warmup)))


def _augment(neighbourhoods: torch.Tensor, centres: torch.Tensor, params):
    """Point-BERT's scale-and-translate, per sample and axis, after an optional random turn about z (the
    object frame's up axis, which leaves the grasp's class unchanged); groups and centres move together."""
    B = centres.shape[0]
    s = 1 + (torch.rand(B, 1, 3) * 2 - 1) * params.augment_scale       # (B, 1, 3)
    t = (torch.rand(B, 1, 3) * 2 - 1) * params.augment_shift           # (B, 1, 3)
    xyz, c = neighbourhoods[..., :3], centres                           # (B, G, k, 3), (B, G, 3)
    if params.augment_rotate:
        angle = torch.rand(B) * 2 * math.pi
        cos, sin, zero, one = angle.cos(), angle.sin(), torch.zeros(B), torch.ones(B)
        R = torch.stack([cos, -sin, zero, sin, cos, zero, zero, zero, one], dim=1).reshape(B, 1, 3, 3)
        xyz = (R[:, :, None] @ xyz[..., None]).squeeze(-1)
        c = (R @ c[..., None]).squeeze(-1)
    xyz = xyz * s[:, :, None, :]
    return torch.cat([xyz, neighbourhoods[..., 3:]], dim=-1), c * s + t


def train_round(model, neighbourhoods: np.ndarray, centres: np.ndarray, labels: np.ndarray, epochs: int,
                params, checkpointer, seed: int, log) -> dict:
    """Train `model` in place for `epochs` over the given samples; resumes from `checkpointer`.

    Batches are a permutation per epoch drawn from (seed, epoch), and augmentation and dropout draw from
    torch's global RNG, which the checkpoints save: a resumed round ends with the same weights. The last
    epoch's losses ride along in the checkpoints too, so `final_loss` (their mean) is the same whether or
    not the round was resumed, also from its last checkpoint. `resumed_from_step` (0 for a fresh round)
    is a fact of this run, not a figure: the caller keeps it out of the artifact.
    """
    n = len(labels)
    if n < 2:
        raise ValueError(f"cannot train on {n} sample(s): the labelled train split needs at least 2")
    batch = min(params.batch_size, n)
    per_epoch = n // batch                                           # drop the ragged last batch (BatchNorm)
    total = epochs * per_epoch
    optimizer = torch.optim.AdamW(model.parameters(), lr=params.lr, weight_decay=params.weight_decay)
    torch.manual_seed(seed)
    step = checkpointer.restore(model, optimizer)
    resumed_from = step
    x_all, c_all = torch.from_numpy(neighbourhoods), torch.from_numpy(centres)
    y_all = torch.from_numpy(labels.astype(np.int64))
    device = next(model.parameters()).device
    model.train()
    progress = log.progress(total * batch, "samples")
    progress.skip(step * batch)
    losses = [float(v) for v in checkpointer.extra.get("losses", [])] if step else []   # the last epoch's, so far
    while step < total:
        epoch, within = divmod(step, per_epoch)
        perm = torch.randperm(n, generator=torch.Generator().manual_seed((seed + epoch) % 2**63))
        idx = perm[within * batch:(within + 1) * batch]
        x, c = _augment(x_all[idx], c_all[idx], params)
        x, c, y = x.to(device), c.to(device), y_all[idx].to(device)
        for group in optimizer.param_groups:
            group["lr"] = _lr(step, total, params.lr)
        loss = F.cross_entropy(model(x, c), y)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        losses = (losses + [float(loss.detach())])[-per_epoch:]
        step += 1
        progress.advance(batch)
        if checkpointer.due(step) or step == total:
            checkpointer.save(step, model, optimizer, extra={"losses": losses})
    model.eval()
    return {"steps": total, "final_loss": float(np.mean(losses)) if losses else None,
            "resumed_from_step": resumed_from}


@torch.no_grad()
def predict(model, neighbourhoods: np.ndarray, centres: np.ndarray, batch_size: int) -> np.ndarray:
    """Class probabilities (n, classes) float32."""
    model.eval()
    device = next(model.parameters()).device
    out = []
    for start in range(0, len(centres), batch_size):
        x = torch.from_numpy(neighbourhoods[start:start + batch_size]).to(device)
        c = torch.from_numpy(centres[start:start + batch_size]).to(device)
        out.append(torch.softmax(model(x, c), dim=-1).cpu().numpy())
    return np.concatenate(out) if out else np.zeros((0, model.head[-1].out_features), np.float32)
