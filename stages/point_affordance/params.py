from __future__ import annotations

from dataclasses import dataclass

ROTATIONS = ("none", "yaw", "so3")


@dataclass(frozen=True)
class PointAffordanceParams:
    dim: int = 64
    """Width of the patch tokens, the text projection and the attention layers."""
    groups: int = 64
    """Point patches (FPS centres), Point-BERT style."""
    group_size: int = 32
    """Nearest points per patch."""
    geo_depth: int = 2
    """Transformer blocks of self-attention over patches before the text enters."""
    depth: int = 2
    """Fusion blocks: self-attention over patches, then cross-attention to the instruction's tokens."""
    heads: int = 4
    """Attention heads."""
    steps: int = 16000
    """Optimiser steps (default world, test aIoU: 2000 steps 0.805 and 5000 0.853 on an early world; on
    the 2996-sample one 5000 gave 0.870 / 0.884 / 0.889 over seeds 0 / 1 / 2, 8000 gave 0.900 / 0.895;
    with the hand-frame pseudo-labels 8000 gave 0.898 (val 0.906), 10000 0.913 / 0.906 (val 0.923 / 0.923)).
    With part-less texts (3004-sample world, seed 0): 12000 against 10000 raised val's held-out +
    hand-written mean 0.849 → 0.860 and every test set by ~0.01, for 2.6 more minutes of stage time.
    14000 against 12000 (seeds 0 / 1): val 0.862 / 0.868 against 0.860 / 0.854; test seen phrasings 0.903 /
    0.911 against 0.899 / 0.898, held-out 0.871 / 0.879 against 0.865 / 0.855, hand-written 0.878 / 0.886
    against 0.870 / 0.868; +17% of stage time. With 2 threads (below), which buy that time back: 16000
    against 14000 (seeds 0 / 1): val 0.861 / 0.876 against 0.860 / 0.866; test seen 0.905 / 0.902 against
    0.892 / 0.911, held-out 0.869 / 0.871 against 0.861 / 0.879, hand-written 0.878 / 0.882 against
    0.871 / 0.880; the stage 8.8 min alone (14000 with 1 thread: 9.9)."""
    batch_size: int = 16
    """(object, instruction) pairs per step."""
    per_object: int = 4
    """Instructions per object in a training batch (they share one geometry encoding)."""
    train_points: int = 256
    """Points per pair whose loss a training step computes (a random subset; all points at inference)."""
    lr: float = 2e-3
    """Peak AdamW learning rate (linear warm-up over 5% of the steps, cosine decay to 2% of it)."""
    weight_decay: float = 0.01
    """AdamW weight decay."""
    focal_alpha: float = 0.25
    """α of the focal loss (eq. 13; LASO's value)."""
    focal_gamma: float = 2.0
    """γ of the focal loss (eq. 13; LASO's value)."""
    dice_weight: float = 1.0
    """λ: weight of the symmetric dice loss (eq. 17)."""
    scale_jitter: float = 0.15
    """Training augmentation: per-axis scale drawn from 1 ± this."""
    point_jitter: float = 0.001
    """Training augmentation: Gaussian noise on the normalised coordinates."""
    rotation: str = "yaw"
    """Training augmentation: a random rotation per object, "none", "yaw" (about the vertical axis) or
    "so3" (any), of points and normals together."""
    text_tokens: bool = False
    """Whether the patches attend to the instruction's token embeddings besides its pooled sentence
    embedding (False: the sentence embedding alone, MiniLM's paraphrase-trained space). Val chooses by
    the mean aIoU of its held-out-bank and hand-written phrasings (AMD EPYC, seed 0, 10000 steps): with
    tokens 0.768 (held-out 0.868, hand-written 0.668), sentence alone 0.772 (0.816, 0.728), sentence
    alone + sentence_noise 0.3 0.799 (0.860, 0.737)."""
    token_dropout: float = 0.0
    """Training augmentation: the probability that an instruction token is dropped (from the tokens the
    patches attend to and from the pooled sentence embedding alike)."""
    sentence_noise: float = 0.3
    """Training text augmentation: Gaussian noise of this norm (in expectation) added to the pooled
    sentence embedding, then L2-normalised again (0.3 leaves a cosine of about 0.96 to the original)."""
    text_snap: int = 3
    """At inference, an instruction's sentence embedding is replaced by the softmax-weighted mean of its
    text_snap nearest training sentences (cosine; 0: used as it is), so that a phrasing the network never
    saw conditions it like the training instructions it means. Val's held-out + hand-written mean aIoU
    (AMD EPYC, the same weights of seeds 0 / 1): off 0.785 / 0.776, nearest alone 0.810 / 0.806,
    3 at 0.05 0.818 / 0.817, 10 at 0.05 0.808 / 0.801, 10 at 0.02 0.810 / 0.813."""
    text_snap_temperature: float = 0.05
    """Temperature of that softmax over the cosines (small: the nearest sentence alone)."""
    yaw_votes: int = 1
    """At inference, a map is the mean of the maps of this many turns of the object about +z (k · 360° / n;
    1: the object as given); the network is trained on random turns, so each turn is a fair view."""
    checkpoint_every: int = 250
    """Steps between training checkpoints (weights, optimiser, RNG): a killed run resumes from the last."""
    eval_batch_size: int = 32
    """(object, instruction) pairs per inference batch."""
    preview_per_category: int = 2
    """Test objects per category rendered as heat maps in previews/."""
    threads: int = 2
    """torch CPU threads (0: torch's default). The scheduler runs a stage only where its threads fit, and
    nothing else is ready while this stage builds, so it has both cores of a 2-core machine. On them
    (AMD EPYC, nothing beside it, bench/point_affordance.py), 2 threads against 1: a training step 0.028 s
    against 0.033 s, inference 1.9 against 5.8 ms per map. On 2 cores shared with other work, two threads
    were 4× slower than one (1.0 s against 0.24 s a step, an older model): give it `--jobs` to itself."""

    def __post_init__(self):
        if self.batch_size % self.per_object:
            raise ValueError(f"batch_size ({self.batch_size}) must be a multiple of per_object ({self.per_object})")
        if self.dim % self.heads:
            raise ValueError(f"dim ({self.dim}) must be a multiple of heads ({self.heads})")
        for name in ("dim", "groups", "group_size", "depth", "heads", "steps", "batch_size", "per_object",
                     "train_points", "checkpoint_every", "eval_batch_size", "yaw_votes"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be ≥ 1, got {getattr(self, name)}")
        if self.rotation not in ROTATIONS:
            raise ValueError(f"rotation must be one of {', '.join(ROTATIONS)}, got {self.rotation!r}")
        if not 0 <= self.token_dropout < 1:
            raise ValueError(f"token_dropout must be in [0, 1), got {self.token_dropout}")
        if self.text_snap < 0 or self.text_snap_temperature <= 0:
            raise ValueError(f"need text_snap ≥ 0 and text_snap_temperature > 0, got {self.text_snap}, "
                             f"{self.text_snap_temperature}")
        if self.sentence_noise < 0:
            raise ValueError(f"sentence_noise must be ≥ 0, got {self.sentence_noise}")
        if not 0 <= self.focal_alpha <= 1 or self.focal_gamma < 0 or self.dice_weight < 0:
            raise ValueError(f"need 0 ≤ focal_alpha ≤ 1, focal_gamma ≥ 0, dice_weight ≥ 0; got "
                             f"{self.focal_alpha}, {self.focal_gamma}, {self.dice_weight}")
