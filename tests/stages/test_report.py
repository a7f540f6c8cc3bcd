"""The report page on hand-made upstream artifacts: stages the DAG lacks say "not run", metrics an artifact
lacks say "not measured" (never a blank cell, never a zero), and what it reads is checked."""
import json
from html.parser import HTMLParser

import pytest

from pipeline.context import Context
from pipeline.progress import Logger
from pipeline.store import Artifact
from schemas.errors import SchemaError
from schemas.report import INDEX, NOT_MEASURED, NOT_RUN, SECTIONS
from stages.report import UPSTREAM
from stages.report.page import number, percent
from stages.report.params import ReportParams
from stages.report.run import run
from stages.report.upstream import split_suffix, spread


class Cells(HTMLParser):
    """Every <td>'s text and every section id of a page."""

    def __init__(self):
        super().__init__()
        self.cells, self.sections, self._cell = [], [], None

    def handle_starttag(self, tag, attrs):
        if tag == "td":
            self._cell = []
        if tag == "section":
            self.sections.append(dict(attrs)["id"])

    def handle_data(self, data):
        if self._cell is not None:
            self._cell.append(data)

    def handle_endtag(self, tag):
        if tag == "td":
            self.cells.append("".join(self._cell).strip())
            self._cell = None


def make_artifact(root, stage, metrics, params=None, files=None):
    folder = root / stage / "k"
    folder.mkdir(parents=True)
    manifest = {"stage": stage, "key": "k", "components": {"code": {f"stages/{stage}/run.py": "ab"}},
                "params": params or {}, "timings": {"started": "2026-01-01T00:00:00+0000", "duration_s": 1.5,
                                                    "threads": 1, "workers": 1},
                "host": {"cpu_model": "a CPU", "cpus": 2}, "files": {}}
    (folder / "manifest.json").write_text(json.dumps(manifest))
    (folder / "metrics.json").write_text(json.dumps(metrics))
    for relpath, data in (files or {}).items():
        (folder / relpath).parent.mkdir(parents=True, exist_ok=True)
        (folder / relpath).write_bytes(data)
    return Artifact(stage, "k", folder)


def build(tmp_path, upstream, ablation=None):
    out = tmp_path / "out"
    out.mkdir()
    ablation_path = tmp_path / "ablation.json"
    if ablation is not None:
        ablation_path.write_text(ablation)
    ctx = Context("report", "r", ReportParams(), 0, out, upstream, {"ablation": ablation_path}, None,
                  Logger("report"), profile="tiny")
    run(ctx)
    page = Cells()
    page.feed((out / INDEX).read_text())
    return ctx, page, (out / INDEX).read_text()


def test_a_dag_of_ingest_alone_shows_every_other_section_as_not_run_and_missing_figures_as_not_measured(tmp_path):
    metrics = {"objects": 3, "count_handle-bottle_Handle-grasp": 5, "acceptance_rate_Handle-grasp": 0.5,
               "rejected_Handle-grasp_penetration": 0}
    ingest = make_artifact(tmp_path, "ingest", metrics)
    ctx, page, text = build(tmp_path, {"ingest": ingest})
    assert page.sections == list(SECTIONS)
    assert text.count(f'<span class="missing">{NOT_RUN}</span>') >= 7
    assert NOT_MEASURED in text                          # penetration, displacement … are not in the metrics
    assert all(page.cells), "an empty table cell"
    assert ctx.metrics["stages_reported"] == 1 and ctx.metrics["stages_not_run"] == len(UPSTREAM) - 1
    assert ctx.metrics["sections_not_run"] == len(SECTIONS) - 2   # run and ingest hold results
    assert (ctx.out / "figures" / "ingest-counts.png").stat().st_size > 0   # the heat map of the one count


def test_a_metric_of_zero_shows_as_zero_and_a_missing_one_never_does():
    assert number(0.0) == "0.000" and percent(0.0) == "0.0 %"
    assert NOT_MEASURED in number(None) and NOT_MEASURED in number(float("nan")) and NOT_MEASURED in percent(None)


def test_the_ablation_table_is_shown_when_it_was_run_and_a_malformed_one_is_named(tmp_path):
    row = {"model": "1path", "key": "x", "rmse_mean": 12.5, "pearson_r_mean": 0.5, "accuracy_mean": 0.7,
           "ceiling_accuracy_mean": 0.8, "random_accuracy_mean": 0.5}
    model = make_artifact(tmp_path, "action_affordance", {"rmse_mean": 12.5})
    _, page, text = build(tmp_path, {"action_affordance": model}, ablation=json.dumps([row]))
    assert "1path" in page.cells and "12.50" in page.cells and all(page.cells)
    with pytest.raises(SchemaError, match="ablation.json"):
        build(tmp_path / "bad", {"action_affordance": make_artifact(tmp_path / "bad", "action_affordance", {})},
              ablation='[{"model": "1path"}]')


def test_unreviewed_sheets_say_so_in_every_cell(tmp_path):
    rounds = {"rounds": [{"round": 1, "thresholds": [{"class": 0, "n": 3, "value": 0.9}]}]}
    labels = make_artifact(tmp_path, "pseudo_label", {"round1_precision_accepted": 0.9, "round1_coverage": 0.5},
                           files={"rounds.json": json.dumps(rounds).encode(), "sheets/round-1.html": b"<html></html>"})
    ctx, page, text = build(tmp_path, {"pseudo_label": labels})
    assert page.cells.count("not reviewed") == 4 and all(page.cells)
    assert (ctx.out / "sheets" / "pseudo_label-round-1.html").read_bytes() == b"<html></html>"
    assert 'href="sheets/pseudo_label-round-1.html"' in text


def test_names_with_dashes_split_on_the_known_suffixes():
    assert split_suffix("handle-bottle_Handle-grasp", ["Handle-grasp", "Lift"]) == ("handle-bottle", "Handle-grasp")
    assert split_suffix("mug_Unknown", ["Lift"]) is None
    assert spread(list(range(10)), 4) == [0, 3, 6, 9]
    assert spread([1, 2], 5) == [1, 2]
