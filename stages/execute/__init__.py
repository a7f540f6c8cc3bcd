"""execute: generated grasps carried out by a simulated ShadowHand in PyBullet — a table, the object free
on it in a stable pose, a scripted approach, close and lift — beside the test split's own grasps."""
from pipeline import Stage
from schemas import execute as layout
from stages.execute.params import ExecuteParams

STAGE = Stage(
    name="execute",
    params=ExecuteParams,
    run="stages.execute.run:run",
    upstream=("ingest", "grasp_model"),
    sharded=True,
    outputs=layout.OUTPUTS,
    doc=__doc__,
)
