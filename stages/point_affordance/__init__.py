"""point_affordance: per-point object affordance from a point cloud and an instruction (LASO-style)."""
from pipeline import Stage
from stages.point_affordance.params import PointAffordanceParams

STAGE = Stage(
    name="point_affordance",
    params=PointAffordanceParams,
    run="stages.point_affordance.run:run",
    upstream=("ingest", "pseudo_label", "instructions"),
    doc=__doc__,
)
