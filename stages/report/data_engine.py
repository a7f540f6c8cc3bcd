"""The data engine's sections: ingest's grasps, pseudo_label's rounds and sheets, the instructions."""
from __future__ import annotations

import html

import numpy as np

from schemas import ingest as ingest_layout
from schemas import instructions as instructions_layout
from schemas import pseudo_label as pseudo_label_layout
from schemas.taxonomy import ACTIONS, AFFORDANCES
from stages.report import paper, plots
from stages.report.page import Html, Section, dash, heading, image, links, missing, number, paragraph, percent, table
from stages.report.plots import Figures
from stages.report.upstream import Upstream, keyed, split_suffix

KEY_HEADER = ["figure", "this run", "paper, on real data"]
NO_PAPER = dash()   # the paper reports no such figure


def key_figures(rows: list[list]) -> Html:
    return table(KEY_HEADER, rows, "key figures")


def ingest(up: Upstream, figures: Figures) -> Section:
    m = up.metrics
    section = Section("ingest")
    section.add(paragraph(f"source: {up.param('source') or 'synthetic'}"), key_figures([
        ["objects", number(up.metric("objects"), "{:.0f}"), NO_PAPER],
        ["grasps (labelled / unlabelled pool)", Html(f"{number(up.metric('samples_labelled'), '{:.0f}')} / "
                                                     f"{number(up.metric('samples_unlabelled'), '{:.0f}')}"), NO_PAPER],
        ["penetration volume, median (p90), cm³", _median_p90(up, "penetration_volume", "cm3"), NO_PAPER],
        ["simulation displacement, median (p90), cm", _median_p90(up, "sim_displacement", "cm"), NO_PAPER],
        ["held in all 6 gravity directions (holding grasps)", percent(up.metric("held_6dir_share_of_holding")),
         NO_PAPER],
        ["diversity: entropy / cluster size", Html(f"{number(up.metric('diversity_entropy'), '{:.2f}')} / "
                                                   f"{number(up.metric('diversity_cluster_size'), '{:.2f}')}"),
         NO_PAPER]]))
    section.add(heading("grasps per category and class"),
                image(_counts_heatmap(m, figures), "grasps kept, per category × class"))
    section.add(heading("acceptance per action"), *_acceptance(m, figures))
    samples = up.table(ingest_layout.SAMPLES_TABLE, ["sim_displacement_cm", "penetration_volume_cm3"])
    histogram = None
    if samples is not None:
        histogram = figures.save("ingest-histograms", plots.histograms({
            "simulation displacement": (samples["sim_displacement_cm"], "displacement (cm)"),
            "penetration volume": (samples["penetration_volume_cm3"], "penetration volume (cm³)")}))
    section.add(image(histogram, "every kept grasp's simulation displacement and penetration volume"))
    section.add(heading("contact sheet"), image(figures.copy(up.artifact / ingest_layout.PREVIEWS / "contact-sheet.png",
                                                             "ingest-contact-sheet"), "ingest's contact sheet"))
    return section


def _median_p90(up: Upstream, name: str, unit: str) -> Html:
    return Html(f"{number(up.metric(f'{name}_median_{unit}'))} ({number(up.metric(f'{name}_p90_{unit}'))})")


def _counts_heatmap(m: dict, figures: Figures) -> str | None:
    counts = {}
    for name, value in keyed(m, "count_").items():
        split = split_suffix(name, AFFORDANCES)
        if split is not None:
            counts[split] = value
    if not counts:
        return None
    categories = sorted({category for category, _ in counts})
    classes = [c for c in AFFORDANCES if any(label == c for _, label in counts)]
    matrix = np.array([[counts.get((cat, c), 0) for c in classes] for cat in categories])
    return figures.save("ingest-counts",
                        plots.heatmap(matrix, ("category", categories), ("class", classes), "grasps",
                                      "grasps per category × class"))


def _acceptance(m: dict, figures: Figures) -> list[Html]:
    """Rates per action tried, rejections per reason: ingest counts only the reasons that occurred, so an
    action it tried without a reason's metric had no candidate rejected for it."""
    rates = keyed(m, "acceptance_rate_")
    rejected: dict[str, dict[str, float]] = {}
    for name, value in keyed(m, "rejected_").items():
        action, _, reason = name.partition("_")
        rejected.setdefault(action, {})[reason.replace("_", " ")] = value
    actions = [a for a in AFFORDANCES if a in rates or a in rejected]
    if not actions:
        return [paragraph(missing())]
    reasons = sorted({r for by_reason in rejected.values() for r in by_reason})
    rows = [[a, percent(rates.get(a)), number(m.get(f"contact_ratio_{a}"), "{:.2f}"),
             *[number(rejected.get(a, {}).get(r, 0 if a in rates else None), "{:.0f}") for r in reasons]]
            for a in actions]
    plot = figures.save("ingest-rejections", plots.stacked_bars(
        actions, {r: [rejected.get(a, {}).get(r, 0) for a in actions] for r in reasons},
        "candidates rejected", "why candidates were rejected, per action"))
    return [table(["action", "accepted", "contact ratio", *[f"rejected: {r}" for r in reasons]], rows,
                  "candidates accepted and rejected, per action"), image(plot, "rejection reasons per action")]


def pseudo_label(up: Upstream, figures: Figures) -> Section:
    m = up.metrics
    section = Section("pseudo_label")
    section.add(key_figures([
        *[[f"classifier accuracy, {split}", percent(up.metric(f"accuracy_{split}"), 2),
           percent(paper.CLASSIFIER_ACCURACY[split], 2)] for split in ("train", "val", "test")],
        ["precision of the accepted pseudo-labels", percent(up.metric("precision_accepted")), NO_PAPER],
        ["coverage of the unlabelled pool", percent(up.metric("coverage")), NO_PAPER],
        ["accept everything: precision", percent(up.metric("baseline_accept_all_precision")), NO_PAPER],
        ["rounds", number(up.metric("rounds"), "{:.0f}"), NO_PAPER]]))
    section.add(heading("confusion matrix (test split)"),
                image(figures.copy(up.artifact / pseudo_label_layout.CONFUSION_PNG, "pseudo_label-confusion"),
                      "pseudo_label's confusion matrix on the test split"))
    rounds = (up.json(pseudo_label_layout.ROUNDS) or {}).get("rounds", [])
    section.add(heading("per-class thresholds"), _thresholds(rounds))
    section.add(heading("precision and coverage per round"), *_per_round(m, len(rounds), figures))
    section.add(heading("validation sheets"), _reviews(m, len(rounds)), _sheet_links(up, figures))
    return section


def _thresholds(rounds: list[dict]) -> Html:
    if not rounds:
        return paragraph(missing())
    header = ["class", *[f"round {r['round']}: threshold (val n)" for r in rounds]]
    by_class = [{t["class"]: t for t in r["thresholds"]} for r in rounds]
    rows = []
    for c, name in enumerate(AFFORDANCES):
        cells = []
        for thresholds in by_class:
            t = thresholds.get(c)
            cells.append(missing() if t is None else Html(f"{number(t['value'], '{:.4f}')} ({t['n']})"))
        rows.append([name, *cells])
    return table(header, rows, "3σ thresholds: mean − 3·std of the class's val confidences (val n: how many)")


def _per_round(m: dict, count: int, figures: Figures) -> list[Html]:
    if not count:
        return [paragraph(missing())]
    numbers = list(range(1, count + 1))
    columns = {"precision (accepted)": "precision_accepted", "precision (new this round)": "precision_new",
               "coverage": "coverage", "accepted (total)": "accepted_total"}
    rows = [[k, *[number(m.get(f"round{k}_{column}"), "{:.0f}" if column == "accepted_total" else "{:.3f}")
                  for column in columns.values()]] for k in numbers]
    rows.append(["accept everything", number(m.get("baseline_accept_all_precision")), dash(),
                 number(m.get("baseline_accept_all_coverage")), dash()])
    plot = figures.save("pseudo_label-rounds", plots.lines(numbers, {
        "precision (accepted)": [m.get(f"round{k}_precision_accepted") for k in numbers],
        "coverage": [m.get(f"round{k}_coverage") for k in numbers],
        "accept everything: precision": [m.get("baseline_accept_all_precision")] * count},
        "round", "share", "precision and coverage per round"))
    return [table(["round", *columns], rows),
            image(plot, "precision and coverage per round, beside accepting everything")]


def _reviews(m: dict, count: int) -> Html:
    rows = []
    for k in range(1, count + 1):
        if m.get(f"round{k}_verdicts_correct") is None:
            rows.append([k, *[missing("not reviewed")] * 4])
            continue
        interval = Html(f"{number(m.get(f'round{k}_wilson95_low'))} – {number(m.get(f'round{k}_wilson95_high'))}")
        rows.append([k, number(m.get(f"round{k}_verdicts_correct"), "{:.0f}"),
                     number(m.get(f"round{k}_verdicts_wrong"), "{:.0f}"),
                     number(m.get(f"round{k}_validated_precision")), interval])
    return table(["round", "correct", "wrong", "validated precision", "Wilson 95 % interval"], rows,
                 "annotators' verdicts on each round's sheet")


def _sheet_links(up: Upstream, figures: Figures) -> Html:
    sheets = up.files(pseudo_label_layout.SHEET_HTML.format(round="*"))
    if not sheets:
        return paragraph(missing())
    copies = []
    for sheet in sheets:
        copy = figures.copy_sheet(sheet, f"pseudo_label-{sheet.name}")
        copies.append((copy, f"{sheet.stem} (open it to review; save puts the verdicts in reviews/)"))
    return links(copies)


def instructions(up: Upstream, params) -> Section:
    m = up.metrics
    section = Section("instructions")
    section.add(key_figures([
        ["instructions", number(up.metric("instructions"), "{:.0f}"), NO_PAPER],
        ["samples with a class (with instructions)", number(up.metric("samples_with_class"), "{:.0f}"), NO_PAPER],
        ["distinct texts", number(up.metric("distinct_texts"), "{:.0f}"), NO_PAPER],
        ["from templates / from the LLM", Html(f"{number(up.metric('instructions_template'), '{:.0f}')} / "
                                               f"{number(up.metric('instructions_llm'), '{:.0f}')}"), NO_PAPER],
        ["phrasings: seen / held out / handwritten",
         Html(" / ".join(number(up.metric(f"instructions_{p}"), "{:.0f}") for p in instructions_layout.PHRASINGS)),
         NO_PAPER]]))
    section.add(paragraph('the paper\'s examples: "Grip the handle of the mug." "Wrap your hand around the mug." '
                          '"Support the mug to prevent spills." "Press the dispenser to avoid over-pouring." '
                          '"Twist the bottle to open it."'))
    examples = _examples(up, params.examples_per_action)
    rows = [[name, number(m.get(f"instructions_{name}"), "{:.0f}"), number(m.get(f"distinct_texts_{name}"), "{:.0f}"),
             Html("<br>".join(_quote(t) for t in examples.get(name, []))) or missing()]
            for name in [AFFORDANCES[a] for a in ACTIONS] + ["Null", "No-grasp"]]
    section.add(heading("per action"), table(["class", "instructions", "distinct phrasings", "examples"], rows))
    section.add(heading("LLM"), _llm(up))
    return section


def _quote(text: str) -> str:
    return html.escape(f"“{text}”")


def _examples(up: Upstream, per_action: int) -> dict[str, list[str]]:
    """Per class, `per_action` distinct texts spread evenly over the sorted set (the same on every build)."""
    rows = up.table(instructions_layout.INSTRUCTIONS_TABLE, ["label", "text"])
    if rows is None:
        return {}
    out = {}
    for label in np.unique(rows["label"]):
        texts = sorted(set(rows["text"][rows["label"] == label]))
        picks = np.linspace(0, len(texts) - 1, min(per_action, len(texts))).round().astype(int)
        out[AFFORDANCES[int(label)]] = [texts[i] for i in picks]
    return out


def _llm(up: Upstream) -> Html:
    if not up.param("llm_url"):
        return paragraph("not run: the templates wrote every instruction (no llm_url)")
    fallbacks = keyed(up.metrics, "llm_fallback_")
    rows = [["requests", number(up.metric("llm_requests"), "{:.0f}")],
            ["cache hits", number(up.metric("llm_cache_hits"), "{:.0f}")],
            ["instructions from the LLM", number(up.metric("instructions_llm"), "{:.0f}")],
            *[[f"fallback to templates: {reason.replace('_', ' ')}", number(v, "{:.0f}")]
              for reason, v in sorted(fallbacks.items())]]
    return table(["", "count"], rows, f"LLM {up.param('llm_model')}")

