"""render_views: RGB images of every ingest object on white, from several viewpoints, with per-pixel
part masks, the paper's size information and how much each part affords each hand action."""
from pipeline import Stage
from schemas import images as layout
from stages.render_views.params import RenderViewsParams

STAGE = Stage(
    name="render_views",
    params=RenderViewsParams,
    run="stages.render_views.run:run",
    upstream=("ingest",),
    sharded=True,
    outputs=layout.RENDER_VIEWS_OUTPUTS,
    doc=__doc__,
)
