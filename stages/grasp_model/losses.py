"""The training objective of AffordGrasp's DAM (supplementary §12, eqs. 24–30), lengths in cm.

    L = L_recon + λ3 L_consist + λ4 L_cmap + λ5 L_penetr,   L_recon = λ1 L_param + λ2 L_mesh

L_mesh compares the hands' corresponding surface points (every hand layer samples the same points of
every pose), where FastGrasp's eq. 25 takes the chamfer distance: measured on the autoencoder, chamfer
at weight 1 (cm²) ended with hands 10 cm off, and at the weight it had here (10⁻⁴) it was idle.

d_pred(p), d_gt(p): distance of object point p to the generated / data hand's surface points.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch

CM = 100.0   # metres → cm


@dataclass(frozen=True)
class LossWeights:
    param: float      # λ1
    mesh: float       # λ2
    consist: float    # λ3
    cmap: float       # λ4
    penetr: float     # λ5
    contact_m: float  # τ

    @classmethod
    def from_params(cls, p) -> "LossWeights":
        return cls(p.param_weight, p.mesh_weight, p.consist_weight, p.cmap_weight, p.penetr_weight, p.contact_m)


def squared_distances(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """(B, Na, 3), (B, Nb, 3) → (B, Na, Nb) as |a|² + |b|² − 2 a·b: one batched matrix product."""
    d2 = (a * a).sum(-1)[..., None] + (b * b).sum(-1)[:, None] - 2 * a @ b.transpose(1, 2)
    return d2.clamp_min(0)


def nearest(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """(B, Na, 3) each point's nearest point of b, (B, Na, 3), with a gradient only through the two points:
    the pair is found without one (the min's gradient is the chosen pair's anyway), which spares the
    backward pass the (B, Na, Nb) matrix that dominated a training step."""
    with torch.no_grad():
        index = squared_distances(a, b).argmin(2)                           # (B, Na)
    return torch.gather(b, 1, index[..., None].expand(-1, -1, 3))


def mesh_distance(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """L_mesh per item: (B, H, 3), (B, H, 3) corresponding hand points, metres → (B,) mean distance, cm."""
    return ((a - b) * CM).norm(dim=-1).mean(1)


def param_loss(pred: torch.Tensor, gt: torch.Tensor) -> torch.Tensor:
    """Eq. 26 per item: MSE of standardised hand parameters (B, D) → (B,)."""
    return ((pred - gt) ** 2).mean(1)


def to_hand(object_points: torch.Tensor, hand_points: torch.Tensor) -> torch.Tensor:
    """d(p): (B, N, 3) object points, (B, H, 3) hand points → (B, N) metres to the nearest hand point."""
    return (object_points - nearest(object_points, hand_points)).norm(dim=-1)


def consistency(d_pred: torch.Tensor, d_gt: torch.Tensor, tau: float, lambda_c: float = 1.0) -> torch.Tensor:
    """Eq. 27: −λc Σ I[d_pred < τ] I[d_gt < τ] / Σ I[d_gt < τ] over the batch. The indicator of the
    generated hand is exact in value; its gradient is a sigmoid's of width τ/4 (straight-through), so
    the loss can pull object points into contact."""
    soft = torch.sigmoid((tau - d_pred) / (0.25 * tau))
    pred = (d_pred < tau).float() + soft - soft.detach()
    gt = (d_gt < tau).float()
    return -lambda_c * (pred * gt).sum() / gt.sum().clamp_min(1.0)


def contact_map(d_pred: torch.Tensor, d_gt: torch.Tensor, tau: float) -> torch.Tensor:
    """Eq. 28 with one contact frame (T = 1), the data grasp's contact mask M_c = I[d_gt < τ]: the
    mean distance (cm) of those object points to the generated hand, averaged over items that have contacts."""
    mask = (d_gt < tau).float()                                             # (B, N)
    has = mask.sum(1) > 0
    per_item = (mask * d_pred * CM).sum(1) / mask.sum(1).clamp_min(1.0)
    return per_item[has].mean() if has.any() else d_pred.sum() * 0


def penetration(depth: torch.Tensor) -> torch.Tensor:
    """Eq. 29: (1/B) Σ_i Σ_p I[p inside the hand] · depth(p); depth (B, N) metres, 0 outside → cm."""
    return (depth * CM).sum(1).mean()


def dam_objective(w: LossWeights, pred_std, gt_std, pred_points, gt_points, object_points,
                  depth) -> dict[str, torch.Tensor]:
    """Eq. 30 for a batch; every term (a scalar) and the total."""
    d_pred, d_gt = to_hand(object_points, pred_points), to_hand(object_points, gt_points)
    terms = {"param": param_loss(pred_std, gt_std).mean(), "mesh": mesh_distance(pred_points, gt_points).mean(),
             "consist": consistency(d_pred, d_gt, w.contact_m), "cmap": contact_map(d_pred, d_gt, w.contact_m),
             "penetr": penetration(depth)}
    terms["total"] = (w.param * terms["param"] + w.mesh * terms["mesh"] + w.consist * terms["consist"]
                      + w.cmap * terms["cmap"] + w.penetr * terms["penetr"])
    return terms
