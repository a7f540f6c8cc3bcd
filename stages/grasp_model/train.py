"""Training in three phases, each checkpointed (a killed run resumes where it stopped, to the same
weights): the hand autoencoder (L_recon), the latent DDPM with condition dropout (ε-MSE), the DAM
(eq. 30, through the frozen decoder and the hand's kinematics)."""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import torch

from hoi.models.grasp_generator import GeneratorConfig, GraspGenerator, frame_origin
from hoi.objects.upright import random_rotations
from stages.grasp_model.losses import LossWeights, dam_objective, mesh_distance, param_loss

WINDOW = 50   # a phase's *_final figures: the mean over its last WINDOW steps


@dataclass
class Batch:
    params: torch.Tensor      # (B, D) data grasps in the generator's frame (turned and moved with the object)
    points: torch.Tensor      # (B, N, 3) object points in the generator's frame
    normals: torch.Tensor     # (B, N, 3)
    maps: torch.Tensor        # (B, N) the instruction's affordance map
    tokens: torch.Tensor      # (B, T, 384)
    token_mask: torch.Tensor  # (B, T)
    sentence: torch.Tensor    # (B, 384)


class Sampler:
    """Training pairs (a train-split grasp, one of its seen-phrasing instructions), drawn uniformly,
    each object turned with its grasp by a random yaw (`rotation`), then both moved to the generator's
    frame (`centre`, hoi.models.grasp_generator.frame_origin)."""

    def __init__(self, objects, grasps, instructions, layer, rotation: str, centre: str):
        index = {s: i for i, s in enumerate(grasps.sample_ids)}
        self.pairs = np.array([(index[r["sample_id"]], k) for k, r in enumerate(instructions.rows)
                               if r["split"] == "train" and r["phrasing"] == "seen" and r["sample_id"] in index
                               and grasps.split[index[r["sample_id"]]] == "train"
                               and grasps.label[index[r["sample_id"]]] == r["label"]], dtype=np.int64).reshape(-1, 2)
        self.objects, self.grasps, self.instructions, self.layer = objects, grasps, instructions, layer
        self.rotation, self.centre = rotation, centre
        self.points = torch.from_numpy(objects.points[:, objects.subset])
        self.normals = torch.from_numpy(objects.normals[:, objects.subset])
        self.params = torch.from_numpy(grasps.params)

    def __len__(self):
        return len(self.pairs)

    def draw(self, size: int, gen: torch.Generator) -> Batch:
        pick = self.pairs[torch.randint(len(self.pairs), (size,), generator=gen).numpy()]
        grasp, rows = pick[:, 0], [self.instructions.rows[k] for k in pick[:, 1]]
        o = torch.from_numpy(self.grasps.object_row[grasp])
        turn = random_rotations(size, self.rotation, gen)                            # (B, 3, 3)
        text = np.array([r["text_row"] for r in rows])
        points = self.points[o] @ turn.transpose(1, 2)
        maps = torch.from_numpy(self.instructions.maps[[r["map_row"] for r in rows]])
        origin = frame_origin(points, maps, self.centre)                             # (B, 3)
        params = self.layer.translate(self.layer.rotate(self.params[grasp], turn), -origin)
        return Batch(params, points - origin[:, None], self.normals[o] @ turn.transpose(1, 2), maps,
                     torch.from_numpy(self.instructions.tokens[text].astype(np.float32)),
                     torch.from_numpy(self.instructions.token_mask[text]),
                     torch.from_numpy(self.instructions.sentence[text]))


def build(p, param_dim: int) -> GraspGenerator:
    return GraspGenerator(GeneratorConfig(param_dim, p.hand_points, p.latent_dim, p.width, p.cond_dim, p.dam_heads,
                                          use_map=p.use_map, use_text=p.use_text, map_pool=p.map_pool,
                                          denoiser_attention=p.denoiser_attention))


def learning_rate(peak: float, steps: int, step: int) -> float:
    warmup = max(1, int(0.05 * steps))
    if step < warmup:
        return peak * (step + 1) / warmup
    t = (step - warmup) / max(1, steps - warmup)
    return peak * (0.02 + 0.98 * 0.5 * (1 + math.cos(math.pi * t)))


def train(ctx, sampler: Sampler, layer) -> tuple[GraspGenerator, dict]:
    """All three phases; returns the model and the figures of its training."""
    p = ctx.params
    torch.manual_seed(ctx.torch_seed("init"))
    model = build(p, layer.param_dim)
    ctx.log(f"training on {len(sampler)} (grasp, instruction) pairs of {len(set(sampler.pairs[:, 0]))} grasps; "
            f"{sum(x.numel() for x in model.parameters()) / 1e6:.2f} M parameters")
    set_param_stats(model, sampler, torch.Generator().manual_seed(ctx.torch_seed("param-stats")))
    weights = LossWeights.from_params(p)
    stats = {}

    def autoencoder_step(gen):
        with torch.no_grad():
            spread = p.autoencoder_jitter * model.param_std
            params = jittered(layer, sampler.draw(p.batch_size, gen).params, spread, gen)
            gt = layer(params)
        pred_std = model.decoder(model.encoder(gt.points))
        pred = layer(pred_std * model.param_std + model.param_mean)
        terms = {"param": param_loss(pred_std, standardised(model, params)).mean(),
                 "mesh": mesh_distance(pred.points, gt.points).mean()}
        return weights.param * terms["param"] + weights.mesh * terms["mesh"], terms

    stats |= phase(ctx, "autoencoder", p.autoencoder_steps, model, [model.encoder, model.decoder], autoencoder_step)
    set_latent_stats(model, sampler, layer, torch.Generator().manual_seed(ctx.torch_seed("latent-stats")))

    def diffusion_step(gen):
        batch = sampler.draw(p.batch_size, gen)
        with torch.no_grad():
            z0 = model.encode(layer(batch.params).points)
        condition = model.condition(batch.points, batch.normals, batch.maps, batch.tokens, batch.token_mask,
                                    batch.sentence)
        t = torch.randint(model.config.timesteps, (len(z0),), generator=gen)
        noise = torch.randn(z0.shape, generator=gen)
        drop = model.denoiser.drop_mask(len(z0), p.condition_dropout, gen)
        loss = ((model.denoiser(model.schedule.noised(z0, t, noise), t, condition, drop) - noise) ** 2).mean()
        return loss, {"eps_mse": loss}

    stats |= phase(ctx, "diffusion", p.diffusion_steps, model, [model.condition, model.denoiser], diffusion_step)
    if model.dam is None:
        return model, stats

    def dam_step(gen):
        batch = sampler.draw(p.batch_size, gen)
        with torch.no_grad():
            gt = layer(batch.params)
            z0 = model.encode(gt.points)
            condition = model.condition(batch.points, batch.normals, batch.maps, batch.tokens, batch.token_mask,
                                        batch.sentence)
            t = torch.randint(p.dam_max_t, (len(z0),), generator=gen)
            z_t = model.schedule.noised(z0, t, torch.randn(z0.shape, generator=gen))
            z_hat = model.schedule.clean_estimate(z_t, t, model.denoiser(z_t, t, condition))   # eq. 21
        z = model.dam(z_hat, condition)                                                            # eq. 22
        pred_std = model.decoder(z * model.latent_std + model.latent_mean)
        pred = layer(pred_std * model.param_std + model.param_mean)                                # eq. 23
        terms = dam_objective(weights, pred_std, standardised(model, batch.params), pred.points, gt.points,
                              batch.points, layer.penetration_depth(batch.points, pred))
        return terms["total"], terms

    stats |= phase(ctx, "dam", p.dam_steps, model, [model.dam], dam_step)
    return model, stats


def jittered(layer, params: torch.Tensor, spread: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
    """Hands near the given ones: parameters moved by N(0, spread²) (spread (D,)), read back through the
    layer so that the joints stay within their limits and the rotation stays a rotation."""
    if not bool((spread > 0).any()):
        return params
    hand = layer(params + spread * torch.randn(params.shape, generator=gen))
    return layer.params_from_hand(hand.trans, hand.rot, hand.q)


def standardised(model: GraspGenerator, params: torch.Tensor) -> torch.Tensor:
    return (params - model.param_mean) / model.param_std


def set_param_stats(model: GraspGenerator, sampler: Sampler, gen, draws: int = 8) -> None:
    """Mean and spread of the hand parameters over the training pairs, each in a few random yaws."""
    params = torch.cat([sampler.draw(min(len(sampler), 4096), gen).params for _ in range(draws)])
    model.param_mean.copy_(params.mean(0))
    model.param_std.copy_(params.std(0).clamp_min(1e-3))


@torch.no_grad()
def set_latent_stats(model: GraspGenerator, sampler: Sampler, layer, gen, draws: int = 4) -> None:
    z = torch.cat([model.encoder(layer(sampler.draw(min(len(sampler), 2048), gen).params).points)
                   for _ in range(draws)])
    model.latent_mean.copy_(z.mean(0))
    model.latent_std.copy_(z.std(0).clamp_min(1e-3))


def phase(ctx, name: str, steps: int, model: GraspGenerator, modules: list, step_fn) -> dict:
    """Train `modules` (the rest of the model frozen) for `steps`, resuming from the phase's newest
    checkpoint; the last step's checkpoint marks the phase done. Returns {name_<term>_final}."""
    p = ctx.params
    parameters = [x for m in modules for x in m.parameters()]
    for x in model.parameters():
        x.requires_grad_(False)
    for x in parameters:
        x.requires_grad_(True)
    optimiser = torch.optim.AdamW(parameters, lr=p.lr, weight_decay=1e-4)
    gen = torch.Generator().manual_seed(ctx.torch_seed(name))
    checkpoints = ctx.checkpointer(name, every=p.checkpoint_every)
    start = checkpoints.restore(model, optimiser, gen)
    recent = checkpoints.extra.get("recent", []) if start else []
    if start < steps:
        ctx.log(f"{name}: {steps} steps" + (f", resuming at step {start}" if start else ""))
    progress = ctx.log.progress(steps, f"{name} steps", every_s=10.0)
    progress.skip(start)
    t0 = time.perf_counter()
    for step in range(start, steps):
        for group in optimiser.param_groups:
            group["lr"] = learning_rate(p.lr, steps, step)
        loss, terms = step_fn(gen)
        optimiser.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(parameters, 1.0)
        optimiser.step()
        recent = (recent + [{k: float(v.detach()) for k, v in terms.items()}])[-WINDOW:]
        if checkpoints.due(step + 1) or step + 1 == steps:
            checkpoints.save(step + 1, model, optimiser, gen, extra={"recent": recent})
        if (step + 1) % max(1, steps // 5) == 0:
            ctx.log(f"{name} step {step + 1}: " + ", ".join(f"{k} {np.mean([r[k] for r in recent]):.4g}"
                                                           for k in recent[-1]))
        progress.advance()
    seconds = time.perf_counter() - t0
    ctx.timings.update({f"{name}_seconds": seconds, f"{name}_resumed_from_step": start,
                        f"{name}_steps_per_s": (steps - start) / max(seconds, 1e-9)})
    for x in model.parameters():
        x.requires_grad_(False)
    return {f"train_{name}_{k}_final": float(np.mean([r[k] for r in recent])) for k in (recent[-1] if recent else {})}
