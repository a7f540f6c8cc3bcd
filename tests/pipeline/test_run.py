"""Running the DAG: no-op reruns, crash recovery, corruption repair, concurrency, failures."""
import json
import subprocess
import sys
import time

import pytest

from tests.helpers import REPO, artifact_hashes, dag_env, graspline, kill_group, start, trace_lines, wait_for

TINY = ("--profile", "tiny")


def files_newer_than(store, mark):
    return [p for p in store.rglob("*") if p.is_file() and p.stat().st_mtime_ns > mark]


def test_noop_rerun_executes_no_stage_code_and_writes_nothing(tmp_path):
    store, trace = tmp_path / "store", tmp_path / "trace"
    graspline("run", "numbers", "total", "train", "chain_9", *TINY, store=store, trace=trace)
    ran = len(trace_lines(trace))
    mark = time.time_ns()
    out = graspline("run", "numbers", "total", "train", "chain_9", *TINY, store=store, trace=trace).stdout
    assert len(trace_lines(trace)) == ran
    assert files_newer_than(store, mark) == []
    assert out.count("up to date") == 13 and "ran" not in out


def test_noop_run_never_imports_torch_or_numpy(tmp_path):
    store = tmp_path / "store"
    graspline("run", "train", *TINY, store=store)
    code = ("import sys; from pipeline.cli import main; "
            "main(['run', 'train', '--profile', 'tiny', '--store', sys.argv[1]]);"
            "print(sorted(m for m in ('torch', 'numpy') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code, str(store)], env=dag_env(), cwd=REPO,
                         capture_output=True, text=True, check=True).stdout
    assert out.strip().splitlines()[-1] == "[]"


@pytest.mark.parametrize("kill_after_shards", [1, 4, 8])
def test_kill_9_during_sharded_stage_resumes_byte_identical(tmp_path, kill_after_shards):
    slow = ("--param", "numbers.sleep_s=0.25", "--param", "numbers.n=40")
    clean = tmp_path / "clean"
    graspline("run", "numbers", *TINY, *slow, store=clean)
    store, trace = tmp_path / "store", tmp_path / "trace"
    proc = start("run", "numbers", *TINY, *slow, "--workers", "2", store=store, trace=trace)

    def shard_files():
        return list((store / "numbers" / ".partial").glob("*/_shards/*/*.safetensors"))

    wait_for(lambda: len(shard_files()) >= kill_after_shards or proc.poll() is not None)
    kill_group(proc)
    kept = {p.name for p in shard_files()}
    assert 0 < len(kept) < 10, "the kill must land mid-stage"
    trace.unlink()
    graspline("run", "numbers", *TINY, *slow, store=store, trace=trace)
    rerun = {int(line.split()[1]) for line in trace_lines(trace)}
    assert rerun == set(range(10)) - {int(name.split(".")[0]) for name in kept}
    assert artifact_hashes(store, "numbers") == artifact_hashes(clean, "numbers")


def running(pid: int) -> bool:
    """Whether the process exists and is not a zombie."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="parent-death signals are Linux's")
def test_a_killed_run_leaves_no_build_or_shard_process_computing_on(tmp_path):
    store, trace = tmp_path / "store", tmp_path / "trace"
    proc = start("run", "numbers", *TINY, "--param", "numbers.sleep_s=30", "--param", "numbers.n=40",
                 "--workers", "2", store=store, trace=trace)
    wait_for(lambda: trace.exists() and len(trace_lines(trace)) >= 2)
    shard_pids = {int(line.split()[3]) for line in trace_lines(trace)}
    proc.kill()  # the run alone, not its process group: its children must follow it by themselves
    proc.wait()
    wait_for(lambda: not any(running(pid) for pid in shard_pids), timeout_s=20)


def test_kill_9_during_training_resumes_from_checkpoint_byte_identical(tmp_path):
    slow = ("--param", "train.sleep_s=0.05")
    clean = tmp_path / "clean"
    graspline("run", "train", *TINY, *slow, store=clean)
    store, trace = tmp_path / "store", tmp_path / "trace"
    proc = start("run", "train", *TINY, *slow, store=store, trace=trace)

    def ckpts():
        return list((store / "train" / ".partial").glob("*/_checkpoints/train/step-*"))

    wait_for(lambda: len(ckpts()) >= 2 or proc.poll() is not None)
    kill_group(proc)
    last = max(int(p.name.split("-")[1]) for p in ckpts())
    assert last < 30, "the kill must land mid-training"
    trace.unlink()
    graspline("run", "train", *TINY, *slow, store=store, trace=trace)
    steps = [int(line.split()[1]) for line in trace_lines(trace)]
    assert steps == list(range(last, 30))
    assert artifact_hashes(store, "train") == artifact_hashes(clean, "train")


@pytest.mark.parametrize("damage", ["overwrite", "truncate", "delete"])
def test_damaged_artifact_is_reported_by_verify_and_rebuilt_by_run(tmp_path, damage):
    store = tmp_path / "store"
    graspline("run", "numbers", *TINY, store=store)
    good = artifact_hashes(store, "numbers")
    (values,) = store.glob("numbers/*/values.npy")
    values.chmod(0o644)
    if damage == "overwrite":
        with open(values, "r+b") as f:
            f.write(b"garbage")
    elif damage == "truncate":
        values.write_bytes(values.read_bytes()[:20])
    else:
        values.unlink()
    bad = graspline("verify", *TINY, store=store, check=False)
    assert bad.returncode == 1 and "values.npy" in bad.stdout
    out = graspline("run", "numbers", *TINY, store=store).stdout
    assert "numbers: ran (artifact damaged" in out
    assert graspline("verify", *TINY, store=store).returncode == 0
    assert artifact_hashes(store, "numbers") == good


def test_two_concurrent_runs_of_one_stage_build_it_once(tmp_path):
    store, trace = tmp_path / "store", tmp_path / "trace"
    args = ("run", "numbers", *TINY, "--param", "numbers.sleep_s=0.2")
    first, second = start(*args, store=store, trace=trace), start(*args, store=store, trace=trace)
    outs = [p.communicate()[0] for p in (first, second)]
    assert first.returncode == 0 and second.returncode == 0
    lines = trace_lines(trace)
    assert sorted(lines) == sorted(set(lines)) and len(lines) == 6  # 24 numbers / 4 per shard, once each
    assert sum("numbers: ran" in o for o in outs) == 1
    assert sum("numbers: reused" in o or "up to date" in o for o in outs) == 1


def test_ray_executor_gives_the_same_bytes_as_local(tmp_path):
    pytest.importorskip("ray")
    local, ray_store = tmp_path / "local", tmp_path / "ray"
    graspline("run", "numbers", *TINY, "--workers", "2", store=local)
    graspline("run", "numbers", *TINY, "--executor", "ray", "--workers", "2", store=ray_store, timeout=300)
    assert artifact_hashes(local, "numbers") == artifact_hashes(ray_store, "numbers")


def test_failing_shard_leaves_no_artifact_and_names_stage_and_shard(tmp_path):
    store = tmp_path / "store"
    proc = graspline("run", "total", *TINY, "--param", "numbers.fail_shard=3", store=store, check=False)
    assert proc.returncode == 1
    assert "stage 'numbers': shard numbers/3" in proc.stderr and "boom in shard 3" in proc.stderr
    assert list(store.glob("*/*/manifest.json")) == []
    assert "total: not built (upstream numbers failed)" in proc.stdout


def test_status_says_stale_and_why_after_a_param_change(tmp_path):
    store = tmp_path / "store"
    graspline("run", "total", *TINY, store=store)
    out = graspline("status", *TINY, "--param", "numbers.n=30", store=store).stdout
    assert "numbers: stale (params changed: n)" in out
    assert "total: stale (upstream changed: numbers)" in out
    assert "train: missing" in out


def test_show_prints_the_manifest_with_metrics_and_log_keeps_history(tmp_path):
    store = tmp_path / "store"
    graspline("run", "numbers", *TINY, store=store)
    graspline("run", "numbers", *TINY, "--param", "numbers.n=28", store=store)
    manifest = json.loads(graspline("show", "numbers", *TINY, store=store).stdout)
    assert manifest["metrics"]["count"] == 28 and manifest["params"]["n"] == 28
    assert set(manifest["files"]) == {"values.npy", "metrics.json", "stage.log"}
    history = graspline("log", "numbers", store=store).stdout.splitlines()
    assert len(history) == 2 and "params changed: n" in history[1]


def test_gc_deletes_only_artifacts_nothing_points_at(tmp_path):
    store = tmp_path / "store"
    graspline("run", "numbers", *TINY, store=store)
    graspline("run", "numbers", *TINY, "--param", "numbers.n=28", store=store)
    graspline("run", "numbers", "--profile", "default", store=store)
    assert len(list(store.glob("numbers/*/manifest.json"))) == 3
    dry = graspline("gc", "--dry-run", store=store, cwd=tmp_path).stdout
    assert dry.count("would delete") == 1 and len(list(store.glob("numbers/*/manifest.json"))) == 3
    graspline("gc", store=store, cwd=tmp_path)
    assert len(list(store.glob("numbers/*/manifest.json"))) == 2
    assert graspline("verify", *TINY, store=store).returncode == 0


def test_unknown_param_is_an_error_naming_stage_and_field(tmp_path):
    proc = graspline("run", "numbers", *TINY, "--param", "numbers.nn=3", store=tmp_path, check=False)
    assert proc.returncode == 1 and "stage 'numbers' has no param 'nn'" in proc.stderr
