"""The generator's sections: point_affordance's maps, grasp_model's grasps, execute's episodes."""
from __future__ import annotations

from schemas import execute as execute_layout
from schemas import grasp_model as grasp_layout
from schemas import point_affordance as point_layout
from schemas.taxonomy import ACTIONS, AFFORDANCES
from stages.report import paper, plots
from stages.report.data_engine import NO_PAPER, key_figures
from stages.report.page import Html, Section, dash, gallery, heading, image, link, number, paragraph, percent, table
from stages.report.plots import Figures
from stages.report.upstream import Upstream, spread

ACTION_NAMES = [AFFORDANCES[a] for a in ACTIONS]
MAP_METRICS = {"aIoU": "aiou", "AUC": "auc", "SIM": "sim", "MAE": "mae"}


def point_affordance(up: Upstream, figures: Figures, params) -> Section:
    m = up.metrics
    section = Section("point_affordance")
    section.add(key_figures([
        *[[f"test {label}", number(m.get(f"test_{name}")), number(paper.POINT_AFFORDANCE[name])]
          for label, name in MAP_METRICS.items()],
        *[[f"test aIoU, {action}", number(m.get(f"test_{action}_aiou")), number(value)]
          for action, value in paper.POINT_AFFORDANCE_ACTION_AIOU.items()],
        ["test aIoU, weakest action", number(m.get("test_action_aiou_min")), NO_PAPER]]))
    sets = {"val": "val", "test": "test", "test, unseen phrasings": "test_unseen_phrasing",
            "test, handwritten instructions": "test_handwritten", "test, yaw-rotated clouds": "test_yaw",
            "test, SO(3)-rotated clouds": "test_so3"}
    rows = [[label, number(m.get(f"{prefix}_items"), "{:.0f}"),
             *[number(m.get(f"{prefix}_{name}")) for name in MAP_METRICS.values()],
             number(m.get(f"{prefix}_action_aiou_min"))] for label, prefix in sets.items()]
    section.add(table(["evaluation set", "items", *MAP_METRICS, "weakest action aIoU"], rows,
                      "every held-out set (select on val, report on test)"))
    references = {label: paper.POINT_AFFORDANCE[name] for label, name in MAP_METRICS.items()}
    items = up.table(point_layout.EVAL_TABLE, ["category"])
    categories = sorted(set(items["category"])) if items is not None else []
    for group, labels in (("action", ACTION_NAMES), ("category", categories)):
        plot = figures.save(f"point_affordance-{group}", plots.bar_panels(
            labels, {label: [m.get(f"test_{x}_{name}") for x in labels] for label, name in MAP_METRICS.items()},
            f"test split, per {group}", references))
        section.add(image(plot, f"aIoU, AUC, SIM and MAE per {group} (test split), the paper's overall figure dashed"))
    section.add(heading("wrong instructions"), _probes(m))
    previews = spread(up.files(f"{point_layout.PREVIEWS}/*.png"), params.gallery_images)
    section.add(heading("predicted maps"), gallery(
        [(figures.copy(p, f"point_affordance-{p.stem}"), p.stem) for p in previews]))
    return section


def _probes(m: dict) -> Html:
    columns = {"pairs": "pairs", "aIoU vs the instructed truth": "aiou_vs_instructed_truth",
               "aIoU vs the original truth": "aiou_vs_original_truth", "mean |change| of the map": "mean_abs_change",
               "mean probability on the original region": "mean_prob_on_original_region"}
    rows = [[label, *[number(m.get(f"robust_{probe}_{name}"), "{:.0f}" if name == "pairs" else "{:.3f}")
                      for name in columns.values()]]
            for label, probe in (("another action, same object", "wrong_action"),
                                 ("another category's object named", "wrong_category"))]
    return Html(table(["probe", *columns], rows, "the same cloud with a wrong instruction") + paragraph(
        Html(f"aIoU with the right instruction on the same items: {number(m.get('robust_correct_instruction_aiou'))}")))


GRASP_COLUMNS = {"grasps": "grasps", "pass rate": "pass_rate", "semantic ACC": "semantic_acc", "part hit": "part_hit",
                 "contact ratio": "contact_ratio", "penetration, cm³ (mean)": "penetration_cm3_mean",
                 "max depth, mm (mean)": "max_depth_mm_mean", "displacement, cm (mean)": "displacement_cm_mean"}


def grasp_model(up: Upstream, figures: Figures, params) -> Section:
    m = up.metrics
    section = Section("grasp_model")
    seconds = _seconds_per_grasp(up, "test")
    section.add(key_figures([
        ["penetration volume, cm³ (mean)", number(m.get("test_penetration_cm3_mean")),
         number(paper.GRASPS["penetration_cm3_mean"], "{:.2f}")],
        ["simulation displacement, cm (mean)", number(m.get("test_displacement_cm_mean")),
         number(paper.GRASPS["displacement_cm_mean"], "{:.2f}")],
        ["contact ratio", percent(m.get("test_contact_ratio")), percent(paper.GRASPS["contact_ratio"])],
        ["entropy", number(m.get("test_entropy"), "{:.2f}"), number(paper.GRASPS["entropy"], "{:.2f}")],
        ["cluster size", number(m.get("test_cluster_size"), "{:.2f}"), number(paper.GRASPS["cluster_size"], "{:.2f}")],
        ["semantic ACC", percent(m.get("test_semantic_acc"), 2), percent(paper.GRASPS["semantic_acc"], 2)],
        ["pass rate (physics and part checks)", percent(m.get("test_pass_rate")), NO_PAPER],
        ["inference time per grasp, s", number(seconds, "{:.4f}"), number(paper.INFERENCE_S_PER_GRASP, "{:.2f}")]]))
    section.add(paragraph(f"test split, {number(m.get('test_conditions'), '{:.0f}')} (object, instruction) "
                          f"conditions, classifier-free guidance {number(m.get('guidance'), '{:.1f}')}, "
                          f"penetration guidance {number(m.get('penetration_guidance'), '{:.2f}')} and contact "
                          f"guidance {number(m.get('contact_guidance'), '{:.2f}')} (chosen on val)"))
    rows = [[action, *[_grasp_cell(m, f"test_{action}_{name}", name) for name in GRASP_COLUMNS.values()]]
            for action in ACTION_NAMES]
    section.add(heading("per action (generated, test split)"), table(
        ["action", *GRASP_COLUMNS], rows, "displacement is measured on the holding actions only (Handle-grasp, "
        "Wrap-grasp); the others act on an object something else holds"))
    plot = figures.save("grasp_model-actions", plots.bar_chart(ACTION_NAMES, {
        "generated: pass rate": [m.get(f"test_{a}_pass_rate") for a in ACTION_NAMES],
        "dataset grasps: pass rate": [m.get(f"test_data_{a}_pass_rate") for a in ACTION_NAMES],
        "generated: semantic ACC": [m.get(f"test_{a}_semantic_acc") for a in ACTION_NAMES]},
        "share of grasps", "test split, per action"))
    section.add(image(plot, "pass rate and semantic accuracy per action, beside the dataset's own grasps"))
    section.add(heading("ablations"), _ablations(m), _guidance(up))
    section.add(heading("inference time"), _inference(up))
    previews = spread(up.files(f"{grasp_layout.PREVIEWS}/*.png"), params.gallery_images)
    section.add(heading("generated grasps"), gallery(
        [(figures.copy(p, f"grasp_model-{p.stem}"), p.stem) for p in previews]))
    return section


def _grasp_cell(m: dict, name: str, column: str) -> Html:
    if column == "grasps":
        return number(m.get(name), "{:.0f}")
    if column in ("pass_rate", "semantic_acc", "part_hit", "contact_ratio"):
        return percent(m.get(name))
    return number(m.get(name), "{:.2f}")


def _ablations(m: dict) -> Html:
    conditions = {"full model": "test", "without the DAM": "test_no_dam", "yaw-rotated objects": "test_yaw",
                  "full model, refined": "test_refined", "the dataset's own grasps": "test_data"}
    columns = {**GRASP_COLUMNS, "entropy": "entropy", "cluster size": "cluster_size"}
    rows = [[label, *[_grasp_cell(m, f"{prefix}_{name}", name) for name in columns.values()]]
            for label, prefix in conditions.items()]
    return table(["test split", *columns], rows, "the same conditions, one change each")


def _guidance(up: Upstream) -> Html:
    rows = [[f"{label} {g:g}", number(up.metric(f"val_{name}_{g:g}_score")),
             percent(up.metric(f"val_{name}_{g:g}_semantic_acc")),
             number(up.metric(f"val_{name}_{g:g}_penetration_cm3_median"))]
            for label, name in (("classifier-free", "guidance"), ("penetration", "penetration_guidance"),
                                ("contact", "contact_guidance"))
            for g in up.param(f"{name}_grid") or [] if name == "guidance" or g]
    return table(["guidance", "val score", "val semantic ACC", "val penetration median, cm³"], rows,
                 "classifier-free guidance chosen on val, then with it the penetration guidance step, then "
                 "the contact guidance step (each against the best before it, on the same noise)")


def _seconds_per_grasp(up: Upstream, prefix: str) -> float | None:
    generate, refine = up.timing(f"{prefix}_generate_ms_per_grasp"), up.timing(f"{prefix}_refine_ms_per_grasp")
    return None if generate is None else (generate + (refine or 0.0)) / 1000


def _inference(up: Upstream) -> Html:
    rows = [[label, number(up.timing(f"{prefix}_generate_ms_per_grasp"), "{:.2f}"),
             number(up.timing(f"{prefix}_refine_ms_per_grasp"), "{:.2f}")]
            for label, prefix in (("full model", "test"), ("without the DAM", "test_no_dam"), ("yaw", "test_yaw"),
                                  ("refined", "test_refined"))]
    host = up.manifest.get("host", {})
    return table(["test split", "generate, ms per grasp", "refine, ms per grasp"], rows,
                 f"this build's times: {host.get('cpu_model', 'unknown CPU')}, "
                 f"{up.timing('threads') or 1} thread(s), batch {up.param('batch_size')}")


CONDITIONS = {"generated grasps, scripted": "generated", "generated grasps, scripted + PPO residual": "ppo_generated",
              "the dataset's grasps, scripted": "data"}


def execute(up: Upstream, figures: Figures, params) -> Section:
    m = up.metrics
    section = Section("execute")
    section.add(key_figures([
        ["success, generated grasps (scripted)", percent(m.get("generated_success"), 2),
         percent(paper.EXECUTION_SUCCESS, 2)],
        ["success, the dataset's grasps (scripted)", percent(m.get("data_success"), 2), NO_PAPER],
        ["MPJPE, cm (median; the paper gives no unit)", number(m.get("generated_mpjpe_cm_median"), "{:.2f}"),
         number(paper.EXECUTION_MPJPE)],
        ["FOL, cm (median; the paper defines it nowhere)", number(m.get("generated_fol_cm_median"), "{:.2f}"),
         number(paper.EXECUTION_FOL)]]))
    columns = {"episodes": "episodes", "success": "success", "infeasible on the table": "infeasible_share",
               "MPJPE, cm (median)": "mpjpe_cm_median", "FOL, cm (median)": "fol_cm_median"}
    rows = [[label, *[_execute_cell(m, f"{prefix}_{name}", name) for name in columns.values()]]
            for label, prefix in CONDITIONS.items()]
    section.add(table(["test split", *columns], rows, "scripted vs the learned residual policy"))
    section.add(table(["val grasps", "episodes", "scripted success", "PPO success"], [[
        "the same episodes", number(m.get("val_episodes"), "{:.0f}"), percent(m.get("val_script_success")),
        percent(m.get("val_ppo_success"))]], "script vs PPO where the policy was chosen (val)"),
        paragraph(Html(f"PPO: {number(m.get('policy_timesteps'), '{:.0f}')} timesteps, "
                       f"final training success {percent(m.get('policy_train_success_final'))}")))
    plot = figures.save("execute-actions", plots.bar_chart(ACTION_NAMES, {
        label: [m.get(f"{prefix}_action_{a}_success") for a in ACTION_NAMES] for label, prefix in CONDITIONS.items()},
        "success (share of episodes)", "execution success per action (test split)"))
    section.add(image(plot, "success per action"))
    strips = spread(up.files(f"{execute_layout.PREVIEWS}/*.png"), params.gallery_images)
    section.add(heading("rollout strips"), Html('<div class="wide">') + gallery(
        [(figures.copy(p, f"execute-{p.stem}"), p.stem) for p in strips]) + Html("</div>"))
    section.add(heading("rollouts (MCAP)"), _mcap(up))
    return section


def _execute_cell(m: dict, name: str, column: str) -> Html:
    if column == "episodes":
        return number(m.get(name), "{:.0f}")
    if column in ("success", "infeasible_share"):
        return percent(m.get(name))
    return number(m.get(name), "{:.2f}")


def _mcap(up: Upstream) -> Html:
    """The rollout files, linked where they lie in the store (beside this report's folder)."""
    files = up.files("rollouts/*.mcap")
    if not files:
        return paragraph(number(None))
    rows = []
    for policy in execute_layout.POLICIES:
        mine = [f for f in files if f.name.startswith(policy + "-")]
        size_mb = sum(f.stat().st_size for f in mine) / 1e6
        first = link(f"../../{up.name}/{up.artifact.key}/rollouts/{mine[0].name}", mine[0].name) if mine else dash()
        rows.append([policy, len(mine), f"{size_mb:.1f}", first])
    return Html(table(["policy", "files", "MB", "first file"], rows) + paragraph(
        f"in {up.artifact.path}/rollouts/: Foxglove opens them; stages/execute/rollouts.py reads them back"))
