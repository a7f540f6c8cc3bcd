"""`graspline`: run the DAG, sweep a stage over seeds and params, inspect and verify its artifacts;
simulate reviews, run Table 1's ablation, measure speed."""
from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
from pathlib import Path

from pipeline.lockfile import LOCK_FILE
from schemas.errors import GrasplineError, ProfileError, StageFailed


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="graspline", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)

    def store(sp, what="artifact store"):
        sp.add_argument("--store", default=None, help=f"{what} (default: $GRASPLINE_STORE or ./artifacts)")
        return sp

    def common(sp):
        sp.add_argument("--profile", default="default", help="tiny | default | full (default: default)")
        store(sp)
        sp.add_argument("--param", action="append", default=[], metavar="STAGE.FIELD=VALUE",
                        help="override one stage param (repeatable); STAGE.seed=K sets a stage's seed")
        sp.add_argument("--mano-model", default=None, metavar="PATH",
                        help="MANO_RIGHT.pkl, for sources with MANO hands (default: $GRASPLINE_MANO_MODEL)")
        return sp

    def building(sp):
        sp.add_argument("--jobs", type=int, default=None,
                        help="threads the stages running side by side may use together (default: cores)")
        sp.add_argument("--executor", default="local", choices=("local", "ray"))
        sp.add_argument("--workers", type=int, default=None,
                        help="most shard workers one stage may use (default: --jobs)")
        sp.add_argument("--ray-address", default=None, help="join this Ray cluster (default: start a local one)")
        return sp

    run = building(common(sub.add_parser(
        "run", help="build the named stages (default: all) and what is stale upstream")))
    run.add_argument("stages", nargs="*")
    run.add_argument("--force", action="store_true", help="rebuild the named stages even if up to date")
    sweep = building(common(sub.add_parser(
        "sweep", help="build a stage for every combination of seeds and param values; a table of its metrics")))
    sweep.add_argument("stage")
    sweep.add_argument("--seeds", default=None, help="comma-separated seeds (default: the profile's)")
    sweep.add_argument("--metrics", default=".", metavar="REGEX", help="metrics to tabulate (default: all)")
    sweep.epilog = ("--param STAGE.FIELD=v1,v2 sweeps the named stage's field over the values "
                    "(tuple-valued fields: separate the alternatives with ';')")
    status = common(sub.add_parser("status", help="each stage: up to date, stale (why) or missing"))
    status.add_argument("--against-lock", action="store_true",
                        help=f"compare every stage's key and bytes with {LOCK_FILE}")
    show = common(sub.add_parser("show", help="the current artifact's manifest as JSON"))
    show.add_argument("stage")
    path = common(sub.add_parser("path", help="where a stage's artifact for the current code is (report: its page)"))
    path.add_argument("stage")
    common(sub.add_parser("verify", help="re-hash every file of the current artifacts"))
    common(sub.add_parser("lock", help=f"write every stage's key and artifact digest to {LOCK_FILE}"))
    common(sub.add_parser("dag", help="the stages and what each reads"))
    log = common(sub.add_parser("log", help="a stage's build history: when, how long, beside what"))
    log.add_argument("stage")
    gc = common(sub.add_parser("gc", help="delete artifacts no profile points at and no lock names"))
    gc.add_argument("--dry-run", action="store_true")

    review = common(sub.add_parser(
        "review-simulate", help="fill a pseudo_label round's verdict file from the sealed truth (synthetic world)"))
    review.add_argument("--round", type=int, default=None, metavar="K",
                        help="round whose sheet to review (default: the first not reviewed)")
    review.add_argument("--reviews", default=None, metavar="DIR",
                        help="verdict folder (default: the artifact's `reviews` param)")
    review.add_argument("--overwrite", action="store_true", help="replace an existing verdict file")
    images = common(sub.add_parser(
        "review-simulate-images", help="simulated verdicts on action_segmentation's sheet (synthetic world)"))
    images.add_argument("--annotators", type=int, default=24, metavar="N", help="simulated annotators (default: 24)")
    images.add_argument("--careless-share", type=float, default=0.2, metavar="SHARE",
                        help="share of annotators who answer at random (default: 0.2)")
    images.add_argument("--seed", type=int, default=0, metavar="K", help="seed of the annotators' choices (default: 0)")
    images.add_argument("--out", default=None, metavar="CSV",
                        help="CSV to write (default: simulated.csv in the artifact's reviews folder)")
    building(common(sub.add_parser(
        "ablation", help="Table 1's rows as action_affordance builds, then a table of their figures")))
    grasp = store(sub.add_parser("grasp", help="grasps for your own mesh and instruction, from the trained generator"))
    grasp.add_argument("--mesh", required=True, metavar="PATH", help="OBJ, STL, PLY or GLB, in metres (see --scale)")
    grasp.add_argument("--instruction", required=True, metavar="TEXT", help='e.g. "Hold the mug by its handle."')
    grasp.add_argument("--n", type=int, default=16, help="grasps to generate (default: 16)")
    grasp.add_argument("--profile", default="default", help="whose artifacts to use (default: default)")
    grasp.add_argument("--out", default=None, metavar="DIR", help="output folder (default: grasps/<mesh name>)")
    grasp.add_argument("--up", default="z", metavar="AXIS",
                       help="the mesh's up axis: z, y, x, or auto (a guess from its resting pose; default: z)")
    grasp.add_argument("--scale", type=float, default=1.0, help="multiply the mesh's coordinates (mm: 0.001)")
    grasp.add_argument("--action", default=None, metavar="CLASS",
                       help="judge every grasp as this class (default: the classifier's class of each)")
    grasp.add_argument("--refine", type=int, default=0, metavar="STEPS",
                       help="refine each grasp for STEPS of ingest's grasp energy towards the predicted region "
                            "before judging it (default: 0; 100 is the stage's refined test set)")
    bench = store(sub.add_parser("bench", help="measure speed; one JSON per benchmark in bench/results/"),
                  what="the store whose built default DAG `engine` times a no-op run of; the others use temporary ones")
    bench.add_argument("names", nargs="*", metavar="NAME",
                       help="engine, ingest, importers, pseudo_label, point_affordance, grasp_model, execute, "
                            "image_branch (default: all)")
    return p


def _overrides(pairs: list[str]) -> dict[str, dict[str, str]]:
    out: dict[str, dict[str, str]] = {}
    for pair in pairs:
        target, sep, value = pair.partition("=")
        stage, dot, field = target.partition(".")
        if not (sep and dot and stage and field):
            raise ProfileError(f"--param {pair!r}: expected STAGE.FIELD=VALUE")
        out.setdefault(stage, {})[field] = value
    return out


def _store_path(args) -> Path:
    return Path(args.store or os.environ.get("GRASPLINE_STORE") or "artifacts")


def _engine(args, overrides: dict | None = None):
    from pipeline.registry import load_dag
    from pipeline.runner import Engine
    from pipeline.store import Store

    store = Store(_store_path(args))
    if args.mano_model:  # stages read it from the environment, as the shard workers inherit it
        os.environ["GRASPLINE_MANO_MODEL"] = str(Path(args.mano_model).expanduser().resolve())
    extra = {}
    if hasattr(args, "jobs"):  # the commands that build (`building()` gave them the options)
        extra = dict(executor=args.executor, workers=args.workers, ray_address=args.ray_address, jobs=args.jobs)
    overrides = _overrides(args.param) if overrides is None else overrides
    return Engine(load_dag(), store, args.profile, overrides, **extra)


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    try:
        return COMMANDS[args.command](args) or 0
    except GrasplineError as e:
        if isinstance(e, StageFailed) and e.traceback:
            print(e.traceback, file=sys.stderr)
        print(f"graspline: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("graspline: interrupted; finished shards are kept, rerun to resume", file=sys.stderr)
        return 130


def cmd_run(args):
    engine = _engine(args)
    for outcome in engine.run(args.stages or None, force=args.force):
        page = engine.store.artifact_dir(outcome.name, outcome.key) / "index.html"
        if page.is_file():   # a stage whose artifact is a page to read (the report): where it is
            print(f"{outcome.name}: open {page.resolve().as_uri()}")


def cmd_sweep(args):
    from pipeline.sweep import sweep

    sweep(args, lambda overrides: _engine(args, overrides), _overrides(args.param))


def cmd_status(args):
    engine = _engine(args)
    if args.against_lock:
        return _status_against_lock(engine)
    for name in engine.dag.stages:
        state, detail = engine.status(name)
        last = _last_build(engine, name, detail) if state == "up to date" else ""
        print(f"{name}: {state} ({detail}){last}")
    engine.save_caches()


def _last_build(engine, name: str, key: str) -> str:
    builds = [r for r in engine.store.history(name) if r.get("key") == key and r.get("event") == "ran"]
    if not builds or "seconds" not in builds[-1]:
        return ""
    r = builds[-1]
    beside = f", beside {', '.join(r['alongside'])}" if r.get("alongside") else ""
    return f"; built {r.get('started', r['time'])} in {r['seconds']:.1f} s{beside}"


def _status_against_lock(engine) -> int:
    from pipeline import lockfile
    from pipeline.build import cpu_model

    locked = lockfile.read(Path(LOCK_FILE)).get(engine.profile, {})
    rows = lockfile.compare(engine, locked, cpu_model())
    for name, _, said in rows:
        print(f"{name}: {said}")
    if all(matches for _, matches, _ in rows):
        differ = sum("bytes differ" in said for _, _, said in rows)
        print(f"all stages match {LOCK_FILE} [{engine.profile}] by key"
              + (f"; {differ} with other bytes" if differ else ""))
    engine.save_caches()
    return 0


def cmd_show(args):
    engine = _engine(args)
    print(json.dumps(engine.store.current_artifact(args.stage, engine.profile).manifest, indent=1, sort_keys=True))


def cmd_path(args):
    """The artifact the code and profile plan now, when it is built (a stale one is not the answer)."""
    engine = _engine(args)
    if args.stage not in engine.dag.stages:
        raise GrasplineError(f"unknown stage {args.stage!r}; known: {', '.join(engine.dag.stages)}")
    key = engine.plan(args.stage).key
    if engine.store.problem(args.stage, key) is not None:
        raise GrasplineError(f"{args.stage} is not built for the current code and profile {args.profile!r} "
                             f"(key {key}); run `graspline run {args.stage} --profile {args.profile}`")
    folder = engine.store.artifact_dir(args.stage, key).resolve()
    page = folder / "index.html"
    print(page if page.is_file() else folder)
    engine.save_caches()


def cmd_verify(args):
    engine = _engine(args)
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


def cmd_lock(args):
    from pipeline import lockfile

    engine = _engine(args)
    path = Path(LOCK_FILE)
    data = lockfile.read(path)
    data[engine.profile] = lockfile.entries(engine)
    path.write_text(json.dumps(data, indent=1, sort_keys=True) + "\n")
    digested = sum("digest" in e for e in data[engine.profile].values())
    print(f"wrote {path} [{engine.profile}]: {len(data[engine.profile])} stages, {digested} with their bytes' digest")
    engine.save_caches()


def cmd_dag(args):
    engine = _engine(args)
    for name, stage in engine.dag.stages.items():
        reads = ", ".join(stage.upstream) or "(source)"
        print(f"{name:20s} <- {reads}")


def cmd_log(args):
    engine = _engine(args)
    for r in engine.store.history(args.stage):
        why = f" ({r['why']})" if r.get("why") else ""
        took = f" in {r['seconds']:.1f} s" if "seconds" in r else ""
        beside = f", beside {', '.join(r['alongside'])}" if r.get("alongside") else ""
        threads = f" [{r['threads']} thread(s), {r['workers']} worker(s)]" if "threads" in r else ""
        print(f"{r['time']} [{r['profile']}] {r['event']} {r['key']}{why}{took}{threads}{beside}")


def cmd_gc(args):
    from pipeline import lockfile
    from pipeline.locking import is_locked

    engine = _engine(args)
    keep = {name: set(engine.store.current(name).values()) for name in engine.dag.stages}
    for profile_entries in lockfile.read(Path(LOCK_FILE)).values():
        for name, entry in profile_entries.items():
            keep.setdefault(name, set()).add(entry["key"])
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


def cmd_review_simulate(args):
    from stages.pseudo_label.simulate_review import SIMULATED, simulate

    engine = _engine(args)
    path, n, wrong = simulate(engine.store, engine.profile, round_number=args.round, reviews=args.reviews,
                              overwrite=args.overwrite)
    print(f"review-simulate: wrote {path}: {n} verdicts ({wrong} wrong), annotator {SIMULATED!r}; "
          "rerun pseudo_label to apply them")


def cmd_review_simulate_images(args):
    from stages.action_segmentation.simulate import write_verdicts

    engine = _engine(args)
    path, n = write_verdicts(engine.store, engine.profile, annotators=args.annotators,
                             careless_share=args.careless_share, seed=args.seed,
                             out=Path(args.out) if args.out else None)
    print(f"review-simulate-images: wrote {n} simulated verdicts to {path}", file=sys.stderr)


def cmd_ablation(args):
    from stages.action_affordance.ablation import ablation

    ablation(lambda overrides: _engine(args, overrides), _overrides(args.param))


def cmd_grasp(args):
    from pipeline.store import Store
    from stages.grasp_model.user import grasp

    out = Path(args.out) if args.out else Path("grasps") / Path(args.mesh).stem
    lines = grasp(Store(_store_path(args)), args.profile, Path(args.mesh), args.instruction, args.n, out,
                  up=args.up, scale=args.scale, action=args.action, refine_steps=args.refine,
                  log=lambda m: print(m, file=sys.stderr))
    print("\n".join(lines))
    print(f"graspline grasp: wrote {out}", file=sys.stderr)


def cmd_bench(args):
    from bench import measure

    # bench.engine times a no-op of the DAG built in this store; it reads it from the environment,
    # as its `graspline` subprocesses would
    os.environ["GRASPLINE_STORE"] = str(_store_path(args).resolve())
    measure(args.names)


COMMANDS = {"run": cmd_run, "sweep": cmd_sweep, "status": cmd_status, "show": cmd_show, "path": cmd_path,
            "verify": cmd_verify, "lock": cmd_lock, "dag": cmd_dag, "log": cmd_log, "gc": cmd_gc,
            "review-simulate": cmd_review_simulate, "review-simulate-images": cmd_review_simulate_images,
            "ablation": cmd_ablation, "bench": cmd_bench, "grasp": cmd_grasp}


if __name__ == "__main__":
    sys.exit(main())
