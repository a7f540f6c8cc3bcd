"""Table 1's rows that apply here (`make ablation`): action_affordance with and without the second
pathway and the size head, and on one view per object ("no repeated objects"); each row is an
ordinary run of the stage (its own key, reused when up to date), then one table of their figures.

    graspline ablation [--profile P] [--store DIR] [--param STAGE.FIELD=VALUE ...] [--jobs N] [--workers N]
"""
from __future__ import annotations

import json
import sys
from collections.abc import Callable
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from pipeline.runner import Engine

ROWS = (
    ("2path+size", {"pathways": "2", "size_head": "true"}),
    ("2path+size, no repeated objects", {"pathways": "2", "size_head": "true", "views_per_object": "1"}),
    ("2path", {"pathways": "2", "size_head": "false"}),
    ("1path+size", {"pathways": "1", "size_head": "true"}),
    ("1path", {"pathways": "1", "size_head": "false"}),
)
COLUMNS = ("rmse_mean", "pearson_r_mean", "accuracy_mean", "ceiling_accuracy_mean", "random_accuracy_mean")


def ablation(make_engine: Callable[[dict], Engine], overrides: dict[str, dict[str, str]]) -> list[dict]:
    """Build action_affordance for every row of ROWS on top of `overrides` (each with the engine that
    `make_engine(its overrides)` gives), print their table and write it beside the stage's artifacts."""
    table = []
    for label, row in ROWS:
        engine = make_engine({**overrides, "action_affordance": {**overrides.get("action_affordance", {}), **row}})
        (outcome,) = [o for o in engine.run(["action_affordance"], report=lambda line: print(line, file=sys.stderr))
                      if o.name == "action_affordance"]
        metrics = engine.store.artifact("action_affordance", outcome.key).metrics
        table.append({"model": label, "key": outcome.key, **{c: metrics[c] for c in COLUMNS}})
    # point the profile back at the plain build (the "1path" row's key when the defaults are unchanged)
    base = make_engine(overrides)
    base.run(["action_affordance"], report=lambda line: None)
    print("| model | RMSE | r | accuracy (%) | noise ceiling (%) | random (%) |")
    print("|---|---|---|---|---|---|")
    for r in table:
        print(f"| {r['model']} | {r['rmse_mean']:.2f} | {r['pearson_r_mean']:.3f} | {100 * r['accuracy_mean']:.2f} | "
              f"{100 * r['ceiling_accuracy_mean']:.2f} | {100 * r['random_accuracy_mean']:.2f} |")
    out = base.store.stage_dir("action_affordance") / f"ablation-{base.profile}.json"
    out.write_text(json.dumps(table, indent=1) + "\n")
    print(f"wrote {out}", file=sys.stderr)
    return table
