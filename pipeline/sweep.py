"""`graspline sweep STAGE --seeds 0,1,2 [--param STAGE.FIELD=v1,v2 …] [--metrics REGEX]`

Builds the stage for every combination of its seeds and swept param values (whatever is built is
reused; the combinations build side by side within `--jobs`), then tabulates the chosen metrics per
combination over the seeds: mean, sd (sample, n − 1), min, max. The table is printed and written as
JSON and CSV under `<store>/sweeps/`.
"""
from __future__ import annotations

import csv
import dataclasses
import hashlib
import itertools
import json
import re
import statistics
import typing

from pipeline.keys import canonical_json
from pipeline.profiles import SEED
from schemas.errors import ProfileError, StageFailed

STATISTICS = ("mean", "sd", "min", "max")


def sweep(args, make_engine, overrides: dict[str, dict[str, str]]) -> dict:
    base = make_engine({**overrides, args.stage: {}})
    stage = base.dag.stages.get(args.stage)
    if stage is None:
        raise ProfileError(f"sweep: unknown stage {args.stage!r}; known: {', '.join(base.dag.stages)}")
    grid = _grid(stage, overrides.get(args.stage, {}))
    fixed = {k: v for k, v in overrides.get(args.stage, {}).items() if k not in grid}
    base = make_engine({**overrides, args.stage: fixed})
    seeds = _seeds(args.seeds, base.plan(args.stage).seed)
    combos = [dict(zip(grid, values, strict=True)) for values in itertools.product(*grid.values())]
    engines = {}
    for combo in combos:
        for seed in seeds:
            stage_overrides = {**fixed, **combo, SEED: str(seed)}
            engines[(canonical_json(combo), seed)] = make_engine({**overrides, args.stage: stage_overrides})
    _build_all(base, engines.values(), args.stage)
    rows = _table(engines, args.stage, combos, seeds, re.compile(args.metrics))
    return _write(base, args.stage, rows, seeds)


def _seeds(text: str | None, default: int) -> list[int]:
    if not text:
        return [default]
    try:
        return [int(s) for s in text.split(",") if s.strip()]
    except ValueError:
        raise ProfileError(f"--seeds {text!r}: expected comma-separated integers") from None


def _grid(stage, stage_overrides: dict[str, str]) -> dict[str, list[str]]:
    """The swept fields: those given several values (',' between them; ';' for tuple-valued fields)."""
    hints = typing.get_type_hints(stage.params)
    fields = {f.name for f in dataclasses.fields(stage.params)}
    grid = {}
    for name, value in stage_overrides.items():
        if name == SEED or name not in fields:
            continue
        separator = ";" if typing.get_origin(hints[name]) is tuple else ","
        values = [v for v in value.split(separator) if v != ""]
        if len(values) > 1:
            grid[name] = values
    return grid


def _build_all(base, engines, stage_name: str) -> None:
    """One scheduler run over every combination's stale stages (shared upstream built once)."""
    requests, outcomes = {}, {}
    for engine in engines:
        done, todo = engine.requests([stage_name], False, print)
        outcomes.update(done)
        for request in todo:
            requests.setdefault(request.id, request)
    try:
        outcomes.update(base.build(list(requests.values())))
    finally:
        for engine in engines:
            engine.save_caches()
    failed = [o for o in outcomes.values() if o.event in ("failed", "not built")]
    if failed:
        raise StageFailed("sweep: " + "; ".join(f"{o.name} {o.key}: {o.event} ({o.why})" for o in failed),
                          "\n".join(o.traceback for o in failed if o.traceback) or None)


def _table(engines, stage_name, combos, seeds, pattern) -> list[dict]:
    rows = []
    for combo in combos:
        per_seed = []
        for seed in seeds:
            engine = engines[(canonical_json(combo), seed)]
            key = engine.plan(stage_name).key
            per_seed.append((seed, key, engine.store.artifact(stage_name, key).metrics))
        names = sorted({m for _, _, metrics in per_seed for m in metrics if pattern.search(m)})
        for metric in names:
            values = [metrics[metric] for _, _, metrics in per_seed if metric in metrics]
            rows.append({**combo, "metric": metric, "n": len(values), **_stats(values),
                         "values": dict(zip((str(s) for s, _, _ in per_seed), values, strict=False)),
                         "keys": [k for _, k, _ in per_seed]})
    return rows


def _stats(values: list[float]) -> dict[str, float]:
    finite = [float(v) for v in values if v == v]  # NaN: a figure undefined for that seed
    if not finite:
        return dict.fromkeys(STATISTICS, float("nan"))
    sd = statistics.stdev(finite) if len(finite) > 1 else 0.0
    return {"mean": statistics.fmean(finite), "sd": sd, "min": min(finite), "max": max(finite)}


def _write(base, stage_name: str, rows: list[dict], seeds: list[int]) -> dict:
    swept = [k for k in (rows[0] if rows else {}) if k not in ("metric", "n", "values", "keys", *STATISTICS)]
    name = hashlib.sha256(canonical_json(sorted(k for r in rows for k in r["keys"])).encode()).hexdigest()[:12]
    folder = base.store.root / "sweeps"
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{stage_name}-{name}"
    report = {"stage": stage_name, "profile": base.profile, "seeds": seeds, "swept": swept, "rows": rows}
    path.with_suffix(".json").write_text(json.dumps(report, indent=1, sort_keys=True) + "\n")
    columns = [*swept, "metric", "n", *STATISTICS]
    with open(path.with_suffix(".csv"), "w", newline="") as f:
        writer = csv.DictWriter(f, columns, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)
    _print(rows, columns, seeds)
    print(f"wrote {path}.json and .csv")
    return report


def _print(rows: list[dict], columns: list[str], seeds: list[int]) -> None:
    print(f"seeds {', '.join(map(str, seeds))}")
    text = [[_cell(r[c]) for c in columns] for r in rows]
    widths = [max(len(c), *(len(t[i]) for t in text)) if text else len(c) for i, c in enumerate(columns)]
    print("  ".join(c.ljust(w) for c, w in zip(columns, widths, strict=True)))
    for t in text:
        print("  ".join(v.ljust(w) for v, w in zip(t, widths, strict=True)))


def _cell(value) -> str:
    return f"{value:.4g}" if isinstance(value, float) else str(value)
