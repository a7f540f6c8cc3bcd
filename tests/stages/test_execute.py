"""execute: the scripted hand on a table, on a mug and two of its grasps from the synthetic world
(execute_mug.json: a Handle-grasp and a Support grasp ingest accepted, as hand parameters)."""
import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import trimesh

from hoi.hand_layers import hand_layer
from hoi.objects import generate
from hoi.objects.physics import convex_decomposition
from hoi.objects.sampling import sample_surface
from stages.execute import params as constants
from stages.execute.episodes import EpisodeSpec, check_target, plan_episodes, targets
from stages.execute.params import ExecuteParams
from stages.execute.run import summarise
from stages.execute.scene import ObjectModel, TableScene, feasible_placement, stable_placements, tipping_angle_deg
from stages.execute.script import Episode

MUG = json.loads((Path(__file__).parent / "execute_mug.json").read_text())
FAST = ExecuteParams(hold_s=1.0)


@pytest.fixture(scope="module")
def mug():
    instance = generate("mug", np.random.default_rng(0), overrides=MUG["generator"])
    points, normals, part_index = sample_surface(instance, 2048, np.random.default_rng(0))
    model = ObjectModel(MUG["object_id"], "mug", instance.mesh, convex_decomposition(instance),
                        points.astype(float), normals.astype(float), part_index.astype(int), MUG["part_names"])
    layer = hand_layer("shadowhand", constants.HAND_POINTS)
    scene = TableScene(layer.hand, model)
    yield model, layer, scene
    scene.close()


def target_of(mug, sample_id: str):
    model, layer, _ = mug
    grasp = MUG["grasps"][sample_id]
    spec = EpisodeSpec(sample_id, model.object_id, "mug", grasp["action"], "data", 0, grasp["target_part"])
    row = {"part_names_json": json.dumps(MUG["part_names"]),
           "part_affordances_json": json.dumps(MUG["part_affordances"])}
    return targets(layer, np.array([grasp["params"]], dtype=np.float32), [spec], row)[0]


def execute(mug, target, params=FAST):
    model, _, scene = mug
    placements = stable_placements(model.mesh, constants.STABLE_POSES)
    placement = feasible_placement(placements, target.hand_points, constants.TABLE_PENETRATION_M)
    assert placement is not None
    episode = Episode(scene, target, placements[placement], params)
    while not episode.done:
        episode.tick()
    return episode


def test_a_data_grasp_of_a_mug_handle_lifts_the_mug(mug):
    episode = execute(mug, target_of(mug, "mug-l000-007"))
    outcome = episode.outcome()
    assert outcome.success and outcome.touching_at_end and outcome.lifted_m >= FAST.lift_success_m
    assert outcome.mpjpe_cm < 5 and outcome.fol_cm < 5
    assert episode.frames.phase[0] == "approach" and episode.frames.phase[-1] == "hold"
    assert {"close", "lift"} <= set(episode.frames.phase)


def test_an_open_hand_at_the_same_pose_does_not_lift_it(mug):
    target = target_of(mug, "mug-l000-007")
    open_hand = replace(target, q=np.r_[target.q[:2], np.zeros(len(target.q) - 2)])
    outcome = execute(mug, open_hand, replace(FAST, squeeze=0.0, preshape=0.0)).outcome()
    assert not outcome.success and outcome.lifted_m < FAST.lift_success_m


def test_a_contact_class_succeeds_on_the_instructed_part_and_fails_on_another(mug):
    support = target_of(mug, "mug-l000-010")
    outcome = execute(mug, support).outcome()
    assert outcome.success and outcome.part_contact_s >= FAST.contact_success_s
    assert outcome.max_move_m < FAST.contact_max_move_m and outcome.lifted_m < 0.01   # a contact class is not lifted
    handle = MUG["part_names"].index("handle")
    elsewhere = execute(mug, replace(support, target_parts=np.array([handle]))).outcome()
    assert not elsewhere.success and elsewhere.part_contact_s < FAST.contact_success_s


def test_placed_contact_classes_press_the_palm_past_the_target_and_lifted_ones_do_not(mug):
    model, _, scene = mug
    placement = stable_placements(model.mesh, constants.STABLE_POSES)[0]
    support, handle = target_of(mug, "mug-l000-010"), target_of(mug, "mug-l000-007")
    pressed = Episode(scene, support, placement, replace(FAST, press_m=0.01))
    _, palm, _ = pressed.command(pressed.duration_s)                       # the hold
    inward = -pressed.grasp[:3, 1]                                           # the palm's inward normal
    assert np.allclose(palm[:3, 3] - pressed.grasp[:3, 3], 0.01 * inward, atol=1e-9)
    unpressed = Episode(scene, support, placement, replace(FAST, press_m=0.0))
    assert np.allclose(unpressed.command(unpressed.duration_s)[1][:3, 3], unpressed.grasp[:3, 3])
    lifted = Episode(scene, handle, placement, replace(FAST, press_m=0.01))
    _, palm, _ = lifted.command(lifted.duration_s)
    assert np.allclose(palm[:3, 3], lifted.grasp[:3, 3] + [0, 0, FAST.lift_m], atol=1e-9)


def test_a_nan_or_out_of_limit_target_is_refused_naming_the_episode(mug):
    model, layer, _ = mug
    target = target_of(mug, "mug-l000-007")
    bad_q = target.q.copy()
    bad_q[5] = layer.hand.upper[5].item() + 0.5
    with pytest.raises(ValueError, match=r"episode x/1: target joint\(s\) outside the hand.s limits: FFJ0=2.071"):
        check_target(replace(target, q=bad_q), layer.hand, "episode x/1")
    with pytest.raises(ValueError, match=r"episode x/2: the target grasp holds NaN"):
        check_target(replace(target, palm=np.full((4, 4), np.nan)), layer.hand, "episode x/2")
    spec = EpisodeSpec("mug/Handle-grasp/data/0", model.object_id, "mug", "Handle-grasp", "data", 7, "handle")
    params = np.array([MUG["grasps"]["mug-l000-007"]["params"]], dtype=np.float32)
    params[0, 4] = np.nan
    with pytest.raises(ValueError, match=r"params.npy row 7 \(episode mug/Handle-grasp/data/0\): non-finite"):
        targets(layer, params, [spec], {})


def test_the_recorded_frames_make_a_rollout_record(mug):
    episode = execute(mug, target_of(mug, "mug-l000-010"))
    record = episode.record({"episode_id": "mug/Support/data/0"})
    assert len(record.time_s) == len(episode.frames.phase) and record.q.shape == (len(record.time_s), 24)
    assert record.reward is None and np.all(np.diff(record.time_s) > 0)


def test_stable_placements_rest_on_the_table_and_drop_the_tippy_ones():
    box = trimesh.creation.box((0.40, 0.14, 0.02))              # a keyboard-like slab
    placements = stable_placements(box, 6)
    assert placements and all(abs((box.vertices @ p[:3, :3].T + p[:3, 3])[:, 2].min()) < 1e-9 for p in placements)
    assert all(abs(p[2, 2]) > 0.99 for p in placements)         # only flat: on an edge it tips at < 10°
    slab_on_edge = np.array([[0.0, 0, 0], [0.02, 0, 0], [0.02, 0.4, 0], [0, 0.4, 0], [0, 0, 0.14], [0.02, 0.4, 0.14]])
    assert tipping_angle_deg(slab_on_edge - [0.01, 0.2, 0], 0.07) < constants.STABLE_POSE_MIN_TIP_DEG
    cube = trimesh.creation.box((0.1, 0.1, 0.1))
    assert tipping_angle_deg(cube.vertices + [0, 0, 0.05], 0.05) == pytest.approx(45.0)


def test_a_grasp_below_the_table_in_every_placement_is_infeasible():
    hand = np.array([[0.0, 0.0, -0.5], [0.0, 0.0, 0.5], [0.5, 0, 0], [-0.5, 0, 0], [0, 0.5, 0], [0, -0.5, 0]])
    assert feasible_placement([np.eye(4)], hand, 0.01) is None
    assert feasible_placement([np.eye(4)], hand[:1] + [0, 0, 0.505], 0.01) == 0


def test_episodes_are_drawn_per_condition_with_the_data_grasps_beside_them():
    rows = [{"test_set": "canonical", "object_id": o, "category": "mug", "action": a, "source": s, "row": r,
             "part": "handle"} for r, (o, a, s) in enumerate(
        [("m1", "Handle-grasp", "generated")] * 5 + [("m1", "Handle-grasp", "data")] * 1 + [("m2", "Support", "data")])]
    rows.append(rows[0] | {"test_set": "yaw", "row": 99})
    specs = plan_episodes(rows, 2, seed=0, stage="execute")
    assert [(s.object_id, s.source) for s in specs] == [("m1", "generated")] * 2 + [("m1", "data")]
    assert len({s.grasp_row for s in specs}) == 3 and 99 not in {s.grasp_row for s in specs}
    assert plan_episodes(rows, 2, seed=0, stage="execute") == specs
    draws = {tuple(s.grasp_row for s in plan_episodes(rows, 2, seed=seed, stage="execute")) for seed in range(8)}
    assert len(draws) > 1                                        # drawn at random, not the first two


def test_metrics_count_infeasible_episodes_and_report_success_over_the_rest():
    def row(feasible, success, action="Lift"):
        return {"source": "data", "action": action, "category": "pot", "feasible": feasible, "success": success,
                "mpjpe_cm": 1.0 if feasible else float("nan"), "fol_cm": 2.0 if feasible else float("nan")}
    metrics = summarise([row(True, True), row(True, False), row(False, False), row(True, True, "Press")])
    assert metrics["data_episodes"] == 4 and metrics["data_infeasible_share"] == 0.25
    assert metrics["data_success"] == pytest.approx(2 / 3) and metrics["data_action_Lift_success"] == 0.5
    assert metrics["data_mpjpe_cm_median"] == 1.0 and "generated_success" not in metrics
