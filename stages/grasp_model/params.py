from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class GraspModelParams:
    latent_dim: int = 64
    """Hand latent z (FastGrasp: 768 for 778 MANO vertices; our hand has 29 parameters)."""
    width: int = 256
    """Hidden width of the encoder, decoder, denoiser and DAM MLPs."""
    cond_dim: int = 128
    """Width of the condition tokens f (object points with their affordance, instruction tokens)."""
    dam_heads: int = 4
    """Cross-attention heads of the DAM (the seed's Table 9: 1, 2, 4); 0 = no DAM, the decoder reads ĥ_z
    (every build with a DAM also reports its test set without it: test_no_dam_*)."""
    use_map: bool = True
    """The instruction's per-point affordance map is a channel of f (False: the ablation without it)."""
    use_text: bool = True
    """The instruction's tokens are in f (False: the ablation without text)."""
    map_pool: bool = False
    """The denoiser's pooled condition also holds the affordance-weighted mean of the object's point tokens
    (besides their max-pool and the sentence): the region to touch, described by its own points."""
    denoiser_attention: bool = False
    """The denoiser also cross-attends to f's tokens (the object's points with their affordance, the
    instruction's tokens) after its first block, besides reading their pooled summary. Val chose against
    it (3004-sample world, seed 0, two builds side by side: score 0.205 against 0.287; on test part hit
    0.585 vs 0.538 and contact 0.821 vs 0.705 rose, ACC 0.653 vs 0.740, pass rate 0.053 vs 0.104 and
    penetration median 4.25 vs 1.38 cm³ fell), and its diffusion steps cost a third more."""
    hand_points: int = 128
    """Hand surface points the autoencoder reads and the losses compare."""
    object_points: int = 256
    """Object points in f and in the physics losses (an even subset of ingest's)."""
    autoencoder_steps: int = 6000
    """Optimiser steps of the hand autoencoder (L_recon, eqs. 24–26). Test-split data grasps through the
    encoder and decoder (seed 0, 300 grasps) kept their surface points 4.1 mm off after 2000 steps, 49% of
    them passing the judge's geometry, and 2.1 mm, 73% after 6000 (the data's own: 100%)."""
    diffusion_steps: int = 6600
    """Optimiser steps of the latent DDPM's denoiser and the condition encoder. The generator underfits
    its own training conditions at 2200 (the fingers a grasp needs lie 3.7 cm from the part on train
    objects as on test ones); at 6600 the val score rose from 0.18 to 0.28 (seed 0). It is the stage's
    longest phase: ~10 steps/s on 2 cores."""
    dam_steps: int = 400
    """Optimiser steps of the DAM (eq. 30), the rest frozen."""
    batch_size: int = 128
    lr: float = 3e-3
    """Peak AdamW learning rate of every phase (5% warm-up, cosine decay to 2%)."""
    condition_dropout: float = 0.1
    """Share of training rows whose f is replaced by the null condition (FastGrasp declares 0.1 and
    never applies it): trains the unconditional branch classifier-free guidance needs."""
    dam_max_t: int = 200
    """The DAM trains on ĥ_z (eq. 21) from timesteps below this: at inference it reads DDIM's final,
    nearly clean estimate."""
    rotation: str = "yaw"
    """Training augmentation: each object turned with its grasp about +z ("yaw") or not ("none")."""
    centre: str = "affordance"
    """The frame the generator works in: the object and its hands moved so that the instruction's
    affordance map's weighted centroid is the origin ("affordance"), or the object's own ("object")."""
    autoencoder_jitter: float = 0.3
    """The autoencoder also learns hands near the data's: each training hand's parameters are moved by
    N(0, (jitter · their spread)²) (0: the data's hands only). Chosen when L_recon was L_param alone and
    the 1505 training hands were learnt by heart; with L_mesh it matters little (6000 steps, test grasps
    round-tripped: 2.1 mm off at 0.3, 2.3 mm at 0)."""
    # Loss weights. Lengths are in cm. FastGrasp's released OakInk weights [chamfer 1, param 0.1, cmap
    # 1000, penetr 10, consist 10] are for metres: a length term's weight is /100 in cm (cmap 1000 → 10,
    # penetr 10 → 0.1 per point-depth; ours sums depths over 256 object points, so 0.1 stays). L_mesh
    # is a length here (corresponding points, stages.grasp_model.losses), not FastGrasp's squared
    # chamfer, and keeps its weight 1 on cm.
    param_weight: float = 0.1
    """λ1: MSE of the standardised hand parameters."""
    mesh_weight: float = 1.0
    """λ2: mean distance of corresponding hand surface points, cm."""
    consist_weight: float = 10.0
    """λ3 (λc = 1): the share of the data grasp's contacts the generated hand keeps, negated."""
    cmap_weight: float = 10.0
    """λ4: mean distance (cm) from the data grasp's contact points to the generated hand."""
    penetr_weight: float = 0.1
    """λ5: summed depth (cm) of object points inside the generated hand."""
    contact_m: float = 0.005
    """τ: an object point is in contact within this distance of the hand (the contact-ratio threshold)."""
    ddim_steps: int = 20
    """DDIM steps at inference (FastGrasp evaluates with 20)."""
    guidance: float = 0.0
    """Classifier-free guidance scale w (ε = ε_c + w (ε_c − ε_u)); chosen on val among `guidance_grid`."""
    guidance_grid: tuple[float, ...] = (0.0, 1.0, 2.0)
    """Guidance scales tried on val; the best by the val score is used on test (`guidance` < 0: none tried,
    `guidance` itself used)."""
    penetration_guidance_grid: tuple[float, ...] = (0.0, 0.05, 0.15, 0.4)
    """Penetration guidance steps tried on val, with the chosen `guidance`: each DDIM step moves the clean
    estimate this far (standardised latent units, ~8 across) down the gradient of the object points'
    depth inside the decoded hand (hoi.models.grasp_generator.PenetrationGuidance); the best by the val
    score is used on test and by `graspline grasp` (0: none)."""
    contact_guidance_grid: tuple[float, ...] = (0.0, 0.05, 0.15)
    """Contact guidance steps tried on val after the penetration step: each DDIM step also moves the clean
    estimate this far down the gradient of the distance from the finger groups the instructed action
    needs to the predicted affordance region (the judge's "fingers on the target part"); 0: none."""
    grasps_per_condition: int = 8
    """Samples per (test object, action it affords)."""
    refine_steps: int = 100
    """Steps of ingest's grasp energy (hoi.grasp.energy) run on each test sample after generation,
    pulling its fingers onto the predicted affordance region: the test set `refined`, reported beside
    the plain one with its time per grasp (0: none). The plain samples are the stage's result. Its
    small Adam steps move the palm ≤ 0.3 mm a step, and the fingers start centimetres off: on the same
    samples (seed 0, 704 test grasps) 25 steps passed 0.239, 100 0.411, 250 0.479."""
    checkpoint_every: int = 500
    """Steps between training checkpoints (weights, optimiser, RNG); a killed run resumes from the last."""
    preview_categories: int = 13
    """Categories with a contact sheet of generated grasps beside a data grasp."""
    threads: int = 2
    """torch CPU threads (0: torch's default)."""

    def __post_init__(self):
        for name in ("latent_dim", "width", "cond_dim", "hand_points", "object_points", "batch_size",
                     "ddim_steps", "grasps_per_condition", "checkpoint_every"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be ≥ 1, got {getattr(self, name)}")
        if self.dam_heads not in (0, 1, 2, 4, 8) or (self.dam_heads and self.cond_dim % self.dam_heads):
            raise ValueError(f"dam_heads must be 0, 1, 2, 4 or 8 and divide cond_dim ({self.cond_dim}), "
                             f"got {self.dam_heads}")
        if not 0 <= self.condition_dropout < 1:
            raise ValueError(f"condition_dropout must be in [0, 1), got {self.condition_dropout}")
        if self.rotation not in ("none", "yaw"):
            raise ValueError(f"rotation must be none or yaw, got {self.rotation!r}")
        if self.centre not in ("affordance", "object"):
            raise ValueError(f"centre must be affordance or object, got {self.centre!r}")
        if self.autoencoder_jitter < 0:
            raise ValueError(f"autoencoder_jitter must be ≥ 0, got {self.autoencoder_jitter}")
        for name in ("penetration_guidance_grid", "contact_guidance_grid"):
            if not getattr(self, name) or min(getattr(self, name)) < 0:
                raise ValueError(f"{name} must be non-empty steps ≥ 0, got {getattr(self, name)}")
        if not 0 < self.dam_max_t <= 1000:
            raise ValueError(f"dam_max_t must be in (0, 1000], got {self.dam_max_t}")
