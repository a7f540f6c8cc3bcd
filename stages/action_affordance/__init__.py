"""action_affordance: a CNN regressor of pinch / clench / poke / palm scores from object images (§5.1),
evaluated by 5-fold cross-validation against the random-agent bound and the noise ceiling (§5.2-5.3);
each image's guided-backprop saliency comes from the fold model that had it in its test set."""
from pipeline import Stage
from schemas import images as layout
from stages.action_affordance.params import ActionAffordanceParams

STAGE = Stage(
    name="action_affordance",
    params=ActionAffordanceParams,
    run="stages.action_affordance.run:run",
    upstream=("render_views", "crowd_scores"),
    inputs=lambda p: {"trunk_weights": p.trunk_weights} if p.trunk_weights else {},
    sharded=True,
    outputs=layout.ACTION_AFFORDANCE_OUTPUTS,
    doc=__doc__,
)
