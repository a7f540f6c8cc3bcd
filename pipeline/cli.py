"""`graspline`: run the DAG, inspect and verify its artifacts."""
from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
from pathlib import Path

LOCK_FILE = "graspline.lock"


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="graspline", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)

    def common(sp):
        sp.add_argument("--profile", default="default", help="tiny | default | full (default: default)")
        sp.add_argument("--store", default=None, help="artifact store (default: $GRASPLINE_STORE or ./artifacts)")
        sp.add_argument("--param", action="append", default=[], metavar="STAGE.FIELD=VALUE",
                        help="override one stage param (repeatable)")
        sp.add_argument("--mano-model", default=None, metavar="PATH",
                        help="MANO_RIGHT.pkl, for sources with MANO hands (default: $GRASPLINE_MANO_MODEL)")
        return sp

    run = common(sub.add_parser("run", help="build the named stages (default: all) and whatever upstream is stale"))
    run.add_argument("stages", nargs="*")
    run.add_argument("--executor", default="local", choices=("local", "ray"))
    run.add_argument("--workers", type=int, default=None, help="parallel shard workers (default: cores)")
    run.add_argument("--ray-address", default=None, help="join this Ray cluster (default: start a local one)")
    run.add_argument("--force", action="store_true", help="rebuild the named stages even if up to date")
    status = common(sub.add_parser("status", help="each stage: up to date, stale (why) or missing"))
    status.add_argument("--against-lock", action="store_true", help=f"list stages whose key differs from {LOCK_FILE}")
    show = common(sub.add_parser("show", help="the current artifact's manifest as JSON"))
    show.add_argument("stage")
    common(sub.add_parser("verify", help="re-hash every file of the current artifacts"))
    common(sub.add_parser("lock", help=f"write the current key of every stage to {LOCK_FILE}"))
    common(sub.add_parser("dag", help="the stages and what each reads"))
    log = common(sub.add_parser("log", help="a stage's build history"))
    log.add_argument("stage")
    gc = common(sub.add_parser("gc", help="delete artifacts no profile points at and no lock names"))
    gc.add_argument("--dry-run", action="store_true")
    return p


def _overrides(pairs: list[str]) -> dict[str, dict[str, str]]:
    out: dict[str, dict[str, str]] = {}
    for pair in pairs:
        target, sep, value = pair.partition("=")
        stage, dot, field = target.partition(".")
        if not (sep and dot and stage and field):
            raise SystemExit(f"graspline: --param {pair!r}: expected STAGE.FIELD=VALUE")
        out.setdefault(stage, {})[field] = value
    return out


def _engine(args):
    from pipeline.registry import load_dag
    from pipeline.runner import Engine
    from pipeline.store import Store

    store = Store(Path(args.store or os.environ.get("GRASPLINE_STORE") or "artifacts"))
    if args.mano_model:  # stages read it from the environment, as the shard workers inherit it
        os.environ["GRASPLINE_MANO_MODEL"] = str(Path(args.mano_model).resolve())
    extra = {}
    if args.command == "run":
        extra = dict(executor=args.executor, workers=args.workers, ray_address=args.ray_address)
    return Engine(load_dag(), store, args.profile, _overrides(args.param), **extra)


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    from pipeline.profiles import ProfileError
    from pipeline.runner import StageFailed

    try:
        engine = _engine(args)
        return COMMANDS[args.command](engine, args) or 0
    except (StageFailed, ProfileError, KeyError, ValueError) as e:
        message = e.args[0] if isinstance(e, KeyError) and e.args else e
        print(f"graspline: {message}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("graspline: interrupted; finished shards are kept, rerun to resume", file=sys.stderr)
        return 130


def cmd_run(engine, args):
    engine.run(args.stages or None, force=args.force)


def cmd_status(engine, args):
    if args.against_lock:
        locked = _read_lock(engine).get(engine.profile, {})
        changed = [n for n in engine.dag.stages if locked.get(n) != engine.plan(n).key]
        for name in changed:
            print(f"{name}: key {engine.plan(name).key} differs from lock {locked.get(name, '(none)')}")
        if not changed:
            print(f"all stages match {LOCK_FILE} [{engine.profile}]")
        return
    for name in engine.dag.stages:
        state, detail = engine.status(name)
        print(f"{name}: {state} ({detail})")


def cmd_show(engine, args):
    key = engine.store.current(args.stage).get(engine.profile)
    if not key:
        raise ValueError(f"{args.stage}: no artifact for profile {engine.profile!r}; run it first")
    print(json.dumps(engine.store.artifact(args.stage, key).manifest, indent=1, sort_keys=True))


def cmd_verify(engine, args):
    bad = checked = 0
    for name in engine.dag.stages:
        key = engine.store.current(name).get(engine.profile)
        if not key:
            continue
        checked += 1
        problem = engine.store.problem(name, key, deep=True)
        if problem:
            bad += 1
            print(f"{name} {key}: {problem}")
        else:
            print(f"{name} {key}: ok")
    print(f"verified {checked} artifacts: {bad} damaged")
    return 1 if bad else 0


def cmd_lock(engine, args):
    data = _read_lock(engine)
    data[engine.profile] = {n: engine.plan(n).key for n in engine.dag.stages}
    path = Path(LOCK_FILE)
    path.write_text(json.dumps(data, indent=1, sort_keys=True) + "\n")
    print(f"wrote {path} [{engine.profile}]: {len(data[engine.profile])} stages")


def cmd_dag(engine, args):
    for name, stage in engine.dag.stages.items():
        reads = ", ".join(stage.upstream) or "(source)"
        print(f"{name:20s} <- {reads}")


def cmd_log(engine, args):
    for r in engine.store.history(args.stage):
        why = f" ({r['why']})" if r.get("why") else ""
        print(f"{r['time']} [{r['profile']}] {r['event']} {r['key']}{why}")


def cmd_gc(engine, args):
    from pipeline.locking import is_locked

    keep = {name: set(engine.store.current(name).values()) for name in engine.dag.stages}
    for profile_keys in _read_lock(engine).values():
        for name, key in profile_keys.items():
            keep.setdefault(name, set()).add(key)
    freed = 0
    for name in engine.dag.stages:
        stage_dir = engine.store.stage_dir(name)
        doomed = [stage_dir / k for k in engine.store.keys(name) if k not in keep[name]]
        partials = stage_dir / ".partial"
        if partials.is_dir():
            doomed += [p for p in partials.iterdir() if not is_locked(engine.store.lock_path(name, p.name))]
        for path in doomed:
            size = sum(f.stat().st_size for f in path.rglob("*") if f.is_file())
            freed += size
            print(f"{'would delete' if args.dry_run else 'deleting'} {path} ({size / 1e6:.1f} MB)")
            if not args.dry_run:
                shutil.rmtree(path)
    print(f"{'would free' if args.dry_run else 'freed'} {freed / 1e6:.1f} MB")


def _read_lock(engine) -> dict:
    path = Path(LOCK_FILE)
    return json.loads(path.read_text()) if path.exists() else {}


COMMANDS = {"run": cmd_run, "status": cmd_status, "show": cmd_show, "verify": cmd_verify, "lock": cmd_lock,
            "dag": cmd_dag, "log": cmd_log, "gc": cmd_gc}


if __name__ == "__main__":
    sys.exit(main())
