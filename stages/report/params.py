"""The report stage's settings: how much of each gallery the page shows, and where Table 1's ablation is."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class ReportParams:
    # `make ablation` writes its table beside action_affordance's artifacts in the store; its content is
    # in the key, so the page is rebuilt when the ablation is run (another store: --param report.ablation=…)
    ablation: str = "artifacts/action_affordance/ablation-default.json"
    examples_per_action: int = 3      # instructions shown per action
    gallery_images: int = 13          # previews shown per gallery (one per category on the synthetic world)
    dpi: int = 100                    # of the plots; 100 keeps a figure within a laptop screen's width
