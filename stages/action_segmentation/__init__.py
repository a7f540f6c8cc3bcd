"""action_segmentation: weakly supervised part segmentation per hand action from guided-backprop
saliency and GrabCut (§6.1), its IoU against the true part masks, and the human-evaluation sheet
(§6.3) whose verdicts are read back from reviews/."""
from pipeline import Stage
from schemas import images as layout
from stages.action_segmentation.params import ActionSegmentationParams

STAGE = Stage(
    name="action_segmentation",
    params=ActionSegmentationParams,
    run="stages.action_segmentation.run:run",
    upstream=("render_views", "action_affordance"),
    inputs=lambda p: {"reviews": p.reviews},
    sharded=True,
    outputs=layout.ACTION_SEGMENTATION_OUTPUTS,
    doc=__doc__,
)
