"""Training (checkpointed, resumable) and batched inference of the per-point affordance network."""
from __future__ import annotations

import math
import time

import numpy as np
import torch

from hoi.models.point_affordance import PointAffordanceNet, affordance_loss, turned, voted_probabilities
from hoi.objects.upright import random_rotations
from stages.point_affordance.data import batch


def build(p) -> PointAffordanceNet:
    return PointAffordanceNet(dim=p.dim, geo_depth=p.geo_depth, depth=p.depth, heads=p.heads, text_tokens=p.text_tokens)


def learning_rate(p, step: int) -> float:
    warmup = max(1, int(0.05 * p.steps))
    if step < warmup:
        return p.lr * (step + 1) / warmup
    t = (step - warmup) / max(1, p.steps - warmup)
    return p.lr * (0.02 + 0.98 * 0.5 * (1 + math.cos(math.pi * t)))


def augment(objects, o: list[int], p, gen):
    """Per-axis scale 1 ± scale_jitter and point noise on the normalised clouds (normals follow the
    scale), then a random rotation of the kind p.rotation, points and normals alike."""
    xyz = torch.from_numpy(objects.xyz[o])
    normals = torch.from_numpy(objects.normals[o])
    scale = 1 + (torch.rand(len(o), 1, 3, generator=gen) * 2 - 1) * p.scale_jitter
    xyz = xyz * scale + torch.randn(xyz.shape, generator=gen) * p.point_jitter
    normals = normals / scale
    normals = normals / normals.norm(dim=-1, keepdim=True).clamp_min(1e-9)
    if p.rotation == "none":
        return xyz, normals
    return turned(xyz, normals, random_rotations(len(o), p.rotation, gen))


def drop_tokens(inputs: dict, rate: float, gen) -> dict:
    """Training text augmentation: each token of an instruction dropped with probability `rate` (a row
    keeps its first token if it would lose all), and the sentence embedding pooled again from the kept
    tokens as MiniLM pools it (their mean, L2-normalised), so a dropped word is gone from both."""
    if rate <= 0:
        return inputs
    mask = inputs["token_mask"]                                             # (B, T) True where a token is
    kept = mask & (torch.rand(mask.shape, generator=gen) >= rate)
    kept[:, 0] |= ~kept.any(1)
    pooled = (inputs["tokens"] * kept[..., None]).sum(1) / kept.sum(1, keepdim=True)   # (B, 384)
    return {**inputs, "token_mask": kept, "sentence": pooled / pooled.norm(dim=-1, keepdim=True).clamp_min(1e-9)}


def perturb_sentence(inputs: dict, noise: float, gen) -> dict:
    """Training text augmentation: the sentence embedding moved by Gaussian noise of expected norm
    `noise` and put back on the unit sphere, so that nearby sentences (paraphrases) map alike."""
    if noise <= 0:
        return inputs
    sentence = inputs["sentence"]                                                      # (B, 384)
    moved = sentence + torch.randn(sentence.shape, generator=gen) * noise / sentence.shape[1] ** 0.5
    return {**inputs, "sentence": moved / moved.norm(dim=-1, keepdim=True).clamp_min(1e-9)}


def draw(by_object: dict[int, list[int]], p, gen) -> tuple[list[int], list[int]]:
    """A step's batch: batch_size / per_object objects, uniformly, and per_object of each one's
    (sample, instruction) rows, so that one geometry encoding serves several instructions."""
    keys = sorted(by_object)
    n_objects = max(1, p.batch_size // p.per_object)
    objects = [keys[i] for i in torch.randint(len(keys), (n_objects,), generator=gen).tolist()]
    rows = []
    for o in objects:
        mine = by_object[o]
        rows += [mine[i] for i in torch.randint(len(mine), (p.per_object,), generator=gen).tolist()]
    return objects, rows


WINDOW = 50   # train_*_final: the mean over the last WINDOW steps


def train(ctx, objects, embeddings, rows: list[dict], gt: np.ndarray) -> tuple[PointAffordanceNet, dict]:
    """Train (resuming from the newest checkpoint); returns the model and the figures of the training
    (train_{loss,focal,dice}_final over the last WINDOW steps, which the checkpoints carry, so a resumed
    run reports the same). Facts of this run (the step it resumed from, seconds, steps/s) go to ctx.timings."""
    p = ctx.params
    torch.manual_seed(ctx.torch_seed("init"))
    model = build(p)
    optimiser = torch.optim.AdamW(model.parameters(), lr=p.lr, weight_decay=p.weight_decay)
    gen = torch.Generator().manual_seed(ctx.torch_seed("batches"))
    checkpoints = ctx.checkpointer("train", every=p.checkpoint_every)
    start = checkpoints.restore(model, optimiser, gen)
    recent = [tuple(float(v) for v in x) for x in checkpoints.extra.get("recent", [])] if start else []
    progress = ctx.log.progress(p.steps, "steps", every_s=10.0)
    progress.skip(start)
    ctx.log(f"training on {len(rows)} (sample, instruction) pairs of {len({r['object_row'] for r in rows})} "
            f"objects, {sum(x.numel() for x in model.parameters()) / 1e6:.2f} M parameters, {p.steps} steps")
    by_object: dict[int, list[int]] = {}
    for i, r in enumerate(rows):
        by_object.setdefault(r["object_row"], []).append(i)
    model.train()
    t0 = time.perf_counter()
    for step in range(start, p.steps):
        for group in optimiser.param_groups:
            group["lr"] = learning_rate(p, step)
        o, idx = draw(by_object, p, gen)
        xyz, normals = augment(objects, o, p, gen)
        inputs = batch(objects, embeddings, [rows[i] for i in idx], xyz=xyz, repeats=p.per_object)
        inputs["normals"] = normals
        inputs = perturb_sentence(drop_tokens(inputs, p.token_dropout, gen), p.sentence_noise, gen)
        P = xyz.shape[1]
        query = torch.rand(len(idx), P, generator=gen).argsort(1)[:, :min(p.train_points, P)]  # (B, S)
        truth = torch.gather(torch.from_numpy(gt[idx]), 1, query)
        loss, focal, dice = affordance_loss(model(**inputs, query=query, repeats=p.per_object), truth, p.focal_alpha,
                                            p.focal_gamma, p.dice_weight)
        optimiser.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        optimiser.step()
        recent = (recent + [(loss.item(), focal.item(), dice.item())])[-WINDOW:]
        if checkpoints.due(step + 1) and step + 1 < p.steps:
            checkpoints.save(step + 1, model, optimiser, gen, extra={"recent": [list(x) for x in recent]})
        if (step + 1) % max(1, p.steps // 10) == 0:
            mean = np.mean(recent, 0)
            ctx.log(f"step {step + 1}: loss {mean[0]:.4f} (focal {mean[1]:.4f}, dice {mean[2]:.4f})")
        progress.advance()
    seconds = time.perf_counter() - t0
    mean = np.mean(recent, 0) if recent else np.full(3, np.nan)
    ctx.timings.update(train_seconds=seconds, train_steps_run=p.steps - start,
                       train_steps_per_s=(p.steps - start) / max(seconds, 1e-9), train_resumed_from_step=start)
    stats = {}
    if recent:
        stats.update(train_loss_final=float(mean[0]), train_focal_final=float(mean[1]), train_dice_final=float(mean[2]))
    return model, stats


@torch.no_grad()
def predict(model, objects, embeddings, rows: list[dict], batch_size: int, votes: int, log=None) -> np.ndarray:
    """(len(rows), P) float32 probabilities, each the mean over `votes` turns of its object about +z."""
    model.eval()
    out = np.zeros((len(rows), objects.xyz.shape[1]), np.float32)
    progress = log.progress(len(rows), "maps") if log else None
    for start in range(0, len(rows), batch_size):
        chunk = rows[start:start + batch_size]
        out[start:start + len(chunk)] = voted_probabilities(model, batch(objects, embeddings, chunk), votes).numpy()
        if progress:
            progress.advance(len(chunk))
    return out
