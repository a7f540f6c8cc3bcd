"""point_affordance: per-point object affordance from a point cloud and an instruction (LASO-style)."""
import os

from pipeline import Stage
from schemas import point_affordance as layout
from stages.point_affordance.params import PointAffordanceParams

STAGE = Stage(
    name="point_affordance",
    params=PointAffordanceParams,
    run="stages.point_affordance.run:run",
    upstream=("ingest", "pseudo_label", "instructions"),
    threads=lambda params: params.threads or os.cpu_count() or 1,
    outputs=layout.OUTPUTS,
    doc=__doc__,
)
