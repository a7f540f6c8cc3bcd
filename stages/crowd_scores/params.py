from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class CrowdScoresParams:
    crowd: str = "synthetic"
    """"synthetic" (simulated annotators) or a folder of annotation CSVs (layout in schemas/images.py)."""
    ratings_per_image: float = 7.2
    """Simulated annotators per image, on average (the paper's 7.2)."""
    images_per_worker: int = 40
    """Images one simulated annotator scores; sets the size of the worker pool."""
    careless_share: float = 0.3
    """Share of simulated annotators who answer at random (the paper kept 160 of 227)."""
    careless_catch_fail: float = 0.75
    """Chance a careless annotator fails one catch question."""
    careful_catch_fail: float = 0.05
    """Chance a careful annotator fails one catch question."""
    catch_questions: int = 4
    """Catch questions per annotator."""
    bias_sd: float = 8.0
    """Std of an annotator's personal offset per action, score points."""
    disagreement_sd: tuple[float, ...] = (14.0, 14.0, 14.0, 26.0)
    """Std of how annotators differ on one image, per action (pinch, clench, poke, palm): palm the noisiest (§4)."""
    measurement_sd: float = 8.0
    """Std of the slider's motor error on every answer (familiarity included: the noise ceiling estimates it)."""
    visible_share: float = 0.05
    """A part counts as fully visible once it covers this share of the object's pixels."""

    def __post_init__(self):
        if len(self.disagreement_sd) != 4:
            raise ValueError(f"disagreement_sd needs one value per hand action (4), got {self.disagreement_sd}")
        if not 0 <= self.careless_share < 1 or self.ratings_per_image < 1:
            raise ValueError(f"careless_share must be in [0, 1) and ratings_per_image ≥ 1, got "
                             f"{self.careless_share}, {self.ratings_per_image}")
