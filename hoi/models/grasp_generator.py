"""AffordGrasp's grasp generator (supplementary §8, §12; FastGrasp's autoencoder and latent DDPM).

    h_p ──FK──► h_v ──Encoder──► z ──Decoder──► h_p                  hand autoencoder (eqs. 24–26)
    z_t = √ᾱ_t z + √(1 − ᾱ_t) ε,   ε_θ(z_t, f, t) ≈ ε                latent DDPM, ε-prediction
    ĥ_z = (z_t − √(1 − ᾱ_t) ε_θ(z_t, f, t)) / √ᾱ_t                  the one-step estimate (eq. 21)
    h_p = Decoder(DAM(ĥ_z, f))                                        (eq. 22)
    ĥ_z ← ĥ_z − s ∇E / |∇E|,  E a physical cost of Decoder(ĥ_z)      energy guidance while sampling (ours)

f, the condition: the object's points with the instruction's per-point affordance map (`ObjectText`
tokens, one per point) and the instruction's MiniLM tokens; the denoiser reads their pooled summary
(and, with `denoiser_attention`, attends to the tokens once, after its first block), the DAM attends to
the tokens. Latents are standardised (zero mean, unit variance over the training set) before diffusion.
Lengths inside the networks are in decimetres (a hand spans about 2).
"""
from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np
import torch
from torch import nn

DECIMETRES = 10.0   # metres → the networks' length unit


@dataclass(frozen=True)
class GeneratorConfig:
    param_dim: int            # the hand model's parameter vector (hoi.hand_layers)
    hand_points: int          # surface points the encoder reads
    latent_dim: int = 64      # z
    width: int = 256          # hidden width of the MLPs
    cond_dim: int = 128       # condition tokens
    dam_heads: int = 4        # cross-attention heads of the DAM; 0: no DAM (the decoder reads ĥ_z)
    dam_queries: int = 4      # query tokens the DAM makes from ĥ_z
    use_map: bool = True      # the affordance map is a channel of the object tokens
    use_text: bool = True     # the instruction's tokens are in f
    map_pool: bool = False    # the pooled f also holds the affordance-weighted mean of the object tokens
    denoiser_attention: bool = False   # the denoiser also cross-attends to f's tokens, after its first block
    text_dim: int = 384
    timesteps: int = 1000
    beta_start: float = 1e-4
    beta_end: float = 0.02

    def to_json(self) -> dict:
        return asdict(self)


def mlp(*sizes: int) -> nn.Sequential:
    layers = []
    for a, b in zip(sizes[:-1], sizes[1:]):
        layers += [nn.Linear(a, b), nn.SiLU()]
    return nn.Sequential(*layers[:-1])


# --- the hand autoencoder (FastGrasp: the hand's points → z → MLP → hand parameters) -----------------
class HandEncoder(nn.Module):
    """An MLP over the hand's surface points in their fixed order (every hand layer samples the same
    surface points of every pose). FastGrasp max-pools a PointNet; here that learnt several times
    slower (keypoint error after 300 steps: 10 cm max-pooled, 4.6 cm flattened)."""

    def __init__(self, hand_points: int, latent_dim: int, width: int):
        super().__init__()
        self.net = mlp(3 * hand_points, 2 * width, width, latent_dim)

    def forward(self, hand_points: torch.Tensor) -> torch.Tensor:
        """(B, H, 3) metres, object frame → z (B, latent_dim)."""
        return self.net((hand_points * DECIMETRES).flatten(1))


class HandDecoder(nn.Module):
    def __init__(self, latent_dim: int, width: int, param_dim: int):
        super().__init__()
        self.net = mlp(latent_dim, width, width, width, param_dim)

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        """z (B, latent_dim) → standardised hand parameters (B, param_dim)."""
        return self.net(z)


# --- the condition f -------------------------------------------------------------------------------
@dataclass
class Condition:
    """f for a batch of B: tokens the DAM attends to and the pooled vector the denoiser reads."""
    tokens: torch.Tensor      # (B, N + T, cond_dim): one per object point, then the text tokens
    pad: torch.Tensor         # (B, N + T) True where there is no token
    pooled: torch.Tensor      # (B, pooled_dim): object max-pool (⊕ affordance-weighted mean) ⊕ sentence

    def twice(self) -> Condition:
        """The batch stacked on itself (2B): guidance's conditional and unconditional halves."""
        return Condition(torch.cat([self.tokens] * 2), torch.cat([self.pad] * 2), torch.cat([self.pooled] * 2))


class ObjectText(nn.Module):
    """Object points (xyz, normal, affordance probability) → per-point tokens; instruction tokens →
    projected tokens; sentence → projected vector."""

    def __init__(self, config: GeneratorConfig):
        super().__init__()
        self.use_map, self.use_text, self.map_pool = config.use_map, config.use_text, config.map_pool
        d = config.cond_dim
        self.point = mlp(7, 64, d, d)
        self.text = nn.Linear(config.text_dim, d)
        self.sentence = nn.Linear(config.text_dim, d)

    def forward(self, points, normals, affordance, tokens, token_mask, sentence) -> Condition:
        """points, normals (B, N, 3) metres, object frame; affordance (B, N) in [0, 1]; tokens (B, T, 384),
        token_mask (B, T) True where a token is; sentence (B, 384)."""
        affordance = affordance if self.use_map else torch.zeros_like(affordance)
        per_point = self.point(torch.cat([points * DECIMETRES, normals, affordance[..., None]], -1))  # (B, N, d)
        text = self.text(tokens)                                                    # (B, T, d)
        text_pad = ~token_mask
        sentence = self.sentence(sentence)                                          # (B, d)
        if not self.use_text:
            text, sentence = torch.zeros_like(text), torch.zeros_like(sentence)
            text_pad = torch.ones_like(text_pad)
        object_pad = torch.zeros(per_point.shape[:2], dtype=torch.bool, device=per_point.device)
        pooled = [per_point.max(dim=1).values]                                       # (B, d)
        if self.map_pool:   # what the points the map lights look like, not only the whole object
            weights = affordance.clamp_min(0) + 1e-6                                 # (B, N); an empty map: the mean
            pooled.append((weights[..., None] * per_point).sum(1) / weights.sum(1)[:, None])
        return Condition(torch.cat([per_point, text], 1), torch.cat([object_pad, text_pad], 1),
                         torch.cat([*pooled, sentence], -1))


def frame_origin(points: torch.Tensor, affordance: torch.Tensor, centre: str) -> torch.Tensor:
    """Where the generator's frame has its origin, (B, 3) in the object frame: the affordance map's
    weighted centroid ("affordance": the hand is learnt relative to the region it should touch, so a
    part's position on an unseen object is read from the map, not guessed from the shape), else the
    object's own origin ("object"). points (B, N, 3), affordance (B, N) in [0, 1]."""
    if centre == "object":
        return torch.zeros(len(points), 3, dtype=points.dtype, device=points.device)
    weights = affordance.clamp_min(0) + 1e-6                                    # an empty map: the mean
    return (weights[..., None] * points).sum(1) / weights.sum(1)[:, None]


# --- the latent DDPM --------------------------------------------------------------------------------
@dataclass(frozen=True)
class EnergyGuidance:
    """While sampling, each DDIM step moves the clean estimate ĥ_z a step of length `step` (standardised
    latent units) down the gradient of `energy`, a physical cost of the hand it decodes to (penetration,
    fingers away from the region to touch); an estimate that costs nothing has no gradient and stays."""
    energy: Callable[[torch.Tensor], torch.Tensor]   # ĥ_z (B, L) → (B,)
    step: float

    def __call__(self, z0: torch.Tensor) -> torch.Tensor:
        with torch.enable_grad():
            z0 = z0.detach().requires_grad_()
            (grad,) = torch.autograd.grad(self.energy(z0).sum(), z0)
        return (z0 - self.step * grad / grad.norm(dim=1, keepdim=True).clamp_min(1e-12)).detach()


class NoiseSchedule:
    """Linear β from beta_start to beta_end over T steps; ᾱ_t = Π_{s ≤ t} (1 − β_s), t = 0 … T − 1."""

    def __init__(self, timesteps: int, beta_start: float, beta_end: float):
        self.timesteps = timesteps
        betas = torch.linspace(beta_start, beta_end, timesteps, dtype=torch.float64)
        self.alpha_bar = torch.cumprod(1 - betas, 0).float()                       # (T,)

    def noised(self, z0: torch.Tensor, t: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        """z_t = √ᾱ_t z_0 + √(1 − ᾱ_t) ε; z0, noise (B, L); t (B,) long."""
        a = self.alpha_bar[t][:, None]
        return a.sqrt() * z0 + (1 - a).sqrt() * noise

    def clean_estimate(self, z_t: torch.Tensor, t: torch.Tensor, eps: torch.Tensor) -> torch.Tensor:
        """Eq. 21: ĥ_z = (z_t − √(1 − ᾱ_t) ε_θ) / √ᾱ_t."""
        a = self.alpha_bar[t][:, None]
        return (z_t - (1 - a).sqrt() * eps) / a.sqrt()

    def ddim_timesteps(self, steps: int) -> list[int]:
        """The schedule's own timesteps DDIM visits, from T − 1 down to 0 (integers the denoiser was
        trained on; FastGrasp's code passes i / 1000 instead)."""
        return sorted({int(round(t)) for t in np.linspace(self.timesteps - 1, 0, steps)}, reverse=True)


def timestep_embedding(t: torch.Tensor, dim: int) -> torch.Tensor:
    """Sinusoidal embedding of integer timesteps (B,) → (B, dim)."""
    half = dim // 2
    freqs = torch.exp(-math.log(10000.0) * torch.arange(half, dtype=torch.float32, device=t.device) / half)
    angles = t.float()[:, None] * freqs[None]
    return torch.cat([angles.sin(), angles.cos()], -1)


class ResidualBlock(nn.Module):
    def __init__(self, width: int):
        super().__init__()
        self.norm = nn.LayerNorm(width)
        self.net = mlp(width, width, width)

    def forward(self, h: torch.Tensor, context: torch.Tensor) -> torch.Tensor:
        return h + self.net(self.norm(h) + context)


class TokenAttention(nn.Module):
    """A residual cross-attention from the denoiser's hidden state h to f's tokens: `queries` vectors made
    from h attend over the tokens, which are keys and values as they are (the condition encoder that makes
    them is learnt with the denoiser, so they need no projection of their own, and none is paid for per
    block); the attended values return to h through a layer that starts at zero. One head per query: with
    a few queries over hundreds of tokens, splitting heads made the CPU step several times slower."""

    def __init__(self, width: int, token_dim: int, queries: int = 4):
        super().__init__()
        self.queries = queries
        self.norm = nn.LayerNorm(width)
        self.query = nn.Linear(width, queries * token_dim)
        self.out = nn.Linear(queries * token_dim, width)
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)

    def forward(self, h: torch.Tensor, tokens: torch.Tensor, pad: torch.Tensor) -> torch.Tensor:
        """h (B, w); tokens (B, K, d) normalised; pad (B, K) True where a row may not look → h (B, w)."""
        B, K, d = tokens.shape
        q = self.query(self.norm(h)).view(B, self.queries, d)                      # (B, Q, d)
        scores = (q @ tokens.transpose(1, 2)) / math.sqrt(d)                        # (B, Q, K)
        weights = scores.masked_fill(pad[:, None, :], float("-inf")).softmax(-1)
        return h + self.out((weights @ tokens).flatten(1))                          # (B, Q, d) → (B, w)


class Denoiser(nn.Module):
    """ε_θ(z_t, f, t): an MLP over [z_t, embedded t, pooled f], each block re-reading t and f; with
    `denoiser_attention`, the first block's output also cross-attends to f's tokens (one per object point,
    then the instruction's), so that where the hand goes can be read from the points themselves, not only
    from their max-pool. Once, not after every block: each attention cost about 40% of a training step."""

    def __init__(self, config: GeneratorConfig, blocks: int = 3):
        super().__init__()
        w, d = config.width, config.cond_dim
        self.time_dim = 128
        self.inp = nn.Linear(config.latent_dim, w)
        pooled_dim = (3 if config.map_pool else 2) * d
        self.context = mlp(self.time_dim + pooled_dim, w, w)
        self.blocks = nn.ModuleList(ResidualBlock(w) for _ in range(blocks))
        self.out = nn.Sequential(nn.LayerNorm(w), nn.Linear(w, config.latent_dim))
        self.null_condition = nn.Parameter(torch.zeros(pooled_dim))   # f dropped (guidance's ε_u)
        self.attention = None
        if config.denoiser_attention:
            self.token_norm = nn.LayerNorm(d)
            self.null_token = nn.Parameter(torch.zeros(d))   # always there to attend to: all of a dropped row's f
            self.attention = TokenAttention(w, d)

    def forward(self, z_t: torch.Tensor, t: torch.Tensor, condition: Condition,
                drop: torch.Tensor | None = None) -> torch.Tensor:
        """z_t (B, L), t (B,) long, f for B; drop (B,) bool: rows whose f is replaced by the null condition
        (condition dropout in training, guidance's ε_u at sampling) → ε (B, L)."""
        pooled = condition.pooled
        if drop is not None:
            pooled = torch.where(drop[:, None], self.null_condition.expand_as(pooled), pooled)
        context = self.context(torch.cat([timestep_embedding(t, self.time_dim), pooled], -1))
        h = self.inp(z_t)
        tokens, pad = self.attended_tokens(condition, drop) if self.attention is not None else (None, None)
        for i, block in enumerate(self.blocks):
            h = block(h, context)
            if i == 0 and self.attention is not None:
                h = self.attention(h, tokens, pad)
        return self.out(h)

    def attended_tokens(self, condition: Condition, drop: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor]:
        """The null token, then f's normalised tokens: (B, 1 + N + T, d), and the padding (B, 1 + N + T) that
        also hides every token but the null one from a dropped row."""
        B = len(condition.tokens)
        tokens = torch.cat([self.null_token.expand(B, 1, -1), self.token_norm(condition.tokens)], 1)
        hidden = condition.pad if drop is None else condition.pad | drop[:, None]
        return tokens, torch.cat([torch.zeros(B, 1, dtype=torch.bool, device=hidden.device), hidden], 1)

    @staticmethod
    def drop_mask(batch: int, rate: float, generator=None) -> torch.Tensor:
        """Training's condition dropout: each row's f dropped with probability `rate` (B,) bool, so that the
        unconditional ε_u that classifier-free guidance needs is learnt."""
        return torch.rand(batch, generator=generator) < rate


class DistributionAdjustment(nn.Module):
    """The DAM (eq. 22): query tokens made from ĥ_z cross-attend to f's tokens; a residual update of
    ĥ_z (its last layer starts at zero, so an untrained DAM passes ĥ_z through)."""

    def __init__(self, config: GeneratorConfig):
        super().__init__()
        d, q = config.cond_dim, config.dam_queries
        self.queries = q
        self.query = nn.Linear(config.latent_dim, q * d)
        self.norm = nn.LayerNorm(d)
        self.attention = nn.MultiheadAttention(d, config.dam_heads, batch_first=True)
        self.update = mlp(q * d + config.latent_dim, config.width, config.latent_dim)
        nn.init.zeros_(self.update[-1].weight)
        nn.init.zeros_(self.update[-1].bias)

    def forward(self, z_hat: torch.Tensor, condition: Condition) -> torch.Tensor:
        """ĥ_z (B, L) → adjusted z (B, L)."""
        B = len(z_hat)
        q = self.query(z_hat).view(B, self.queries, -1)                             # (B, Q, d)
        keys = self.norm(condition.tokens)
        attended = self.attention(q, keys, keys, key_padding_mask=condition.pad, need_weights=False)[0]  # (B, Q, d)
        return z_hat + self.update(torch.cat([attended.flatten(1), z_hat], -1))


class GraspGenerator(nn.Module):
    def __init__(self, config: GeneratorConfig):
        super().__init__()
        self.config = config
        self.encoder = HandEncoder(config.hand_points, config.latent_dim, config.width)
        self.decoder = HandDecoder(config.latent_dim, config.width, config.param_dim)
        self.condition = ObjectText(config)
        self.denoiser = Denoiser(config)
        self.dam = DistributionAdjustment(config) if config.dam_heads else None
        self.schedule = NoiseSchedule(config.timesteps, config.beta_start, config.beta_end)
        # training-set statistics: standardised hand parameters and latents
        for name, size in (("param_mean", config.param_dim), ("param_std", config.param_dim),
                           ("latent_mean", config.latent_dim), ("latent_std", config.latent_dim)):
            self.register_buffer(name, torch.zeros(size) if "mean" in name else torch.ones(size))

    def encode(self, hand_points: torch.Tensor) -> torch.Tensor:
        """(B, H, 3) → standardised latent (B, L)."""
        return (self.encoder(hand_points) - self.latent_mean) / self.latent_std

    def decode(self, z: torch.Tensor) -> torch.Tensor:
        """Standardised latent (B, L) → hand parameters (B, param_dim) in their own units."""
        return self.decoder(z * self.latent_std + self.latent_mean) * self.param_std + self.param_mean

    def adjust(self, z_hat: torch.Tensor, condition: Condition) -> torch.Tensor:
        return self.dam(z_hat, condition) if self.dam is not None else z_hat

    def guided_noise(self, z_t: torch.Tensor, t: int, condition: Condition, guidance: float) -> torch.Tensor:
        """Classifier-free guidance: ε = ε_c + w (ε_c − ε_u); w = 0 is the conditional model alone."""
        steps = torch.full((len(z_t),), t, dtype=torch.long, device=z_t.device)
        if guidance == 0:
            return self.denoiser(z_t, steps, condition)
        drop = torch.arange(2 * len(z_t), device=z_t.device) >= len(z_t)                 # the second half: ε_u
        both = self.denoiser(torch.cat([z_t, z_t]), torch.cat([steps, steps]), condition.twice(), drop)
        conditional, unconditional = both.chunk(2)
        return conditional + guidance * (conditional - unconditional)

    @torch.no_grad()
    def sample(self, condition: Condition, steps: int, guidance: float, generator=None,
               adjust: bool = True, guides: tuple[EnergyGuidance, ...] = ()) -> torch.Tensor:
        """DDIM (η = 0) from z_T ~ N(0, I) over `steps` of the schedule's timesteps (each estimate ĥ_z
        moved by `guides` in turn, ε made to agree with it), then the DAM (`adjust`; False: the decoder
        reads DDIM's estimate, the no-DAM ablation of the same weights) and the decoder: hand parameters
        (B, param_dim)."""
        device = condition.pooled.device
        z = torch.randn(len(condition.pooled), self.config.latent_dim, generator=generator).to(device)
        timesteps = self.schedule.ddim_timesteps(steps)
        alpha_bar = self.schedule.alpha_bar.to(device)
        for i, t in enumerate(timesteps):
            eps = self.guided_noise(z, t, condition, guidance)
            z0 = (z - (1 - alpha_bar[t]).sqrt() * eps) / alpha_bar[t].sqrt()
            for guide in guides:
                z0 = guide(z0)
            if guides:
                eps = (z - alpha_bar[t].sqrt() * z0) / (1 - alpha_bar[t]).sqrt()
            a_prev = alpha_bar[timesteps[i + 1]] if i + 1 < len(timesteps) else torch.tensor(1.0)
            z = a_prev.sqrt() * z0 + (1 - a_prev).sqrt() * eps
        return self.decode(self.adjust(z, condition) if adjust else z)
