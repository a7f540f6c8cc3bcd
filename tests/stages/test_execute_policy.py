"""execute's learned residual on the test mug (execute_mug.json), written as a one-object ingest artifact so that
the env loads it as it loads any ingest object: its spaces, a zero action as the script, the reward, and PPO
training that resumes to the same weights."""
import json
import re
import shutil
from dataclasses import asdict
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from safetensors.torch import safe_open, save_file

from hoi.hand_layers import hand_layer
from hoi.objects import generate
from hoi.objects.sampling import sample_surface
from schemas import ingest as layout
from stages.execute import params as constants
from stages.execute.episodes import EpisodeSpec, load_object, targets
from stages.execute.params import ExecuteParams
from stages.execute.policy import (
    ACTION_DIM,
    CHECKPOINT_FILE,
    OBSERVATION_DIM,
    GraspEnv,
    PolicyCheckpoint,
    PolicyFileError,
    PolicyParams,
    PolicyTask,
    PolicyWeights,
    ResidualPolicy,
    RewardTerms,
    episode_ticks,
    observation_slices,
    run_policy_episode,
    train_policy,
)
from stages.execute.scene import TableScene, feasible_placement, stable_placements
from stages.execute.script import Episode

MUG = json.loads((Path(__file__).parent / "execute_mug.json").read_text())
HANDLE, SUPPORT = "mug-l000-007", "mug-l000-010"
# 42 ticks for the Handle-grasp, 33 for Support: training tests take seconds
SHORT = ExecuteParams(settle_s=0.1, approach_s=0.3, close_s=0.3, lift_s=0.3, hold_s=0.5, contact_success_s=0.3)
HORIZON = episode_ticks(SHORT, lifted=True)
SEED = 3


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    root = tmp_path_factory.mktemp("ingest")
    instance = generate("mug", np.random.default_rng(0), overrides=MUG["generator"])
    points, normals, part_index = sample_surface(instance, 2048, np.random.default_rng(0))
    (root / "objects").mkdir()
    instance.mesh.export(root / "objects" / "mug.ply")
    np.save(root / layout.OBJECT_POINTS, points[None].astype(np.float32))
    np.save(root / layout.OBJECT_NORMALS, normals[None].astype(np.float32))
    np.save(root / layout.OBJECT_PART_INDEX, part_index[None].astype(np.int64))
    row = {"object_id": MUG["object_id"], "category": "mug", "params_json": json.dumps(MUG["generator"]),
           "part_names_json": json.dumps(MUG["part_names"]), "mesh": "objects/mug.ply", "row": 0,
           "part_affordances_json": json.dumps(MUG["part_affordances"])}
    layer = hand_layer("shadowhand", constants.HAND_POINTS)
    model = load_object(root, row)
    placements = stable_placements(model.mesh, constants.STABLE_POSES)
    tasks, goals = {}, {}
    for sample_id, grasp in MUG["grasps"].items():
        spec = EpisodeSpec(sample_id, model.object_id, "mug", grasp["action"], "data", 0, grasp["target_part"])
        goals[sample_id] = targets(layer, np.array([grasp["params"]], dtype=np.float32), [spec], row)[0]
        placement = feasible_placement(placements, goals[sample_id].hand_points, constants.TABLE_PENETRATION_M)
        tasks[sample_id] = PolicyTask(str(root), row, spec, grasp["params"], placement)
    return SimpleNamespace(layer=layer, model=model, placements=placements, tasks=tasks, targets=goals)


def scripted(world, sample_id: str) -> Episode:
    scene = TableScene(world.layer.hand, world.model)     # fresh, as the env's
    episode = Episode(scene, world.targets[sample_id], world.placements[world.tasks[sample_id].placement], SHORT)
    while not episode.done:
        episode.tick()
    scene.close()
    return episode


@pytest.fixture(scope="module")
def trained(world, tmp_path_factory):
    folder, messages = tmp_path_factory.mktemp("straight"), []
    weights = train_policy([world.tasks[HANDLE], world.tasks[SUPPORT]], 3 * HORIZON, 1, SEED, folder,
                           messages.append, SHORT)
    return SimpleNamespace(weights=weights, folder=folder, messages=messages)


def test_the_spaces_and_the_first_observation(world):
    env = GraspEnv([world.tasks[HANDLE], world.tasks[SUPPORT]], SHORT)
    assert env.observation_space.shape == (OBSERVATION_DIM,) == (98,) and env.action_space.shape == (ACTION_DIM,)
    assert (env.action_space.low == -1).all() and (env.action_space.high == 1).all()
    assert env.horizon == HORIZON == 42 and episode_ticks(SHORT, lifted=False) == 33
    obs, info = env.reset()
    at = {name: obs[s] for name, s in observation_slices().items()}
    episode = env.residual_episode.episode
    assert obs.dtype == np.float32 and env.observation_space.contains(obs) and info["episode_id"] == HANDLE
    assert at["phase"].tolist() == [1, 0, 0, 0, 0] and at["time"] == 0 and at["lifted_class"] == 1
    assert not at["contact"].any() and not at["object_shift"].any()
    np.testing.assert_allclose(at["q_script"], episode.command(episode.tick_s)[2], atol=1e-6)
    assert np.linalg.norm(at["tip_error"].reshape(5, 3), axis=1).min() > 0.2   # 2 cm: the hand starts backed off
    assert env.reset()[1]["episode_id"] == SUPPORT                            # the next grasp of the list
    env.close()


def test_a_zero_action_episode_is_the_scripted_episode_exactly(world):
    env = GraspEnv([world.tasks[HANDLE], world.tasks[SUPPORT]], SHORT)
    for sample_id in (HANDLE, SUPPORT):
        env.reset()
        rewards, terminated = [], False
        while not terminated:
            obs, reward, terminated, truncated, _ = env.step(np.zeros(ACTION_DIM, dtype=np.float32))
            rewards.append(reward)
            assert not truncated
        run, script = env.residual_episode, scripted(world, sample_id)
        assert len(rewards) == HORIZON and run.outcome == script.outcome() and run.outcome.success
        assert np.array_equal(np.array(run.episode.frames.q), np.array(script.frames.q))
        assert np.array_equal(np.array(run.episode.frames.object), np.array(script.frames.object))
        ticks = len(script.frames.q)                    # Support: 33 ticks, then 9 padding steps that earn 0
        assert rewards[ticks:] == [0.0] * (HORIZON - ticks) and rewards[:ticks] == run.episode.frames.reward
        assert obs[observation_slices()["phase"]].tolist() == [0, 0, 0, 0, 1]
        assert env.finished.total_reward == pytest.approx(sum(rewards)) and env.finished.success
    env.close()


def test_rewards_favour_the_target_grasp():
    p = PolicyParams()
    at = RewardTerms(tip_distance_m=0.01, palm_distance_m=0.005, contact_share=0.5, lift_share=0.0,
                     still_on_part=False, residual=0.0, lifted=True)
    away = RewardTerms(0.15, 0.04, 0.0, 0.0, False, 0.0, True)
    assert at.total(p) > away.total(p)
    assert RewardTerms(0.01, 0.005, 0.5, 1.0, False, 0.0, True).total(p) > at.total(p)          # lifting
    assert RewardTerms(0.01, 0.005, 0.5, 0.0, True, 0.0, False).total(p) > \
        RewardTerms(0.01, 0.005, 0.5, 0.0, False, 0.0, False).total(p)                           # still, on the part
    assert RewardTerms(0.01, 0.005, 0.5, 0.0, False, 0.5, True).total(p) < at.total(p)          # residual costs
    assert RewardTerms(0.01, 0.005, 0.5, 0.0, False, 0.0, True, success=True).total(p) == \
        pytest.approx(at.total(p) + p.success_bonus)


def test_a_hand_held_off_the_target_earns_less(world):
    env = GraspEnv([world.tasks[HANDLE]], SHORT)
    closing = round((SHORT.approach_s + SHORT.close_s) * SHORT.record_hz)
    outward = world.targets[HANDLE].palm[:3, 1]          # the palm's normal, object frame: 2 cm back from the grasp
    earned, terms = {}, {}
    for name, action in (("script", np.zeros(ACTION_DIM)), ("off", np.r_[outward, np.zeros(ACTION_DIM - 3)])):
        env.reset()
        earned[name] = sum(env.step(action)[1] for _ in range(closing))
        terms[name] = env.residual_episode.reward_terms(action)
    assert earned["script"] > earned["off"]
    assert terms["off"].palm_distance_m > terms["script"].palm_distance_m + 0.01, terms
    assert terms["script"].tip_distance_m < terms["off"].tip_distance_m
    env.close()


def test_a_resumed_training_ends_with_the_weights_of_a_straight_run(world, trained, tmp_path):
    tasks = [world.tasks[HANDLE], world.tasks[SUPPORT]]
    train_policy(tasks, 2 * HORIZON, 1, SEED, tmp_path / "short", None, SHORT)       # a smaller budget...
    assert PolicyCheckpoint.load(tmp_path / "short" / CHECKPOINT_FILE).iteration == 2
    messages = []
    resumed = train_policy(tasks, 3 * HORIZON, 1, SEED, tmp_path / "short", messages.append, SHORT)  # ...then more
    assert "resuming at iteration 2" in messages[0]
    assert_same(resumed, trained.weights)

    saved = tmp_path / "kept.safetensors"

    def keep(state: PolicyCheckpoint):                  # a callable checkpoint, and a kill after iteration 2
        state.save(saved)
        if state.iteration == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train_policy(tasks, 3 * HORIZON, 1, SEED, keep, None, SHORT)
    assert_same(train_policy(tasks, 3 * HORIZON, 1, SEED, keep, None, SHORT, resume=PolicyCheckpoint.load(saved)),
                trained.weights)
    assert any("steps/s" in m and "ETA" in m for m in trained.messages)
    assert len(trained.weights.figures.mean_reward) == 3 and trained.weights.figures.timesteps == 3 * HORIZON
    with pytest.raises(PolicyFileError, match=r"belongs to another training run \(seed differ\)"):
        train_policy(tasks, 3 * HORIZON, 1, SEED + 1, tmp_path / "short", None, SHORT)


def assert_same(a: PolicyWeights, b: PolicyWeights):
    assert a.state.keys() == b.state.keys() and all(torch.equal(a.state[k], b.state[k]) for k in a.state)
    assert a.figures == b.figures and a.params == b.params


def test_weights_round_trip_and_the_policy_runs_a_rewarded_episode(world, trained, tmp_path):
    trained.weights.save(tmp_path / "policy.safetensors")
    loaded = PolicyWeights.load(tmp_path / "policy.safetensors")
    assert_same(loaded, trained.weights)
    rng_state = torch.get_rng_state()
    policy = ResidualPolicy.from_weights(loaded)
    assert torch.equal(torch.get_rng_state(), rng_state)                   # evaluation draws no random numbers
    outcomes = []
    for _ in range(2):
        scene = TableScene(world.layer.hand, world.model)
        outcome, episode = run_policy_episode(scene, world.targets[SUPPORT],
                                              world.placements[world.tasks[SUPPORT].placement], SHORT, policy)
        scene.close()
        outcomes.append(outcome)
        record = episode.record({"episode_id": "mug/Support/data/0", "policy": "learned"})
        assert record.reward is not None and len(record.reward) == len(record.time_s) == 33
        assert np.isfinite(record.reward).all()
    assert outcomes[0] == outcomes[1]                                      # the mean action: deterministic
    obs = np.zeros(OBSERVATION_DIM, dtype=np.float32)
    assert policy.act(obs).shape == (ACTION_DIM,) and np.abs(policy.act(obs)).max() <= 1


def test_a_nan_in_a_checkpoint_is_refused_naming_the_file(world, trained, tmp_path):
    folder = tmp_path / "nan"
    shutil.copytree(trained.folder, folder)
    path = folder / CHECKPOINT_FILE
    with safe_open(str(path), "pt") as f:
        metadata, tensors = f.metadata(), {k: f.get_tensor(k) for k in f.keys()}
    name = next(k for k in tensors if k.endswith("action_net.weight"))
    tensors[name][0, 0] = float("nan")
    save_file(tensors, str(path), metadata=metadata)
    message = re.escape(f"{path}: tensor '{name}' holds NaN or infinite values")
    with pytest.raises(PolicyFileError, match=message):
        PolicyCheckpoint.load(path)
    with pytest.raises(PolicyFileError, match=message):
        train_policy([world.tasks[HANDLE], world.tasks[SUPPORT]], 4 * HORIZON, 1, SEED, folder, None, SHORT)
    with pytest.raises(PolicyFileError, match=re.escape(f"{path}: holds policy 'checkpoint', expected 'weights'")):
        PolicyWeights.load(path)
    assert asdict(trained.weights.params) == asdict(PolicyParams())
