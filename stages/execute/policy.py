"""A learned residual on top of the script: at every tick a PPO policy (stable-baselines3, MlpPolicy) adds a
palm shift and finger-joint offsets to the script's command (`Episode.tick(residual)`), so the script and
the policy run the same scene, the same schedule and the same success checks.

    GraspEnv            one scripted Episode per reset, one tick per step (gymnasium)
    train_policy        PPO, one episode per env per iteration, checkpointed at every iteration boundary
    ResidualPolicy      the trained mean action, for evaluation: `run_policy_episode`

Action (ACTION_DIM = 21, in [-1, 1]): 3 palm-shift components along the object's current axes (× palm_shift_m),
then the 18 independent finger joints (× joint_offset_rad) in `ShadowHand.joint_names` order without the
wrist and the coupled distal J0s; each J0 follows its J1's offset by the tendon ratio (1.1418, as
`ShadowHand.couple`), so the recorded target stays coupled. The wrist joints get no residual: the palm pose
is commanded directly and they would only swing the forearm about it.

Observation (float32, OBSERVATION order; lengths in units of 10 cm, LENGTH_SCALE, so a 1 cm error reads 0.1):
    q (24)                 joint positions, rad
    q_script (24)          the script's joint targets for the coming tick, rad
    palm_position (3)      the palm in the object's current frame
    palm_rotation (6)      the palm's rotation in the object's frame, 6-D (its first two columns)
    object_shift (3)       the object's centre of mass minus its rest position, world
    object_rotation (6)    the object's rotation relative to its rest pose, 6-D
    up (3)                 world +z in the object's frame (palm shifts are along the object's axes)
    tip_error (15)         target fingertip minus fingertip, thumb/index/middle/ring/little, object frame
    contact (6)            touching the object: thumb, index, middle, ring, little, palm (forearm, wrist, palm)
    on_part (1)            some contact lies on the instructed part
    phase (5)              one-hot: approach, close, lift, hold, done (the padding ticks after the episode)
    time (1)               the episode's elapsed share, 1 once done
    lifted_class (1)       1 for holding and hooking classes (success is a lift), 0 for contact classes

Reward per tick (after its physics), in the spirit of UniDexGrasp's goal-conditioned reward (REFERENCE.md):
−0.5·Σ fingertip distances to the target's − 1.0·palm distance (object frame, m) + 0.1·share of the 6 hand
parts touching + (lifted classes) 1.0·rise/lift_m while touching, or (contact classes) 1.0 while the instructed
part is touched and the object has moved < contact_max_move_m − 0.1·mean(action²) + 10 at the last tick if
`Episode.outcome().success`. PolicyParams holds the weights.

Determinism: every iteration runs exactly one episode per env (n_steps = the longest task's ticks: 126 for
lifted classes; a contact class's 96 are padded), each on a fresh TableScene, its grasp drawn from (seed,
episode number) alone, with torch/numpy reseeded from (seed, iteration); so a run resumed from an iteration
boundary ends with the weights of one that never stopped. PyBullet warm-starts its contact solver from the
previous episode in a reused scene: on 30 val grasps, one scene per object (as the scripted stage runs them)
changed the measured outcome of 11 episodes; a fresh scene costs ~0.12 s an episode, ~6% of its time.
Files are safetensors with JSON metadata, never an SB3 .zip (it holds pickles).
"""
from __future__ import annotations

import functools
import hashlib
import json
import os
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Callable

import gymnasium
import numpy as np

from pipeline.checkpoint import flatten_optimizer, unflatten_optimizer
from schemas import errors
from stages.execute import params as constants
from stages.execute.params import ExecuteParams

if TYPE_CHECKING:
    from stages.execute.episodes import EpisodeSpec
    from stages.execute.script import Episode, Outcome, Target

STAGE = "execute"  # the seed streams' stage name (pipeline.shards.seed_sequence)
PHASES = ("approach", "close", "lift", "hold", "done")
CONTACT_GROUPS = ("th", "ff", "mf", "rf", "lf")  # link-name prefixes of the fingers; every other link is palm
LENGTH_SCALE = 10.0
OBSERVATION = (("q", 24), ("q_script", 24), ("palm_position", 3), ("palm_rotation", 6), ("object_shift", 3),
               ("object_rotation", 6), ("up", 3), ("tip_error", 15), ("contact", 6), ("on_part", 1),
               ("phase", len(PHASES)), ("time", 1), ("lifted_class", 1))
OBSERVATION_DIM = sum(n for _, n in OBSERVATION)
PALM_ACTIONS, FINGER_ACTIONS = 3, 18
ACTION_DIM = PALM_ACTIONS + FINGER_ACTIONS
CHECKPOINT_FILE = "policy-checkpoint.safetensors"
FORMAT, FORMAT_VERSION = "graspline.execute.policy", "1"
LOG_EVERY_S = 10.0


class PolicyFileError(errors.DatasetError):
    """A policy weights or checkpoint file that cannot be used: `<file>: <problem>`."""


@dataclass(frozen=True)
class PolicyParams:
    """The residual's reach, the reward's weights and PPO's settings."""
    palm_shift_m: float = 0.02
    """An action of ±1 shifts the commanded palm this far along each of the object's axes."""
    joint_offset_rad: float = 0.2
    """An action of ±1 offsets each independent finger joint's target this much."""
    tip_weight: float = 0.5
    """UniDexGrasp's −0.5·Σ fingertip distances (m) to the target grasp's, in the object's frame."""
    palm_weight: float = 1.0
    """UniDexGrasp's −1.0·palm distance (m) to the target grasp's."""
    contact_weight: float = 0.1
    """+ this × the share of the 6 hand parts (5 fingers, palm) touching the object."""
    lift_weight: float = 1.0
    """Lifted classes: + this × rise / lift_m (clipped to [0, 1]) at each tick the hand touches the object."""
    still_contact_weight: float = 1.0
    """Contact classes: + this at each tick the instructed part is touched and the object moved < contact_max_move_m."""
    residual_weight: float = 0.1
    """− this × mean(action²): a residual costs, so the script is where the policy starts from."""
    success_bonus: float = 10.0
    """At the episode's last tick, when `Episode.outcome().success`."""
    net_arch: tuple[int, ...] = (64, 64)
    """Hidden layers of the actor and of the critic (separate, tanh): SB3's default MlpPolicy, enough for 98 inputs."""
    learning_rate: float = 3e-4
    n_epochs: int = 10
    """PPO epochs over each iteration's episodes; a minibatch is one episode's ticks (n_envs per epoch)."""
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_range: float = 0.2
    log_std_init: float = -2.5
    """Initial exploration: σ = e^−2.5 ≈ 0.08 of the reach (1.6 mm, 0.016 rad a tick). On the test mug (2 grasps ×
    2 noise draws), σ = 0.22 white noise dropped 3 of 4 scripted successes through the palm, 1 of 4 through the
    fingers, and σ = 0.08 none; SB3's default σ = 1 drops them all."""

    def __post_init__(self):
        for name in ("palm_shift_m", "joint_offset_rad", "learning_rate", "n_epochs", "gamma"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if not self.net_arch or any(int(n) < 1 for n in self.net_arch):
            raise ValueError(f"net_arch must be a non-empty tuple of layer widths ≥ 1, got {self.net_arch}")


@dataclass(frozen=True)
class PolicyTask:
    """One grasp to train on, picklable (a SubprocVecEnv worker loads the object itself)."""
    ingest: str                 # the ingest artifact's folder
    object_row: dict            # the object's row of ingest's objects table
    spec: EpisodeSpec
    hand_params: list           # (29,) ShadowHand layer parameters (hand_layers.params_from_poses)
    placement: int              # index into stable_placements(mesh, STABLE_POSES): feasible_placement's choice


@dataclass(frozen=True)
class TaskSchedule:
    """Which task env `env_index` of `n_envs` runs in its episode number e: the envs draw, in turn, one pass
    over the tasks per epoch, in an order drawn from (seed, epoch) alone."""
    seed: int
    env_index: int
    n_envs: int

    def task(self, episode: int, n_tasks: int) -> int:
        from pipeline.shards import seed_sequence

        draw = episode * self.n_envs + self.env_index
        order = np.random.default_rng(seed_sequence(self.seed, STAGE, "policy-order", draw // n_tasks))
        return int(order.permutation(n_tasks)[draw % n_tasks])


@dataclass(frozen=True)
class RewardTerms:
    """One tick's measures; `total` weighs them (PolicyParams)."""
    tip_distance_m: float       # Σ over the 5 fingertips, object frame
    palm_distance_m: float
    contact_share: float        # of the 6 hand parts
    lift_share: float           # lifted classes: touching × rise / lift_m in [0, 1]
    still_on_part: bool         # contact classes: instructed part touched, object moved < contact_max_move_m
    residual: float             # mean(action²)
    lifted: bool
    success: bool | None = None  # the outcome, at the episode's last tick

    def total(self, p: PolicyParams) -> float:
        goal = p.lift_weight * self.lift_share if self.lifted else p.still_contact_weight * self.still_on_part
        return float(-p.tip_weight * self.tip_distance_m - p.palm_weight * self.palm_distance_m
                     + p.contact_weight * self.contact_share + goal - p.residual_weight * self.residual
                     + p.success_bonus * bool(self.success))


@dataclass(frozen=True)
class EpisodeResult:
    episode: int                # the env's episode number
    task: int
    total_reward: float
    success: bool


def observation_space() -> gymnasium.spaces.Box:
    return gymnasium.spaces.Box(-np.inf, np.inf, (OBSERVATION_DIM,), np.float32)


def action_space() -> gymnasium.spaces.Box:
    return gymnasium.spaces.Box(-1.0, 1.0, (ACTION_DIM,), np.float32)


def observation_slices() -> dict[str, slice]:
    """Each OBSERVATION entry's slice of the observation vector."""
    out, start = {}, 0
    for name, size in OBSERVATION:
        out[name], start = slice(start, start + size), start + size
    return out


def episode_ticks(params: ExecuteParams, lifted: bool) -> int:
    """Ticks of an Episode under `params`, counted as `Episode.done` counts them."""
    tick_s = max(1, round(1 / (params.record_hz * constants.TIME_STEP_S))) * constants.TIME_STEP_S
    duration = sum([params.approach_s, params.close_s] + ([params.lift_s] if lifted else []) + [params.hold_s])
    ticks, elapsed = 0, 0.0
    while elapsed < duration - 1e-9:
        ticks, elapsed = ticks + 1, elapsed + tick_s
    return ticks


def task_ticks(task: PolicyTask, params: ExecuteParams) -> int:
    from schemas.taxonomy import AFFORDANCE_ID
    from stages.execute.script import LIFTED_ACTIONS

    return episode_ticks(params, AFFORDANCE_ID[task.spec.action] in LIFTED_ACTIONS)


def ingest_tasks(ingest: Path, split: str, layer) -> list[PolicyTask]:
    """Every ShadowHand grasp of ingest's `split` with an action label and a placement that a table allows,
    by object, in the samples table's order."""
    import pyarrow.parquet as pq
    import trimesh

    from schemas import ingest as layout
    from schemas.taxonomy import ACTIONS, AFFORDANCES
    from stages.execute.episodes import EpisodeSpec, targets
    from stages.execute.scene import feasible_placement, stable_placements

    ingest = Path(ingest)
    objects = {o["object_id"]: o for o in pq.read_table(ingest / layout.OBJECTS_TABLE).to_pylist()}
    samples = [(i, s) for i, s in enumerate(pq.read_table(ingest / layout.SAMPLES_TABLE).to_pylist())
               if s["split"] == split and s["hand_model"] == "shadowhand" and s["label"] in ACTIONS]
    tasks = []
    for object_id in dict.fromkeys(s["object_id"] for _, s in samples):
        row, mine = objects[object_id], [(i, s) for i, s in samples if s["object_id"] == object_id]
        mesh = trimesh.load(ingest / row["mesh"], force="mesh", process=False)
        placements = stable_placements(mesh, constants.STABLE_POSES)
        specs = [EpisodeSpec(s["sample_id"], object_id, s["category"], AFFORDANCES[s["label"]], "data", i,
                             s["target_part"]) for i, s in mine]
        hand = layer.params_from_poses([s["hand_pose_json"] for _, s in mine])
        for spec, params, goal in zip(specs, hand, targets(layer, hand, specs, row)):
            placement = feasible_placement(placements, goal.hand_points, constants.TABLE_PENETRATION_M)
            if placement is not None:
                tasks.append(PolicyTask(str(ingest), row, spec, params.tolist(), placement))
    return tasks


# --- one episode with a residual ------------------------------------------------------------------------
class ResidualEpisode:
    """An `Episode` driven by a residual policy: its observation, an action's residual, the tick's reward
    (written into the tick's frame)."""

    def __init__(self, episode: Episode, params: PolicyParams):
        from hoi.shadowhand import KEYPOINT_NAMES
        from stages.execute.script import WRIST_JOINTS

        self.episode, self.params = episode, params
        hand = episode.scene.hand.hand
        tips = [i for i, name in enumerate(KEYPOINT_NAMES) if name.endswith("_tip")]
        self._tip_offsets = np.c_[hand.keypoint_offset[tips].double().numpy(), np.ones(len(tips))]
        self._target_tips = episode.target.keypoints[tips]
        group = {prefix: i for i, prefix in enumerate(CONTACT_GROUPS)}
        self._link_group = np.array([group.get(name[:2], len(CONTACT_GROUPS)) for name in hand.link_names])
        distal = {d for d, _ in hand.coupled}
        self._finger_joints = [j for j in range(WRIST_JOINTS, len(hand.joint_names)) if j not in distal]
        assert len(self._finger_joints) == FINGER_ACTIONS, hand.joint_names
        coef = hand.coupling_coef.double().numpy()
        self._coupled = np.array(hand.coupled)
        self._tendon_ratio = -coef[:, 1] / coef[:, 0]  # centred tendon: c0 q_J0 + c1 q_J1 = 0
        links = [hand.tree.root, *hand.keypoint_link[tips].tolist()]
        self._frame_links = [episode.scene.hand.link_ids[i] for i in links]  # palm, then the 5 tip links
        self.total_reward, self.outcome, self._measured = 0.0, None, (-1, None)

    @property
    def done(self) -> bool:
        return self.episode.done

    def residual(self, action: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(palm shift (3,) world m, joint offset (24,) rad) of an action in [-1, 1]^ACTION_DIM."""
        rotation = self.episode.scene.object_pose()[:3, :3]
        offset = np.zeros(len(self.episode.scene.hand.hand.joint_names))
        offset[self._finger_joints] = self.params.joint_offset_rad * action[PALM_ACTIONS:]
        offset[self._coupled[:, 0]] = self._tendon_ratio * offset[self._coupled[:, 1]]
        return rotation @ (self.params.palm_shift_m * action[:PALM_ACTIONS]), offset

    def step(self, action: np.ndarray) -> float:
        """One tick with `action`'s residual; its reward, also in the tick's frame."""
        action = np.clip(np.asarray(action, dtype=float), -1.0, 1.0)
        # no residual at all rather than a zero one: Episode.tick clips a residual's joints to the limits,
        # which moves a target stored 1e-3 past them, so a zero action is exactly the script
        self.episode.tick(self.residual(action) if action.any() else None)
        terms = self.reward_terms(action)
        if self.done:
            self.outcome = self.episode.outcome()
            terms = replace(terms, success=self.outcome.success)
        reward = terms.total(self.params)
        self.episode.frames.reward[-1] = reward  # the tick's own frame: its reward needs the state it led to
        self.total_reward += reward
        return reward

    def _state(self):
        """What the observation and the reward read, measured once per tick (the scene moves only in a tick)."""
        ticks = len(self.episode.frames.time_s)
        if self._measured[0] != ticks:
            self._measured = ticks, self._measure()
        return self._measured[1]

    def _measure(self):
        scene = self.episode.scene
        obj = scene.object_pose()
        to_object = np.linalg.inv(obj)
        links = to_object @ _link_frames(scene, self._frame_links)
        palm, tips = links[0], np.einsum("nij,nj->ni", links[1:], self._tip_offsets)[:, :3]
        frames = self.episode.frames
        contacts = frames.contacts[-1] if frames.contacts else np.zeros((0, 5))
        touching = np.zeros(len(CONTACT_GROUPS) + 1)
        touching[self._link_group[contacts[:, 0].astype(int)]] = 1.0
        com = obj[:3, :3] @ scene.centre_of_mass + obj[:3, 3]
        on_part = bool(frames.on_part[-1]) if frames.on_part else False
        return obj, palm, tips, touching, com - self.episode.rest_com, on_part

    def reward_terms(self, action: np.ndarray) -> RewardTerms:
        ep, p = self.episode, self.episode.params
        _, palm, tips, touching, shift, on_part = self._state()
        lift = float(np.clip(shift[2] / p.lift_m, 0.0, 1.0)) if touching.any() else 0.0
        return RewardTerms(float(np.linalg.norm(tips - self._target_tips, axis=1).sum()),
                           float(np.linalg.norm(palm[:3, 3] - ep.target.palm[:3, 3])), float(touching.mean()), lift,
                           on_part and float(np.linalg.norm(shift)) < p.contact_max_move_m,
                           float(np.mean(action ** 2)), ep.lifted)

    def observation(self) -> np.ndarray:
        """(OBSERVATION_DIM,) float32, laid out as OBSERVATION."""
        ep = self.episode
        phase, _, q_script = ep.command(ep.time_s + ep.tick_s)
        obj, palm, tips, touching, shift, on_part = self._state()
        parts = {"q": ep.scene.joint_state()[0], "q_script": q_script, "palm_position": LENGTH_SCALE * palm[:3, 3],
                 "palm_rotation": _rot6d(palm[:3, :3]), "object_shift": LENGTH_SCALE * shift,
                 "object_rotation": _rot6d(ep.rest[:3, :3].T @ obj[:3, :3]), "up": obj[2, :3],
                 "tip_error": LENGTH_SCALE * (self._target_tips - tips), "contact": touching, "on_part": on_part,
                 "phase": np.eye(len(PHASES))[PHASES.index("done" if ep.done else phase)],
                 "time": min(ep.time_s / ep.duration_s, 1.0), "lifted_class": float(ep.lifted)}
        return np.concatenate([np.asarray(parts[name], dtype=np.float64).reshape(size)
                               for name, size in OBSERVATION]).astype(np.float32)


def _link_frames(scene, link_ids: list[int]) -> np.ndarray:
    """(n, 4, 4) world frames of hand links (none the base), as BulletHand.link_poses reads them; quaternions
    converted here in numpy: scipy's Rotation per link cost 3 ms a tick."""
    import pybullet as p

    states = p.getLinkStates(scene.hand.body, link_ids, computeForwardKinematics=True, physicsClientId=scene.client)
    quaternions = np.array([s[5] for s in states])
    x, y, z, w = (quaternions / np.linalg.norm(quaternions, axis=1, keepdims=True)).T  # as scipy's from_quat
    frames = np.tile(np.eye(4), (len(link_ids), 1, 1))
    rotations = np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
                          2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
                          2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], 1)
    frames[:, :3, :3] = rotations.reshape(-1, 3, 3)
    frames[:, :3, 3] = [s[4] for s in states]
    return frames


def _rot6d(rotation: np.ndarray) -> np.ndarray:
    return np.concatenate([rotation[:, 0], rotation[:, 1]])  # hoi.shadowhand.rotations.matrix_to_rot6d


# --- the environment ---------------------------------------------------------------------------------------
class GraspEnv(gymnasium.Env):
    """Each reset starts a scripted Episode, on a fresh TableScene, on the next grasp of `tasks` (in list order,
    or as `schedule` draws them; `reset(options={"episode": n})` jumps to episode number n); each step is one
    tick. An episode shorter than `horizon` ticks (a contact class beside lifted ones) is padded with ticks
    that simulate nothing, observe phase "done" and earn 0, so every episode is `horizon` steps long.

    The end is `terminated`, not `truncated`: time is in the observation and the success bonus is the last
    reward, so nothing follows it for a value function to bootstrap from.
    """
    metadata = {"render_modes": []}

    def __init__(self, tasks: list[PolicyTask], params: ExecuteParams | None = None,
                 policy: PolicyParams | None = None, schedule: TaskSchedule | None = None,
                 horizon: int | None = None):
        if not tasks:
            raise ValueError("GraspEnv needs at least one PolicyTask")
        params, policy = params or ExecuteParams(), policy or PolicyParams()
        self.tasks, self.params, self.policy, self.schedule = tuple(tasks), params, policy, schedule
        longest = max(task_ticks(t, params) for t in self.tasks)
        if horizon is not None and horizon < longest:
            raise ValueError(f"horizon {horizon} is shorter than the longest episode ({longest} ticks)")
        self.horizon = horizon or longest
        self.observation_space, self.action_space = observation_space(), action_space()
        self.episode_number, self.finished = -1, None
        self._layer, self._scene, self._run, self._obs, self._ticks, self._task = None, None, None, None, 0, -1
        self._objects: dict = {}
        self._targets: dict = {}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        from stages.execute.scene import TableScene
        from stages.execute.script import Episode

        super().reset(seed=seed)
        self.episode_number = int(options["episode"]) if options and "episode" in options else self.episode_number + 1
        n = len(self.tasks)
        self._task = self.schedule.task(self.episode_number, n) if self.schedule else self.episode_number % n
        model, placements = self._object(self.tasks[self._task])
        self.close()
        self._scene = TableScene(self._hand_layer().hand, model)
        episode = Episode(self._scene, self._target(self._task), placements[self.tasks[self._task].placement],
                          self.params)
        self._run, self._ticks = ResidualEpisode(episode, self.policy), 0
        self._obs = self._run.observation()
        return self._obs, {"task": self._task, "episode_id": self.tasks[self._task].spec.episode_id}

    def step(self, action):
        if self._run is None:
            raise RuntimeError("GraspEnv.step before reset")
        reward = 0.0
        if not self._run.done:
            reward = self._run.step(action)
            self._obs = self._run.observation()
            if self._run.done:
                self.finished = EpisodeResult(self.episode_number, self._task, self._run.total_reward,
                                              self._run.outcome.success)
        self._ticks += 1
        terminated = self._ticks >= self.horizon
        if terminated and not self._run.done:
            raise RuntimeError(f"episode {self.episode_number} ran past the horizon of {self.horizon} ticks")
        return self._obs, reward, terminated, False, {}

    @property
    def residual_episode(self) -> ResidualEpisode | None:
        """The current episode (its `episode` has the frames, `outcome` once done)."""
        return self._run

    def close(self) -> None:
        if self._scene is not None:
            self._scene.close()
            self._scene = None

    def _hand_layer(self):
        from hoi.hand_layers import hand_layer

        if self._layer is None:
            self._layer = hand_layer("shadowhand", constants.HAND_POINTS)
        return self._layer

    def _object(self, task: PolicyTask):
        """The object model and its placements, loaded once per object: pure data, no simulator state."""
        from stages.execute.episodes import load_object
        from stages.execute.scene import stable_placements

        key = (task.ingest, task.spec.object_id)
        if key not in self._objects:
            model = load_object(Path(task.ingest), task.object_row)
            self._objects[key] = model, stable_placements(model.mesh, constants.STABLE_POSES)
        return self._objects[key]

    def _target(self, index: int) -> Target:
        from stages.execute.episodes import targets

        if index not in self._targets:
            task = self.tasks[index]
            hand = np.array([task.hand_params], dtype=np.float32)
            self._targets[index] = targets(self._hand_layer(), hand, [task.spec], task.object_row)[0]
        return self._targets[index]


# --- weights and checkpoints -------------------------------------------------------------------------------
@dataclass(frozen=True)
class TrainingFigures:
    """Per PPO iteration: the mean over the envs of the episode's total reward, and the success share."""
    mean_reward: tuple[float, ...] = ()
    success: tuple[float, ...] = ()
    timesteps: int = 0

    def metrics(self, window: int = 10) -> dict[str, float]:
        """The last `window` iterations' means, for the stage's metrics."""
        if not self.mean_reward:
            return {"policy_iterations": 0.0, "policy_timesteps": 0.0}
        return {"policy_iterations": float(len(self.mean_reward)), "policy_timesteps": float(self.timesteps),
                "policy_train_reward_final": float(np.mean(self.mean_reward[-window:])),
                "policy_train_success_final": float(np.mean(self.success[-window:]))}


@dataclass(frozen=True, eq=False)
class PolicyWeights:
    """The trained actor-critic: SB3 ActorCriticPolicy's state dict (name → torch tensor), the PolicyParams it
    was trained with (the residual's reach and the reward come from them) and the training figures."""
    state: dict
    params: PolicyParams
    figures: TrainingFigures

    def save(self, path: Path) -> None:
        _write(Path(path), _prefixed("policy.", self.state), {"kind": "weights", **self._meta()})

    @classmethod
    def load(cls, path: Path) -> PolicyWeights:
        tensors, meta = _read(Path(path), "weights")
        return cls._from(tensors, meta, Path(path))

    def _meta(self) -> dict:
        return {"params": asdict(self.params), "figures": asdict(self.figures)}

    @classmethod
    def _from(cls, tensors: dict, meta: dict, path: Path) -> PolicyWeights:
        try:
            params = PolicyParams(**(meta["params"] | {"net_arch": tuple(meta["params"]["net_arch"])}))
            figures = TrainingFigures(**{k: tuple(v) if isinstance(v, list) else v for k, v in meta["figures"].items()})
        except (KeyError, TypeError, ValueError) as e:
            raise PolicyFileError(f"{path}: metadata is not a policy's ({e})") from None
        return cls(_unprefixed("policy.", tensors), params, figures)


@dataclass(frozen=True, eq=False)
class PolicyCheckpoint:
    """Training at an iteration boundary: the weights so far, PPO's optimizer state and the run it belongs to
    (`run`: what must match to resume: seed, envs, horizon, a digest of the tasks and params)."""
    iteration: int
    weights: PolicyWeights
    optimizer: dict             # torch optimizer state_dict
    run: dict

    def save(self, path: Path) -> None:
        """Atomically (a temporary file renamed over `path`)."""
        tensors = _prefixed("policy.", self.weights.state)
        optimizer = flatten_optimizer(self.optimizer, tensors)
        _write(Path(path), tensors, {"kind": "checkpoint", "iteration": self.iteration, "run": self.run,
                                     "optimizer": optimizer, **self.weights._meta()})

    @classmethod
    def load(cls, path: Path) -> PolicyCheckpoint:
        path = Path(path)
        tensors, meta = _read(path, "checkpoint")
        try:
            optimizer = unflatten_optimizer(meta["optimizer"], tensors)
            return cls(int(meta["iteration"]), PolicyWeights._from(tensors, meta, path), optimizer, meta["run"])
        except (KeyError, TypeError) as e:
            raise PolicyFileError(f"{path}: metadata is not a policy checkpoint's ({e})") from None


def _prefixed(prefix: str, state: dict) -> dict:
    return {prefix + k: v.detach().contiguous() for k, v in state.items()}


def _unprefixed(prefix: str, tensors: dict) -> dict:
    return {k[len(prefix):]: v for k, v in tensors.items() if k.startswith(prefix)}


def _write(path: Path, tensors: dict, meta: dict) -> None:
    from safetensors.torch import save_file

    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    # one metadata entry: safetensors writes its metadata map in an order that changes from process to process
    header = {"format": FORMAT, "version": FORMAT_VERSION, **meta}
    save_file(tensors, str(tmp), metadata={"meta": json.dumps(header, sort_keys=True)})
    os.replace(tmp, path)


def _read(path: Path, kind: str) -> tuple[dict, dict]:
    import torch
    from safetensors import SafetensorError
    from safetensors.torch import safe_open

    try:
        with safe_open(str(path), "pt") as f:
            stored, tensors = f.metadata() or {}, {k: f.get_tensor(k) for k in f.keys()}
    except (OSError, SafetensorError) as e:
        raise PolicyFileError(f"{path}: not a readable safetensors file ({e})") from None
    try:
        meta = json.loads(stored.get("meta", "{}"))
    except json.JSONDecodeError as e:
        raise PolicyFileError(f"{path}: its metadata is not JSON ({e})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT or meta.get("version") != FORMAT_VERSION:
        found = meta if isinstance(meta, dict) else {}
        raise PolicyFileError(f"{path}: not a {FORMAT} v{FORMAT_VERSION} file (format {found.get('format')!r}, "
                              f"version {found.get('version')!r})")
    if meta.get("kind") != kind:
        raise PolicyFileError(f"{path}: holds policy {meta.get('kind')!r}, expected {kind!r}")
    for name, tensor in tensors.items():
        if tensor.is_floating_point() and not torch.isfinite(tensor).all():
            raise PolicyFileError(f"{path}: tensor {name!r} holds NaN or infinite values")
    return tensors, meta


# --- training ----------------------------------------------------------------------------------------------
def train_policy(tasks: list[PolicyTask], timesteps: int, n_envs: int, seed: int,
                 checkpoint: str | os.PathLike | Callable[[PolicyCheckpoint], None] | None,
                 log: Callable[[str], None] | None = None, params: ExecuteParams | None = None,
                 policy: PolicyParams | None = None, resume: PolicyCheckpoint | None = None) -> PolicyWeights:
    """PPO on `tasks` for timesteps // (horizon × n_envs) iterations (at least one), each exactly one episode
    per env (n_steps = horizon, the longest task's ticks; shorter episodes are padded: GraspEnv).

    `checkpoint`: a folder, where CHECKPOINT_FILE is written at every iteration boundary and resumed from when
    present; or a callable given each PolicyCheckpoint (the caller stores it and passes it back as `resume`).
    A resumed run ends with the same weights as one that never stopped, bit for bit.
    """
    import torch

    if not tasks or n_envs < 1:
        raise ValueError(f"train_policy needs tasks and n_envs ≥ 1, got {len(tasks)} tasks, n_envs {n_envs}")
    log, params, policy = log or (lambda message: None), params or ExecuteParams(), policy or PolicyParams()
    folder = None if checkpoint is None or callable(checkpoint) else Path(checkpoint)
    if folder is not None and resume is None and (folder / CHECKPOINT_FILE).exists():
        resume = PolicyCheckpoint.load(folder / CHECKPOINT_FILE)
    horizon = max(task_ticks(t, params) for t in tasks)
    iterations = max(1, timesteps // (horizon * n_envs))
    run = _run_identity(tasks, params, policy, seed, n_envs, horizon)
    start = _check_resume(resume, run, iterations, folder)
    log(f"policy: PPO on {len(tasks)} grasps, {n_envs} env(s), {iterations} iterations of {horizon} ticks × "
        f"{n_envs} ({iterations * horizon * n_envs} timesteps)" + (f", resuming at iteration {start}" if start else ""))
    if resume is not None and start == iterations:
        log(f"policy: the checkpoint already holds all {iterations} iterations")
        return resume.weights
    began, threads = time.monotonic(), torch.get_num_threads()
    torch.set_num_threads(1)  # a 64×64 MLP: threads only add overhead, and the envs want the cores
    venv = _vec_env(tasks, params, policy, seed, n_envs, horizon)
    try:
        model = _ppo(venv, policy, seed, horizon)
        if resume:
            model.policy.load_state_dict(resume.weights.state)
            model.policy.optimizer.load_state_dict(resume.optimizer)
        so_far = resume.weights.figures if resume else TrainingFigures()
        figures = _iterate(model, venv, range(start, iterations), so_far,
                           _Training(seed, policy, run, _saver(checkpoint, folder), log))
    finally:
        venv.close()
        torch.set_num_threads(threads)
    log(f"policy: trained to iteration {iterations} ({figures.timesteps} timesteps) in "
        f"{time.monotonic() - began:.0f} s; success over the last 10 iterations "
        f"{figures.metrics()['policy_train_success_final']:.2f}")
    return PolicyWeights(_state(model.policy), policy, figures)


@dataclass(frozen=True)
class _Training:
    seed: int
    policy: PolicyParams
    run: dict                   # PolicyCheckpoint.run
    save: Callable[[PolicyCheckpoint], None]
    log: Callable[[str], None]


def _iterate(model, venv, iterations: range, figures: TrainingFigures, training: _Training) -> TrainingFigures:
    """PPO iterations, each: reseed, one episode per env, update, checkpoint."""
    from stable_baselines3.common.utils import set_random_seed

    n_envs, horizon = venv.num_envs, model.n_steps
    venv.set_options({"episode": iterations.start})
    _, callback = model._setup_learn(iterations.stop * horizon * n_envs, callback=None)  # resets the envs
    model.num_timesteps = iterations.start * horizon * n_envs
    began = logged = time.monotonic()
    for iteration in iterations:
        set_random_seed(_iteration_seed(training.seed, iteration))
        model.collect_rollouts(venv, callback, model.rollout_buffer, n_rollout_steps=horizon)
        model.train()
        results = venv.get_attr("finished")
        if any(r is None or r.episode != iteration for r in results):
            raise RuntimeError(f"policy iteration {iteration}: the envs finished episodes "
                               f"{[r and r.episode for r in results]}, expected {iteration} each")
        figures = TrainingFigures(figures.mean_reward + (float(np.mean([r.total_reward for r in results])),),
                                  figures.success + (float(np.mean([r.success for r in results])),),
                                  model.num_timesteps)
        training.save(PolicyCheckpoint(iteration + 1, PolicyWeights(_state(model.policy), training.policy, figures),
                                       model.policy.optimizer.state_dict(), training.run))
        now = time.monotonic()
        if now - logged >= LOG_EVERY_S or iteration + 1 == iterations.stop:
            logged, rate = now, (iteration + 1 - iterations.start) * horizon * n_envs / (now - began)
            eta = (iterations.stop - iteration - 1) * horizon * n_envs / rate
            training.log(f"policy: iteration {iteration + 1}/{iterations.stop}, {model.num_timesteps} timesteps, "
                         f"{rate:.0f} steps/s, ETA {eta:.0f} s; mean episode reward {figures.mean_reward[-1]:.2f}, "
                         f"success {figures.success[-1]:.2f}")
    return figures


def _ppo(venv, policy: PolicyParams, seed: int, horizon: int):
    from stable_baselines3 import PPO
    from stable_baselines3.common.logger import Logger

    model = PPO("MlpPolicy", venv, learning_rate=policy.learning_rate, n_steps=horizon, batch_size=horizon,
                n_epochs=policy.n_epochs, gamma=policy.gamma, gae_lambda=policy.gae_lambda,
                clip_range=policy.clip_range, policy_kwargs=_policy_kwargs(policy), seed=seed, device="cpu",
                verbose=0)
    model.set_logger(Logger(folder=None, output_formats=[]))  # SB3's default logger makes a temporary folder
    return model


def _policy_kwargs(policy: PolicyParams) -> dict:
    arch = [int(n) for n in policy.net_arch]
    return {"net_arch": {"pi": arch, "vf": arch}, "log_std_init": policy.log_std_init}


def _state(network) -> dict:
    return {k: v.detach().clone() for k, v in network.state_dict().items()}


def _make_env(tasks, params, policy, seed, env_index, n_envs, horizon) -> GraspEnv:
    """Runs in the process that steps the env (a SubprocVecEnv worker): PyBullet connects there."""
    import torch

    torch.set_num_threads(1)
    return GraspEnv(tasks, params, policy, TaskSchedule(seed, env_index, n_envs), horizon)


def _vec_env(tasks, params, policy, seed, n_envs, horizon):
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    factories = [functools.partial(_make_env, list(tasks), params, policy, seed, i, n_envs, horizon)
                 for i in range(n_envs)]
    # spawn: a forked PyBullet or torch state is not safe to use; spawn re-imports this module, which is cheap
    return SubprocVecEnv(factories, start_method="spawn") if n_envs > 1 else DummyVecEnv(factories)


def _iteration_seed(seed: int, iteration: int) -> int:
    from pipeline.shards import seed_sequence

    return int(seed_sequence(seed, STAGE, "policy-iteration", iteration).generate_state(1)[0])


def _run_identity(tasks, params, policy, seed, n_envs, horizon) -> dict:
    digest = hashlib.sha256(json.dumps([asdict(t) for t in tasks], sort_keys=True, default=str).encode()).hexdigest()
    return {"seed": seed, "n_envs": n_envs, "horizon": horizon, "tasks": len(tasks), "tasks_sha256": digest,
            "execute_params": asdict(params), "policy_params": json.loads(json.dumps(asdict(policy)))}


def _check_resume(resume: PolicyCheckpoint | None, run: dict, iterations: int, folder: Path | None) -> int:
    if resume is None:
        return 0
    where = folder / CHECKPOINT_FILE if folder else "the checkpoint to resume"
    differ = sorted(k for k in run if resume.run.get(k) != run[k])
    if differ:
        raise PolicyFileError(f"{where}: belongs to another training run ({', '.join(differ)} differ); "
                              f"remove it to start afresh")
    if resume.iteration > iterations:
        raise PolicyFileError(f"{where}: is at iteration {resume.iteration}, past this run's {iterations}")
    return resume.iteration


def _saver(checkpoint, folder: Path | None) -> Callable[[PolicyCheckpoint], None]:
    if folder is not None:
        return lambda state: state.save(folder / CHECKPOINT_FILE)
    return checkpoint or (lambda state: None)


# --- evaluation --------------------------------------------------------------------------------------------
class ResidualPolicy:
    """The trained policy's mean action: deterministic."""

    def __init__(self, network, params: PolicyParams):
        self.network, self.params = network, params

    @classmethod
    def from_weights(cls, weights: PolicyWeights) -> ResidualPolicy:
        import torch
        from stable_baselines3.common.policies import ActorCriticPolicy

        with torch.random.fork_rng():  # building the network draws initial weights from torch's RNG
            network = ActorCriticPolicy(observation_space(), action_space(), lambda _: 0.0,
                                        **_policy_kwargs(weights.params))
        network.load_state_dict(weights.state)
        network.set_training_mode(False)
        return cls(network, weights.params)

    def act(self, observation: np.ndarray) -> np.ndarray:
        """(OBSERVATION_DIM,) → (ACTION_DIM,), clipped to [-1, 1] as PPO clips its actions for the env."""
        action, _ = self.network.predict(np.asarray(observation, dtype=np.float32), deterministic=True)
        return action


def run_policy_episode(scene, target: Target, placement: np.ndarray, params: ExecuteParams,
                       policy: ResidualPolicy) -> tuple[Outcome, Episode]:
    """The Episode loop with the policy's residual at every tick: its Outcome and the Episode, whose frames
    carry each tick's reward (`episode.record(meta)` makes the rollout record)."""
    from stages.execute.script import Episode

    run = ResidualEpisode(Episode(scene, target, placement, params), policy.params)
    while not run.done:
        run.step(policy.act(run.observation()))
    return run.outcome, run.episode
