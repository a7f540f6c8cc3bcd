"""The image branch's section: rendered views, crowd scores, the action-affordance regressor beside its
bounds, Table 1's ablation, and the weakly supervised segmentation."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from schemas import images as layout
from schemas.errors import SchemaError
from stages.report import paper, plots
from stages.report.data_engine import NO_PAPER, key_figures
from stages.report.page import (
    Html,
    Section,
    dash,
    heading,
    image,
    links,
    missing,
    not_run,
    number,
    paragraph,
    percent,
    table,
)
from stages.report.plots import Figures
from stages.report.upstream import Upstream

ACTIONS = layout.HAND_ACTIONS


def image_branch(ups: dict[str, Upstream], figures: Figures, ablation: Path) -> Section:
    section = Section("image_branch")
    views, crowd = ups.get("render_views"), ups.get("crowd_scores")
    model, segmentation = ups.get("action_affordance"), ups.get("action_segmentation")
    if model is not None:
        section.add(_key_figures(model, segmentation))
    section.add(heading("rendered views"), _views(views, figures) if views else not_run(["render_views"]))
    section.add(heading("crowd scores"), _crowd(crowd) if crowd else not_run(["crowd_scores"]))
    section.add(heading("action-affordance scores"),
                _model(model, crowd, figures) if model else not_run(["action_affordance"]))
    section.add(heading("Table 1: ablation"), _ablation(ablation))
    section.add(heading("segmentation of the parts that afford each action"),
                _segmentation(segmentation, figures) if segmentation else not_run(["action_segmentation"]))
    return section


def _key_figures(model: Upstream, segmentation: Upstream | None) -> Html:
    human = segmentation.metric("human_eval_accuracy") if segmentation else None
    return key_figures([
        ["RMSE (0–100 scores)", number(model.metric("rmse_mean"), "{:.2f}"),
         number(paper.ACTION_AFFORDANCE["rmse_mean"], "{:.2f}")],
        ["Pearson r", number(model.metric("pearson_r_mean")), number(paper.ACTION_AFFORDANCE["pearson_r_mean"])],
        ["accuracy (binarised at the median)", percent(model.metric("accuracy_mean"), 2),
         percent(paper.ACTION_AFFORDANCE["accuracy_mean"], 2)],
        ["random agent's accuracy", percent(model.metric("random_accuracy_mean"), 2),
         Html(f"≈ {percent(paper.RANDOM_ACCURACY, 0)}")],
        ["noise ceiling", percent(model.metric("ceiling_accuracy_mean"), 2), NO_PAPER],
        ["segmentation IoU (mean over actions)", number(segmentation.metric("iou_mean") if segmentation else None),
         NO_PAPER],
        ["human evaluation: accuracy (chance 0.25)", number(human, "{:.2f}"),
         number(paper.HUMAN_EVAL_ACCURACY, "{:.2f}")],
    ])


def _views(up: Upstream, figures: Figures) -> Html:
    m = up.metrics
    counts = table(["", "count"], [["objects", number(m.get("objects"), "{:.0f}")],
                                   ["images", number(m.get("images"), "{:.0f}")],
                                   ["image side, px", number(m.get("image_side_px"), "{:.0f}")],
                                   *[[f"images with {a} pixels", number(m.get(f"images_with_{a}_pixels"), "{:.0f}")]
                                     for a in ACTIONS]])
    sheet = figures.copy(up.artifact / layout.RENDER_PREVIEW, "render_views-contact-sheet")
    return Html(counts + image(sheet, "rendered views: objects on white, per-pixel part masks"))


def _crowd(up: Upstream) -> Html:
    m = up.metrics
    rows = [[a, number(m.get(f"{a}_mean"), "{:.1f}"), number(m.get(f"{a}_median"), "{:.1f}"),
             number(m.get(f"{a}_sd_across_images"), "{:.1f}"), number(m.get(f"{a}_annotator_sd_mean"), "{:.1f}")]
            for a in ACTIONS]
    summary = paragraph(Html(
        f"{number(m.get('images'), '{:.0f}')} images; annotators kept {number(m.get('annotators_kept'), '{:.0f}')} of "
        f"{number(m.get('annotators'), '{:.0f}')} (catch questions); "
        f"{number(m.get('ratings_per_image_mean'), '{:.1f}')} ratings per image (paper: 7.2)"))
    return Html(summary + table(["action", "mean", "median", "SD across images", "annotator SD (mean)"], rows,
                                "crowd scores, 0–100"))


def _model(model: Upstream, crowd: Upstream | None, figures: Figures) -> Html:
    m = model.metrics
    rows = [[a, percent(m.get(f"accuracy_{a}")), percent(m.get(f"random_accuracy_{a}")),
             percent(m.get(f"ceiling_accuracy_{a}")), number(m.get(f"rmse_{a}"), "{:.2f}"),
             number(m.get(f"pearson_r_{a}")), number(m.get(f"median_{a}"), "{:.0f}")] for a in ACTIONS]
    header = ["action", "accuracy", "random agent", "noise ceiling", "RMSE", "Pearson r", "median (binarised at)"]
    parts = [table(header, rows, f"{number(m.get('folds'), '{:.0f}')}-fold cross-validation")]
    bounds = figures.save("action_affordance-bounds", plots.bar_chart(list(ACTIONS), {
        "model": [m.get(f"accuracy_{a}") for a in ACTIONS],
        "random agent": [m.get(f"random_accuracy_{a}") for a in ACTIONS],
        "noise ceiling": [m.get(f"ceiling_accuracy_{a}") for a in ACTIONS]},
        "accuracy (share)", "accuracy beside the random bound and the noise ceiling"))
    parts.append(image(bounds, "accuracy per action beside its bounds"))
    parts.append(image(_scatter(model, crowd, figures),
                       "predicted vs crowd score per image, every fold's held-out images"))
    return Html("".join(parts))


def _scatter(model: Upstream, crowd: Upstream | None, figures: Figures) -> str | None:
    predicted = model.table(layout.PREDICTIONS_TABLE)
    truth = crowd.table(layout.SCORES_TABLE) if crowd else None
    if predicted is None or truth is None:
        return None
    row_of = {image_id: i for i, image_id in enumerate(truth["image_id"])}
    rows = np.array([row_of.get(i, -1) for i in predicted["image_id"]])
    keep = rows >= 0
    panels = {a: (truth[a][rows[keep]], predicted[a][keep]) for a in ACTIONS}
    return figures.save("action_affordance-scatter", plots.scatter_panels(
        panels, "crowd score (0–100)", "predicted score (0–100)", (0, 100)))


def _ablation(path: Path) -> Html:
    """Table 1's rows, as `make ablation` wrote them (an input of this stage: its content is in the key)."""
    if not path.is_file():
        return paragraph(Html(f"{missing('not run')}: `make ablation` writes {path.name}"))
    try:
        rows = json.loads(path.read_text())
        cells = [[r["model"], number(r["rmse_mean"], "{:.2f}"), number(r["pearson_r_mean"]),
                  percent(r["accuracy_mean"], 2), percent(r["ceiling_accuracy_mean"], 2),
                  percent(r["random_accuracy_mean"], 2)] for r in rows]
    except (ValueError, KeyError, TypeError) as e:
        raise SchemaError(f"{path}: not an ablation table as `make ablation` writes it "
                          f"({type(e).__name__}: {e})") from e
    reference = paper.ACTION_AFFORDANCE
    paper_row = ["paper: ResNet152, 2 pathways + size head", number(reference["rmse_mean"], "{:.2f}"),
                 number(reference["pearson_r_mean"]), percent(reference["accuracy_mean"], 2), dash(), dash()]
    return table(["model", "RMSE", "r", "accuracy", "noise ceiling", "random"], cells + [paper_row],
                 "action_affordance with and without the second pathway and the size head")


def _segmentation(up: Upstream, figures: Figures) -> Html:
    m = up.metrics
    columns = {"IoU": "iou", "whole object (baseline)": "iou_whole_object", "candidate region, before GrabCut":
               "iou_candidate", "map AUC": "map_auc", "mask share of the object": "mask_object_share"}
    rows = [[a, *[number(m.get(f"{name}_{a}")) for name in columns.values()],
             number(m.get(f"empty_masks_{a}"), "{:.0f}")] for a in ACTIONS]
    rows.append(["mean", *[number(m.get(f"{name}_mean")) for name in columns.values()], dash()])
    parts = [table(["action", *columns, "empty masks"], rows, "masks against the true part masks")]
    plot = figures.save("action_segmentation-iou", plots.bar_chart(list(ACTIONS), {
        "GrabCut mask": [m.get(f"iou_{a}") for a in ACTIONS],
        "whole object (baseline)": [m.get(f"iou_whole_object_{a}") for a in ACTIONS]},
        "IoU", "segmentation IoU beside the whole-object baseline"))
    parts.append(image(plot, "IoU per action beside the whole-object baseline"))
    parts.append(image(figures.copy(up.artifact / layout.SEGMENTATION_PREVIEW, "action_segmentation-masks"),
                       "image, its four saliency maps, its four masks"))
    parts.append(_human_eval(up))
    sheet = up.file(layout.SHEET_HTML)
    if sheet is not None:
        parts.append(links([(figures.copy_sheet(sheet, "action_segmentation-sheet.html"),
                             "the human-evaluation sheet (which action does the highlighted region afford?)")]))
    return Html("".join(parts))


def _human_eval(up: Upstream) -> Html:
    if not up.metric("human_eval_verdicts"):
        return paragraph(Html(f"human evaluation: {missing('not reviewed')} "
                              f"({number(up.metric('sheet_stimuli'), '{:.0f}')} stimuli on the sheet)"))
    rows = [[label, number(up.metric(f"{prefix}_accuracy"), "{:.2f}"), number(up.metric(f"{prefix}_n"), "{:.0f}"),
             number(up.metric(f"{prefix}_p_value"), "{:.3g}")]
            for label, prefix in [("all", "human_eval"), *[(a, f"human_eval_{a}") for a in ACTIONS]]]
    return table(["predicted action", "accuracy", "stimuli", "p (one-sided t-test vs chance 0.25)"], rows,
                 f"human evaluation: {number(up.metric('human_eval_annotators_kept'), '{:.0f}')} annotators kept")
