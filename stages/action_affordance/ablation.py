"""Table 1's rows that apply here (`make ablation`): action_affordance with and without the second
pathway and the size head, and on one view per object ("no repeated objects"); each row is an
ordinary run of the stage (its own key, reused when up to date), then one table of their figures.

    python -m stages.action_affordance.ablation [--profile P] [--store DIR] [--param STAGE.FIELD=VALUE ...]
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

ROWS = (
    ("2path+size", {"pathways": "2", "size_head": "true"}),
    ("2path+size, no repeated objects", {"pathways": "2", "size_head": "true", "views_per_object": "1"}),
    ("2path", {"pathways": "2", "size_head": "false"}),
    ("1path+size", {"pathways": "1", "size_head": "true"}),
    ("1path", {"pathways": "1", "size_head": "false"}),
)
COLUMNS = ("rmse_mean", "pearson_r_mean", "accuracy_mean", "ceiling_accuracy_mean", "random_accuracy_mean")


def main(argv=None) -> int:
    from pipeline.registry import load_dag
    from pipeline.runner import Engine
    from pipeline.store import Store

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--profile", default="default")
    ap.add_argument("--store", default=None)
    ap.add_argument("--param", action="append", default=[], metavar="STAGE.FIELD=VALUE")
    args = ap.parse_args(argv)
    store = Store(Path(args.store or os.environ.get("GRASPLINE_STORE") or "artifacts"))
    base: dict[str, dict[str, str]] = {}
    for pair in args.param:
        name, _, value = pair.partition("=")
        stage, _, field = name.partition(".")
        base.setdefault(stage, {})[field] = value
    table = []
    for label, row in ROWS:
        overrides = {**base, "action_affordance": {**base.get("action_affordance", {}), **row}}
        engine = Engine(load_dag(), store, args.profile, overrides)
        (outcome,) = [o for o in engine.run(["action_affordance"], report=lambda line: print(line, file=sys.stderr))
                      if o.name == "action_affordance"]
        metrics = store.artifact("action_affordance", outcome.key).metrics
        table.append({"model": label, "key": outcome.key, **{c: metrics[c] for c in COLUMNS}})
    # point the profile back at the plain build (the "1path" row's key when the defaults are unchanged)
    Engine(load_dag(), store, args.profile, base).run(["action_affordance"], report=lambda line: None)
    print("| model | RMSE | r | accuracy (%) | noise ceiling (%) | random (%) |")
    print("|---|---|---|---|---|---|")
    for r in table:
        print(f"| {r['model']} | {r['rmse_mean']:.2f} | {r['pearson_r_mean']:.3f} | {100 * r['accuracy_mean']:.2f} | "
              f"{100 * r['ceiling_accuracy_mean']:.2f} | {100 * r['random_accuracy_mean']:.2f} |")
    out = store.root / "action_affordance" / f"ablation-{args.profile}.json"
    out.write_text(json.dumps(table, indent=1) + "\n")
    print(f"wrote {out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
