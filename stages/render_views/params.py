from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class RenderViewsParams:
    views_per_object: int = 8
    """Images per object, at evenly spread yaws (jittered) like a shop's several product photos
    (8 rather than 4: the one-pathway action_affordance network at 30 epochs went from 78.1% to 79.4%)."""
    size: int = 224
    """Image side in pixels."""
    pitch_range_deg: tuple[float, ...] = (-45.0, -10.0)
    """Camera elevation is drawn uniformly in this range (negative: looking down at the object)."""
    fov_deg: float = 40.0
    """Vertical field of view of the camera."""
    fill: float = 0.95
    """The object's bounding sphere spans this share of the image height."""
    part_dropout: float = 0.0
    """Chance that a view leaves out each of the object's parts other than its largest, independently
    (a bottle photographed without its cap, a pot without its lid); the crowd then rates what the image shows.
    0 in the default world; see the README on what it does to action_segmentation."""
    part_colour_change: float = 0.5
    """Chance that a part gets its own colour instead of a shade of the object's (caps, handles)."""
    objects_per_shard: int = 8
    """Objects rendered per shard (the unit of resumable work)."""
    preview_images: int = 24
    """Images shown in previews/contact-sheet.png."""

    def __post_init__(self):
        if self.views_per_object < 1 or self.size < 32:
            raise ValueError(f"views_per_object must be ≥ 1 and size ≥ 32, got {self.views_per_object}, {self.size}")
        if len(self.pitch_range_deg) != 2 or not -89 <= self.pitch_range_deg[0] <= self.pitch_range_deg[1] <= 0:
            raise ValueError(f"pitch_range_deg must be (lo, hi) with -89 ≤ lo ≤ hi ≤ 0, got {self.pitch_range_deg}")
        if not 0 <= self.part_dropout <= 1:
            raise ValueError(f"part_dropout must be in [0, 1], got {self.part_dropout}")
        if not 0 < self.fill <= 1.2:
            raise ValueError(f"fill must be in (0, 1.2], got {self.fill}")
