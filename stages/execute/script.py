"""One episode: a target grasp carried out by the scripted hand, tick by tick.

    pre-grasp (target palm backed off along its outward normal, fingers open)
      → approach → close (past the target joints: `squeeze`) → lift 20 cm → hold      holding, hooking
      → approach → close (Press, Support, Lever: the palm `press_m` on) → hold          contact classes

The script gives, at every control tick, a palm pose and joint targets; a learned policy adds residuals
to them (`Episode.tick(residual)`), so the script and the policy run the same scene and the same checks.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from schemas.taxonomy import HANDLE_GRASP, LEVER, LIFT, PRESS, PULL, SUPPORT, WRAP_GRASP
from stages.execute import params as constants
from stages.execute.params import ExecuteParams
from stages.execute.scene import TableScene, palm_keypoints

LIFTED_ACTIONS = (HANDLE_GRASP, WRAP_GRASP, LIFT, PULL)  # holding and hooking classes: success is a lift
PRESSED_ACTIONS = (PRESS, SUPPORT, LEVER)  # contact classes that touch with a placed palm or finger
WRIST_JOINTS = 2  # WRJ1, WRJ0 come first in ShadowHand.joint_names: they place the palm, not the fingers


@dataclass(frozen=True)
class Target:
    """A grasp to carry out, in the object's frame (metres): the palm pose and joints of the hand."""
    palm: np.ndarray            # (4, 4)
    q: np.ndarray               # (24,) coupled, within limits
    keypoints: np.ndarray       # (21, 3)
    hand_points: np.ndarray     # (H, 3) surface points but the forearm's and wrist's: the table-clearance test
    action: int
    target_parts: np.ndarray    # part indices the instruction names


@dataclass(frozen=True)
class Outcome:
    success: bool
    lifted_m: float             # the object's rise above its rest pose at the end
    touching_at_end: bool
    part_contact_s: float       # longest run of contact with the instructed part
    max_move_m: float           # the object's largest distance from its rest pose
    mpjpe_cm: float             # keypoints achieved at closure vs the target, in the object's frame
    fol_cm: float               # final object position vs the goal (rest + lift, or rest)


@dataclass
class Frames:
    """What is recorded at each control tick (rollouts and checks read it)."""
    time_s: list = field(default_factory=list)
    phase: list = field(default_factory=list)
    q: list = field(default_factory=list)
    target: list = field(default_factory=list)
    effort: list = field(default_factory=list)
    palm: list = field(default_factory=list)        # (7,) position, quaternion xyzw
    object: list = field(default_factory=list)      # (7,)
    contacts: list = field(default_factory=list)    # (n, 5)
    on_part: list = field(default_factory=list)     # bool: some contact lies on the instructed part
    reward: list = field(default_factory=list)


def smoothstep(u: float) -> float:
    u = min(max(u, 0.0), 1.0)
    return u * u * (3 - 2 * u)


class Episode:
    """A scripted episode in `scene` from the target's rest placement; call `tick` until `done`."""

    def __init__(self, scene: TableScene, target: Target, placement: np.ndarray, params: ExecuteParams):
        self.scene, self.target, self.params = scene, target, params
        self.steps_per_tick = max(1, round(1 / (params.record_hz * constants.TIME_STEP_S)))
        self.tick_s = self.steps_per_tick * constants.TIME_STEP_S
        self.rest = scene.place_object(placement, round(params.settle_s / constants.TIME_STEP_S))
        self.rest_com = self._com(self.rest)
        self.grasp = self.rest @ target.palm
        self.q_close = self._closed(target.q)
        self.q_open = target.q.copy()
        self.q_open[WRIST_JOINTS:] *= params.preshape
        self.lifted = target.action in LIFTED_ACTIONS
        self.press_m = params.press_m if target.action in PRESSED_ACTIONS else 0.0
        self.pregrasp = self._pregrasp()
        self.schedule = [("approach", params.approach_s), ("close", params.close_s)]
        self.schedule += [("lift", params.lift_s)] if self.lifted else []
        self.schedule += [("hold", params.hold_s)]
        self.duration_s = sum(s for _, s in self.schedule)
        self.time_s, self.frames, self.mpjpe_cm = 0.0, Frames(), float("nan")
        self._tree = cKDTree(scene.model.points)
        scene.teleport_hand(self.pregrasp, self.q_open)
        scene.hand.set_collision_with(scene.object, params.approach_collisions)
        self._colliding = params.approach_collisions

    @property
    def done(self) -> bool:
        return self.time_s >= self.duration_s - 1e-9

    def _closed(self, q: np.ndarray) -> np.ndarray:
        finger = slice(WRIST_JOINTS, None)
        closed = q.copy()
        closed[finger] = (1 + self.params.squeeze) * q[finger]
        hand = self.scene.hand.hand
        return np.clip(closed, hand.lower.numpy(), hand.upper.numpy())

    def _pregrasp(self) -> np.ndarray:
        """The grasp's palm backed off along +y (its outward normal), raised to clear the table."""
        pose = self.grasp.copy()
        shift = constants.BACK_OFF_M * pose[:3, 1]
        lowest = self._world_hand_points()[:, 2].min() + shift[2]
        pose[:3, 3] += shift
        pose[2, 3] += max(0.0, constants.TABLE_CLEARANCE_M - lowest)
        return pose

    def _world_hand_points(self) -> np.ndarray:
        return self.target.hand_points @ self.rest[:3, :3].T + self.rest[:3, 3]

    def _com(self, object_pose: np.ndarray) -> np.ndarray:
        return object_pose[:3, :3] @ self.scene.centre_of_mass + object_pose[:3, 3]

    def command(self, time_s: float) -> tuple[str, np.ndarray, np.ndarray]:
        """The script at `time_s`: phase, palm pose (4, 4), joint targets (24,)."""
        start = 0.0
        for name, length in self.schedule:
            if time_s < start + length or name == self.schedule[-1][0]:
                break
            start += length
        u = smoothstep((time_s - start) / length)
        palm, q = self.grasp.copy(), self.q_close
        if name == "approach":
            palm[:3, 3] = (1 - u) * self.pregrasp[:3, 3] + u * self.grasp[:3, 3]
            q = self.q_open
        elif name == "close":
            q = (1 - u) * self.q_open + u * self.q_close
            palm[:3, 3] -= u * self.press_m * self.grasp[:3, 1]
        elif name == "lift":
            palm[2, 3] += u * self.params.lift_m
        elif self.lifted:  # hold, lifted
            palm[2, 3] += self.params.lift_m
        else:  # hold, contact classes
            palm[:3, 3] -= self.press_m * self.grasp[:3, 1]
        return name, palm, q

    def tick(self, residual: tuple[np.ndarray, np.ndarray] | None = None, reward: float | None = None) -> None:
        """One control tick: the script's command (plus a residual palm shift (3,) and joint offset (24,)),
        `steps_per_tick` physics steps, one recorded frame."""
        phase, palm, q = self.command(self.time_s + self.tick_s)
        if phase != "approach" and not self._colliding:
            self.scene.hand.set_collision_with(self.scene.object, True)
            self._colliding = True
        if residual is not None:
            palm = palm.copy()
            palm[:3, 3] += residual[0]
            hand = self.scene.hand.hand
            q = np.clip(q + residual[1], hand.lower.numpy(), hand.upper.numpy())
        self.scene.drive(palm, q)
        self.scene.step(self.steps_per_tick)
        self.time_s += self.tick_s
        self._record(phase, q, reward)
        if phase == "close" and self.command(self.time_s + self.tick_s)[0] != "close":
            self.mpjpe_cm = self.keypoint_error_cm()

    def _record(self, phase: str, target: np.ndarray, reward: float | None) -> None:
        f = self.frames
        q, effort = self.scene.joint_state()
        object_pose, contacts = self.scene.object_pose(), self.scene.contacts()
        f.time_s.append(self.time_s)
        f.phase.append(phase)
        f.q.append(q)
        f.target.append(np.asarray(target, dtype=float))
        f.effort.append(effort)
        f.palm.append(_pose7(self.scene.palm_pose()))
        f.object.append(_pose7(object_pose))
        f.contacts.append(contacts)
        f.on_part.append(self._on_part(contacts, object_pose))
        f.reward.append(np.nan if reward is None else float(reward))

    def _on_part(self, contacts: np.ndarray, object_pose: np.ndarray) -> bool:
        if not len(contacts):
            return False
        local = (contacts[:, 1:4] - object_pose[:3, 3]) @ object_pose[:3, :3]
        parts = self.scene.model.part_index[self._tree.query(local)[1]]
        return bool(np.isin(parts, self.target.target_parts).any())

    def keypoint_error_cm(self) -> float:
        """Mean distance of the 21 keypoints, achieved vs target, in the object's current frame, cm."""
        q, _ = self.scene.joint_state()
        world = palm_keypoints(self.scene.hand.hand, self.scene.palm_pose(), q)
        pose = self.scene.object_pose()
        local = (world - pose[:3, 3]) @ pose[:3, :3]
        return 100 * float(np.linalg.norm(local - self.target.keypoints, axis=1).mean())

    def record(self, meta: dict):
        """The frames as a rollout record (stages/execute/rollouts.py)."""
        from stages.execute.rollouts import EpisodeRecord

        f = self.frames
        reward = np.array(f.reward) if not np.isnan(f.reward).all() else None
        return EpisodeRecord(meta, self.scene.hand.hand.joint_names, np.array(f.time_s), np.array(f.q),
                             np.array(f.target), np.array(f.effort), np.array(f.palm), np.array(f.object),
                             tuple(f.phase), tuple(f.contacts), reward)

    def outcome(self) -> Outcome:
        f, p = self.frames, self.params
        coms = np.array([self._com(_matrix(o)) for o in f.object])
        move = np.linalg.norm(coms - self.rest_com, axis=1)
        lifted_m = float(coms[-1, 2] - self.rest_com[2])
        touching = bool(len(f.contacts[-1]))
        part_contact_s = _longest_run(f.on_part) * self.tick_s
        goal = self.rest_com + (np.array([0.0, 0, p.lift_m]) if self.lifted else 0)
        if self.lifted:
            success = lifted_m >= p.lift_success_m and touching
        else:
            success = part_contact_s >= p.contact_success_s - 1e-9 and float(move.max()) < p.contact_max_move_m
        return Outcome(bool(success), lifted_m, touching, part_contact_s, float(move.max()), self.mpjpe_cm,
                       100 * float(np.linalg.norm(coms[-1] - goal)))


def _longest_run(flags: list[bool]) -> int:
    best = run = 0
    for flag in flags:
        run = run + 1 if flag else 0
        best = max(best, run)
    return best


def _pose7(pose: np.ndarray) -> np.ndarray:
    return np.concatenate([pose[:3, 3], Rotation.from_matrix(pose[:3, :3]).as_quat()])


def _matrix(pose7: np.ndarray) -> np.ndarray:
    pose = np.eye(4)
    pose[:3, :3] = Rotation.from_quat(pose7[3:]).as_matrix()
    pose[:3, 3] = pose7[:3]
    return pose
