from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class ActionSegmentationParams:
    blur: int = 20
    """Side of the normalised box filter at 224 px (§6.1's 20×20), scaled with the image size."""
    candidate: float = 0.2
    """Pixels of the normalised map above this are GrabCut's probable foreground (§6.1)."""
    sure: float = 0.4
    """Pixels above this are its sure foreground (§6.1)."""
    grabcut_iterations: int = 5
    """GrabCut iterations (the paper does not say; OpenCV's examples use 5)."""
    grabcut_size: int = 112
    """Side of the image GrabCut runs on (masks are scaled back to the image): the saliency is
    64 px, and at 112 px GrabCut is 4× faster than at 224 px for the same IoU (150 default-profile
    images: 0.458 vs 0.454)."""
    images_per_shard: int = 32
    """Images segmented per shard (the unit of resumable work)."""
    stimuli: int = 65
    """Stimuli of the human-evaluation sheet (§6.3's 65), drawn among the eligible images."""
    catch_trials: int = 3
    """Catch trials added to the sheet (§6.3's 3)."""
    reviews: str = "reviews/action_segmentation"
    """Folder of verdict CSVs on the sheet (format in its README.md); an external input."""
    preview_images: int = 12
    """Rows of previews/grid.png."""

    def __post_init__(self):
        if not 0 <= self.candidate <= self.sure <= 1:
            raise ValueError(f"need 0 ≤ candidate ≤ sure ≤ 1, got candidate={self.candidate}, sure={self.sure}")
        if self.grabcut_size < 16:
            raise ValueError(f"grabcut_size must be ≥ 16, got {self.grabcut_size}")
        if self.blur < 1 or self.grabcut_iterations < 1:
            raise ValueError(f"blur and grabcut_iterations must be ≥ 1, got {self.blur}, {self.grabcut_iterations}")
