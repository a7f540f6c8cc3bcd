"""The scheduler: stages side by side within --jobs, longest path first, each in its own process;
failures stop only their descendants; seeds and sweeps; declared outputs; errors; the lock's bytes."""
import json
from dataclasses import dataclass

from pipeline.build import BuildSpec
from pipeline.scheduler import Request, Scheduler
from tests.helpers import artifact_hashes, graspline

TINY = ("--profile", "tiny")


def history(store, stage):
    return [json.loads(line) for line in (store / stage / "log.jsonl").read_text().splitlines()]


def seen(store, stage):
    (path,) = [p for p in (store / stage).glob("*/seen.json")]
    return json.loads(path.read_text())


def test_two_branches_side_by_side_give_the_bytes_of_one_at_a_time(tmp_path):
    stages = ("total", "train", "chain_3")
    serial, parallel = tmp_path / "serial", tmp_path / "parallel"
    graspline("run", *stages, *TINY, "--jobs", "1", store=serial)
    out = graspline("run", *stages, *TINY, "--jobs", "2", store=parallel).stdout
    for stage in ("numbers", "total", "train", "chain_0", "chain_3"):
        assert artifact_hashes(parallel, stage) == artifact_hashes(serial, stage), stage
        assert json.loads((serial / stage / "current.json").read_text()) == \
            json.loads((parallel / stage / "current.json").read_text())
    assert out.count(": ran") == 7
    together = {s for r in history(parallel, "train") for s in r.get("alongside", [])}
    assert together, "with 2 jobs the branches must overlap"
    assert all(not r.get("alongside") for r in history(serial, "train"))


def test_each_stage_sees_its_own_threads_and_seeded_rngs_whatever_ran_before(tmp_path):
    store = tmp_path / "store"
    graspline("run", "probe_a", "probe_b", *TINY, "--jobs", "1", "--param", "probe_a.threads=2",
              "--param", "probe_a.disturb=true", store=store)
    a, b = seen(store, "probe_a"), seen(store, "probe_b")
    assert (a["torch_threads"], a["omp"]) == (2, "2") and (b["torch_threads"], b["omp"]) == (1, "1")
    assert b["leftover"] is None  # probe_a's environment change died with its process
    alone = tmp_path / "alone"
    graspline("run", "probe_b", *TINY, store=alone)
    assert seen(alone, "probe_b") == b  # the global draws come from the stage's seed, not from history
    assert a["numpy_draw"] != b["numpy_draw"]  # seeded per stage


def test_a_failing_stage_stops_its_descendants_and_the_others_finish(tmp_path):
    store = tmp_path / "store"
    proc = graspline("run", "total", "chain_2", *TINY, "--param", "numbers.fail_shard=1", store=store, check=False)
    assert proc.returncode == 1
    assert "total: not built (upstream numbers failed)" in proc.stdout
    assert "chain_2: ran" in proc.stdout
    assert "stage 'numbers': shard numbers/1" in proc.stderr.splitlines()[-1]
    assert "not built: total" in proc.stderr.splitlines()[-1]


def _request(name, threads=1, sharded=False, upstream=()):
    spec = BuildSpec(stage=name, key="k", run="m:f", params=None, seed=0, profile="tiny", components={},
                     input_paths={}, outputs=(), store_root="", threads=threads, workers=1)
    return Request(f"{name}@k", spec, tuple(f"{u}@k" for u in upstream), threads, sharded)


@dataclass
class _Job:
    slots: int


def test_longest_remaining_path_starts_first_and_threads_stay_within_jobs():
    short, long_, wide, sharded = (_request("short"), _request("long"), _request("wide", threads=2),
                                   _request("sharded", sharded=True))
    scheduler = Scheduler(jobs=2, max_workers=4, remaining={"short@k": 1, "long@k": 9, "wide@k": 5, "sharded@k": 3})
    order = {r.id: i for i, r in enumerate([short, long_, wide, sharded])}
    pending = {r.id: r for r in (short, long_, wide, sharded)}
    chosen = scheduler._choose(pending, {}, {}, order)
    assert [(r.spec.stage, w) for r, w in chosen] == [("long", 1), ("sharded", 1)]  # wide does not fit beside long
    chosen = scheduler._choose({"wide@k": wide, "sharded@k": sharded}, {}, {}, order)
    assert [(r.spec.stage, w) for r, w in chosen] == [("wide", 1)]
    # alone, a sharded stage takes the free threads as workers; a stage wider than --jobs runs alone
    assert [(r.spec.stage, w) for r, w in scheduler._choose({"sharded@k": sharded}, {}, {}, order)] == [("sharded", 2)]
    huge = _request("huge", threads=8)
    assert [r.spec.stage for r, _ in scheduler._choose({"huge@k": huge}, {}, {}, {"huge@k": 0})] == ["huge"]
    assert scheduler._choose({"huge@k": huge}, {"x": _Job(1)}, {}, {"huge@k": 0}) == []


def test_seed_param_keys_a_second_artifact_beside_the_first(tmp_path):
    store = tmp_path / "store"
    graspline("run", "total", *TINY, store=store)
    graspline("run", "total", *TINY, "--param", "numbers.seed=1", store=store)
    assert len(list(store.glob("numbers/*/manifest.json"))) == 2
    assert len(list(store.glob("total/*/manifest.json"))) == 2
    manifests = [json.loads(p.read_text()) for p in store.glob("numbers/*/manifest.json")]
    assert sorted(m["components"]["seed"] for m in manifests) == [0, 1]
    assert len({m["metrics"]["mean"] for m in manifests}) == 2


def test_sweep_builds_every_combination_once_and_tabulates_over_seeds(tmp_path):
    store = tmp_path / "store"
    args = ("sweep", "numbers", *TINY, "--seeds", "0,1", "--param", "numbers.n=20,24", "--metrics", "^(count|mean)$")
    first = graspline(*args, store=store).stdout
    assert first.count("numbers: ran") == 4
    (table,) = store.glob("sweeps/numbers-*.json")
    rows = json.loads(table.read_text())["rows"]
    assert sorted((r["mean"], r["sd"], r["n"]) for r in rows if r["metric"] == "count") == [(20, 0, 2), (24, 0, 2)]
    means = [r for r in rows if r["metric"] == "mean"]
    assert len(means) == 2 and all(r["min"] <= r["mean"] <= r["max"] and r["sd"] > 0 for r in means)
    assert (store / "sweeps" / table.with_suffix(".csv").name).exists()
    second = graspline(*args, store=store).stdout
    assert "ran" not in second and second.count("up to date") == 4


def test_outputs_that_break_their_declaration_fail_the_stage_and_commit_nothing(tmp_path):
    store = tmp_path / "store"
    for mistake, said in (("missing-file", "notes.txt: missing"),
                          ("missing-column", "table.parquet: column 'score' missing"),
                          ("type", "table.parquet: column 'score' has type int32, declared float"),
                          ("nan", "table.parquet: column 'score' holds 1 NaN")):
        proc = graspline("run", "declared", *TINY, "--param", f"declared.mistake={mistake}", store=store, check=False)
        assert proc.returncode == 1 and said in proc.stderr and "stage 'declared'" in proc.stderr, proc.stderr
        assert "Traceback" not in proc.stderr
    assert list(store.glob("declared/*/manifest.json")) == []
    graspline("run", "declared", *TINY, store=store)


def test_a_bad_param_is_said_to_come_from_the_command_line(tmp_path):
    proc = graspline("run", "numbers", *TINY, "--param", "numbers.n=many", store=tmp_path, check=False)
    assert proc.returncode == 1
    assert proc.stderr.strip() == "graspline: --param: numbers.n: 'many' is not a valid int"


def test_a_bug_in_a_stage_shows_its_traceback(tmp_path):
    proc = graspline("run", "external", *TINY, "--param", f"external.root={tmp_path / 'nothing'}",
                     store=tmp_path / "store", check=False)
    assert proc.returncode == 1 and "Traceback" in proc.stderr and "FileNotFoundError" in proc.stderr
    assert proc.stderr.strip().splitlines()[-1].startswith("graspline: stage 'external' failed: FileNotFoundError")


def test_lock_records_bytes_and_status_tells_same_bytes_from_other_bytes(tmp_path):
    store = tmp_path / "store"
    graspline("run", "total", *TINY, store=store)
    graspline("lock", *TINY, store=store, cwd=tmp_path)
    lock = json.loads((tmp_path / "graspline.lock").read_text())["tiny"]
    assert set(lock["numbers"]) == {"key", "digest", "cpu_model"} and set(lock["train"]) == {"key"}
    out = graspline("status", *TINY, "--against-lock", store=store, cwd=tmp_path).stdout
    assert "numbers: key matches, bytes match" in out and "train: key matches (the lock records no bytes)" in out
    assert "all stages match" in out
    lock["numbers"].update(digest="0" * 32, cpu_model="Another CPU")
    (tmp_path / "graspline.lock").write_text(json.dumps({"tiny": lock}))
    out = graspline("status", *TINY, "--against-lock", store=store, cwd=tmp_path).stdout
    assert "numbers: key matches, bytes differ (made on Another CPU, now " in out
    changed = graspline("status", *TINY, "--against-lock", "--param", "numbers.n=30", store=store, cwd=tmp_path).stdout
    assert "numbers: key differs" in changed and "params changed: n" in changed
    assert "total: key differs" in changed and "all stages match" not in changed


def test_a_stage_whose_upstream_is_built_runs_without_waiting_for_it(tmp_path):
    store = tmp_path / "store"
    graspline("run", "numbers", *TINY, store=store)
    out = graspline("run", "total", *TINY, store=store, timeout=60).stdout
    assert "numbers: up to date" in out and "total: ran" in out
