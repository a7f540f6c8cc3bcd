"""grasp_model and `graspline grasp` on the tiny DAG (built once in conftest.py)."""
import json

import numpy as np
import pyarrow.parquet as pq
import trimesh

from schemas import grasp_model as layout
from schemas.taxonomy import ACTIONS, AFFORDANCES
from tests.e2e.dag import artifact, graspline


def test_grasp_model_judges_every_test_condition_in_both_poses_beside_the_data(store):
    a = artifact(store, "grasp_model")
    metrics = json.loads((a / "metrics.json").read_text())
    params = json.loads((a / "manifest.json").read_text())["params"]
    rows = pq.read_table(a / layout.GRASPS_TABLE).to_pylist()
    generated = [r for r in rows if r["source"] == "generated"]
    per_set = metrics["test_conditions"] * params["grasps_per_condition"]
    for test_set in ("canonical", "yaw"):
        assert sum(r["test_set"] == test_set for r in generated) == per_set
    assert metrics["test_grasps"] == metrics["test_yaw_grasps"] == metrics["test_no_dam_grasps"] == per_set
    assert {r["label"] for r in rows} <= set(ACTIONS) and all(r["action"] == AFFORDANCES[r["label"]] for r in rows)
    assert all(r["semantic_correct"] == (r["predicted"] == r["label"]) for r in rows)
    assert all(not r["accepted"] or r["reason"] == "" for r in rows)
    assert any(r["source"] == "data" for r in rows) and "test_data_pass_rate" in metrics
    assert np.load(a / layout.PARAMS).shape == (len(rows), 29)
    for name in ("semantic_acc", "part_hit", "pass_rate", "contact_ratio", "penetration_cm3_median"):
        assert 0 <= metrics[f"test_{name}"] and np.isfinite(metrics[f"test_{name}"])
    assert metrics["guidance"] in params["guidance_grid"]
    config = json.loads((a / layout.CONFIG).read_text())
    assert config["guidance"] == metrics["guidance"] and config["hand_model"] == "shadowhand"
    for name in ("penetration_guidance", "contact_guidance"):
        assert config[name] == metrics[name] in params[f"{name}_grid"]
    timings = json.loads((a / "manifest.json").read_text())["timings"]
    assert timings["test_generate_ms_per_grasp"] > 0 and timings["dam_resumed_from_step"] == 0
    assert metrics["test_refined_grasps"] == per_set and timings["test_refined_refine_ms_per_grasp"] > 0
    assert sum(r["test_set"] == "refined" for r in generated) == per_set


def test_graspline_grasp_writes_a_verdict_per_grasp_for_a_users_mesh(store, tmp_path):
    mesh = trimesh.creation.cylinder(0.04, 0.12)
    mesh.apply_scale(1000)                                   # a mesh in millimetres, lying along y
    mesh.apply_transform(trimesh.transformations.rotation_matrix(-np.pi / 2, [1, 0, 0]))
    mesh.export(tmp_path / "can.stl")
    out = tmp_path / "grasps"
    args = ("grasp", "--mesh", str(tmp_path / "can.stl"), "--instruction", "Wrap your hand around the can.",
            "--n", "3", "--out", str(out), "--up", "y")
    refused = graspline(*args, store=store, check=False)
    assert refused.returncode == 1 and "--scale 0.001" in refused.stderr and not out.exists()
    lines = graspline(*args, "--scale", "0.001", store=store).stdout.splitlines()
    assert len(lines) == 3 and all(line.startswith(f"grasp {k}: ") for k, line in enumerate(lines))
    table = pq.read_table(out / "grasps.parquet").to_pylist()
    assert len(table) == 3 and all(r["class_source"] == "the classifier's class" for r in table)
    assert np.load(out / "params.npy").shape == (3, 29) and (out / "grasps.png").stat().st_size > 0
    affordance = np.load(out / "affordance.npy")
    assert affordance.shape == (len(np.load(out / "points.npy")),) and ((affordance >= 0) & (affordance <= 1)).all()
    judged = graspline(*args, "--scale", "0.001", "--action", "Wrap-grasp", store=store).stdout.splitlines()
    assert all("Wrap-grasp (--action)" in line for line in judged)


def test_graspline_grasp_refines_each_grasp_before_judging_it(store, tmp_path):
    trimesh.creation.cylinder(0.04, 0.12).export(tmp_path / "can.stl")
    common = ("grasp", "--mesh", str(tmp_path / "can.stl"), "--instruction", "Wrap your hand around the can.",
              "--n", "3", "--action", "Wrap-grasp")
    graspline(*common, "--out", str(tmp_path / "plain"), store=store)
    result = graspline(*common, "--out", str(tmp_path / "refined"), "--refine", "5", store=store)
    assert "refined each grasp for 5 steps" in result.stderr and len(result.stdout.splitlines()) == 3
    plain, refined = (np.load(tmp_path / name / "params.npy") for name in ("plain", "refined"))
    assert plain.shape == refined.shape and not np.allclose(plain, refined)   # the same samples, moved
    refused = graspline(*common, "--out", str(tmp_path / "bad"), "--refine", "-1", store=store, check=False)
    assert refused.returncode == 1 and "--refine must be ≥ 0" in refused.stderr and not (tmp_path / "bad").exists()
