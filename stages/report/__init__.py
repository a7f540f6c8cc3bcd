"""report: one HTML page of the whole run — every stage's key figures beside the papers', plots of its
tables, galleries of its previews, and where it all came from (keys, code, commit, machine, times)."""
from pipeline import Stage
from schemas import report as layout
from stages.report.params import ReportParams

# Every stage of both branches: the page shows a stage the DAG lacks as "not run".
UPSTREAM = ("ingest", "pseudo_label", "instructions", "point_affordance", "grasp_model", "execute",
            "render_views", "crowd_scores", "action_affordance", "action_segmentation")

STAGE = Stage(
    name="report",
    params=ReportParams,
    run="stages.report.run:run",
    upstream=UPSTREAM,
    inputs=lambda p: {"ablation": p.ablation},
    outputs=layout.OUTPUTS,
    run_facts=(layout.INDEX,),
    doc=__doc__,
)
