from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class ActionAffordanceParams:
    train_size: int = 64
    """Training resolution: images are downsampled from render_views' size to this side."""
    widths: tuple[int, ...] = (16, 32, 64, 128)
    """Channels of the trunk's stages (one basic block each, stride 2)."""
    hidden: int = 256
    """Hidden units of each action's read-out head (the paper's 4096 is sized for ImageNet features)."""
    dropout: float = 0.5
    """Dropout before each head's bins (§5.1)."""
    pathways: int = 1
    """1: the trained trunk only; 2: plus a frozen pathway pre-trained on object categories (Table 1's
    2path). On the synthetic crowd Table 1's rows score within noise of each other (`make ablation`),
    so the default is the cheapest."""
    size_head: bool = False
    """Also predict the size information (Table 1's +size)."""
    views_per_object: int = 0
    """Use at most this many views of each object (0: all; 1: Table 1's "no repeated objects")."""
    folds: int = 5
    """Cross-validation folds: per fold 1 tests, 1 stops early, the rest train; an object's images share a fold."""
    epochs: int = 50
    """Most epochs per fold (at 30 the best epoch was 26 on average: still learning)."""
    patience: int = 8
    """Stop when the validation loss has not improved for this many epochs; keep the best epoch's weights."""
    decay_after: int = 3
    """Divide the learning rate by 10 after this many epochs without a better validation loss."""
    category_epochs: int = 6
    """Epochs of category pre-training for the second pathway."""
    batch_size: int = 32
    """Images per step."""
    lr: float = 1e-3
    """Adam learning rate (from scratch; the paper fine-tunes ImageNet weights by SGD at 1e-4)."""
    weight_decay: float = 5e-4
    """L2 weight (the paper's 0.0005)."""
    trunk_weights: str = ""
    """Optional safetensors file with the trunk's initial weights (keys as in `Trunk.state_dict()`)."""
    bound_simulations: int = 1000
    """Random agents and noise-ceiling annotators simulated (§5.3)."""

    def __post_init__(self):
        if self.pathways not in (1, 2):
            raise ValueError(f"pathways must be 1 or 2, got {self.pathways}")
        if self.folds < 3:
            raise ValueError(f"folds must be ≥ 3 (test, early stopping, training), got {self.folds}")
        if self.train_size < 32 or not self.widths:
            raise ValueError(f"train_size must be ≥ 32 and widths non-empty, got {self.train_size}, {self.widths}")
