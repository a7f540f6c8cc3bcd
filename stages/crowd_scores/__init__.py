"""crowd_scores: mean pinch / clench / poke / palm scores (0-100) per rendered image, from crowd
annotations (a folder of CSVs) or, by default, from a simulated crowd; catch-question filtering."""
from pipeline import Stage
from schemas import images as layout
from stages.crowd_scores.params import CrowdScoresParams

STAGE = Stage(
    name="crowd_scores",
    params=CrowdScoresParams,
    run="stages.crowd_scores.run:run",
    upstream=("render_views",),
    inputs=lambda p: {} if p.crowd == "synthetic" else {"annotations": p.crowd},
    outputs=layout.CROWD_SCORES_OUTPUTS,
    doc=__doc__,
)
