from __future__ import annotations

from dataclasses import dataclass

RULES = ("sigma", "fixed", "all")


@dataclass(frozen=True)
class PseudoLabelParams:
    reviews: str = "reviews/pseudo_label"
    """Folder of annotators' verdict files `round-<k>.csv` (relative to the repository); an external input."""
    num_points: int = 1024
    """Points of the joint hand–object cloud after farthest point sampling (the paper: 4096)."""
    groups: int = 64
    """Point-BERT groups: FPS centres of the cloud, one token each."""
    group_size: int = 16
    """Nearest neighbours per group."""
    token_hidden: int = 16
    """Mini-PointNet width: channels in→h→2h, then 4h→4h→width (Point-BERT: h = 128)."""
    width: int = 96
    """Transformer width (Point-BERT: 384)."""
    depth: int = 3
    """Transformer blocks (Point-BERT: 12)."""
    heads: int = 4
    """Attention heads (Point-BERT: 6)."""
    head_hidden: int = 256
    """Hidden units of the classification head on [CLS, max-pool]."""
    dropout: float = 0.5
    """Dropout in the classification head."""
    epochs: int = 80
    """Training epochs of round 1 (from scratch, on the labelled train split; on the default
    profile's earlier 2030-sample world test accuracy was 0.917 at 40, 0.944 at 80)."""
    round_epochs: int = 15
    """Training epochs of each later round, warm-started from the previous round's weights."""
    batch_size: int = 32
    """Training batch size."""
    lr: float = 5e-4
    """AdamW peak learning rate (cosine decay per round)."""
    weight_decay: float = 0.05
    """AdamW weight decay."""
    augment_scale: float = 0.15
    """Training augmentation: per-axis scale drawn from [1 − s, 1 + s] (Point-BERT's scale-and-translate)."""
    augment_shift: float = 0.1
    """Training augmentation: translation drawn from [−t, t] per axis, in canonical units."""
    augment_rotate: bool = True
    """Training augmentation: turn each sample by a random angle about z, the object frame's up axis."""
    rule: str = "sigma"
    """Confidence rule: "sigma" (accept class c iff confidence ≥ μ_c − k·σ_c on correct val predictions),
    "fixed" (confidence ≥ fixed_threshold) or "all" (accept every prediction)."""
    sigma_k: float = 3.0
    """k of the sigma rule (the paper's 3σ principle)."""
    fixed_threshold: float = 0.9
    """Threshold of the "fixed" rule."""
    min_val_per_class: int = 3
    """Correct val predictions of a class needed for its own μ_c, σ_c; with fewer, the pooled μ, σ of all
    classes' correct val predictions are used."""
    fallback_threshold: float = 0.9
    """Threshold used when even the pooled val set has fewer than min_val_per_class correct predictions."""
    max_rounds: int = 2
    """Most self-training rounds (default profile's earlier 2030-sample world, 5 rounds: coverage
    0.961 after round 2 at precision 0.958, 0.983 after round 5 at 0.954 — rounds 3-5 took ~7 min to
    accept 18 samples, 14 of them right)."""
    sheet_size: int = 100
    """Accepted pseudo-labels per round put on the validation sheet (drawn at random, seeded)."""
    sheet_image_px: int = 200
    """Side of each rendered view on the sheet, in pixels."""
    eval_batch_size: int = 64
    """Batch size for prediction."""
    checkpoint_every: int = 50
    """Training steps between checkpoints."""
    threads: int = 1
    """torch CPU threads (on a 2-core machine shared with other jobs, one thread trained faster than two)."""

    def __post_init__(self):
        if self.rule not in RULES:
            raise ValueError(f"rule must be one of {', '.join(RULES)}, got {self.rule!r}")
        if self.groups > self.num_points or self.group_size > self.num_points:
            raise ValueError(f"groups ({self.groups}) and group_size ({self.group_size}) must not exceed "
                             f"num_points ({self.num_points})")
        if self.width % self.heads:
            raise ValueError(f"width ({self.width}) must be divisible by heads ({self.heads})")
        if self.min_val_per_class < 2:
            raise ValueError(f"min_val_per_class must be ≥ 2 (σ needs two values), got {self.min_val_per_class}")
        for name in ("epochs", "batch_size", "max_rounds", "eval_batch_size", "checkpoint_every", "threads"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be ≥ 1, got {getattr(self, name)}")
        if self.round_epochs < 0 or self.sheet_size < 0:
            raise ValueError(f"round_epochs and sheet_size must be ≥ 0, got {self.round_epochs}, {self.sheet_size}")
