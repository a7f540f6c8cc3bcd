"""execute on the tiny DAG (built once in conftest.py): every planned episode is a row, run or counted
infeasible; the rollouts read back; the metrics say what the rows say."""
import json

import numpy as np
import pyarrow.parquet as pq

from schemas import execute as layout
from stages.execute.rollouts import read_rollouts
from tests.e2e.dag import artifact


def test_execute_runs_generated_and_data_grasps_and_records_every_run_episode(store):
    a = artifact(store, "execute")
    rows = pq.read_table(a / layout.EPISODES_TABLE).to_pylist()
    metrics = json.loads((a / "metrics.json").read_text())
    assert {r["source"] for r in rows} == {"generated", "data"} and {r["policy"] for r in rows} == {"script", "ppo"}
    scripted, learned = ([r for r in rows if r["policy"] == policy] for policy in ("script", "ppo"))
    assert metrics["generated_episodes"] + metrics["data_episodes"] == len(scripted)
    assert [r["episode_id"] for r in learned] == [r["episode_id"] for r in scripted if r["source"] == "generated"]
    assert metrics["ppo_generated_episodes"] == len(learned) and metrics["policy_iterations"] >= 1
    assert 0 <= metrics["val_script_success"] <= 1 and 0 <= metrics["val_ppo_success"] <= 1
    assert (a / layout.POLICY_WEIGHTS).stat().st_size > 0
    run = [r for r in rows if r["feasible"]]
    assert all(r["placement"] >= 0 and np.isfinite(r["mpjpe_cm"]) and np.isfinite(r["fol_cm"]) for r in run)
    assert all(r["placement"] == -1 and not r["success"] for r in rows if not r["feasible"])
    for source in ("generated", "data"):
        mine = [r for r in scripted if r["source"] == source and r["feasible"]]
        if mine:
            assert metrics[f"{source}_success"] == np.mean([r["success"] for r in mine])
    recorded = {}
    for policy, shard in sorted({(r["policy"], r["shard"]) for r in rows}):
        for record in read_rollouts(a / layout.ROLLOUTS.format(policy=policy, shard=shard)):
            recorded[policy, record.episode_id] = record
    assert set(recorded) == {(r["policy"], r["episode_id"]) for r in run}
    for r in run:
        record = recorded[r["policy"], r["episode_id"]]
        assert record.meta["success"] == r["success"] and record.meta["source"] == r["source"]
        assert record.phase[0] == "approach" and record.q.shape[1] == 24
        assert (record.reward is not None) == (r["policy"] == "ppo")
    assert any((a / layout.PREVIEWS).glob("*.png"))
