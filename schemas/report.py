"""The report artifact: one HTML page of the whole run, readable from file:// with no network.

    index.html                  the page: a table of contents, then a section per stage (key figures
                                beside the papers', plots, galleries, provenance); its run section holds
                                facts of the build (times, the git commit, the lock's verdict)
    figures/<section>-<name>.png  the plots (drawn from upstream tables) and the upstream previews it shows
    sheets/<file>.html          copies of the validation sheets it links to (pseudo_label's rounds,
                                action_segmentation's), so the page's links work wherever it is copied
    metrics.json                what the page holds: sections, stages reported and not run, figures,
                                figures not measured

The report computes no measurement: every figure on the page is an upstream metric, an upstream
table's rows, or a plot of an upstream table.
"""
from __future__ import annotations

from schemas.outputs import File

INDEX = "index.html"
FIGURES = "figures"
SHEETS = "sheets"

# The page's sections, in order: anchor (the id the table of contents links to) -> title
SECTIONS = {
    "run": "run: what was built, from what, where",
    "ingest": "ingest: objects and grasps",
    "pseudo_label": "pseudo_label: classifier, 3σ filter, self-training",
    "instructions": "instructions: language for every grasp",
    "point_affordance": "point_affordance: per-point affordance from a cloud and an instruction",
    "grasp_model": "grasp_model: grasps from the affordance map and the instruction",
    "execute": "execute: the grasps carried out by a simulated ShadowHand",
    "image_branch": "image branch: hand-action affordance from object images",
}

NOT_RUN = "not run"
NOT_MEASURED = "not measured"

OUTPUTS = (File(INDEX), File(f"{FIGURES}/*.png", optional=True), File(f"{SHEETS}/*.html", optional=True))
