"""The ShadowHand in a PyBullet client: placed by its palm pose, J1/J0 coupled, position controlled.

PyBullet's base is the forearm link; `BulletHand` converts palm poses to forearm poses with the torch
kinematics, so palm poses mean the same here as in `ShadowHand.forward_kinematics`. PyBullet reports
and resets the base at its centre of mass; this class hides that and always speaks link frames. The
URDF is stable at PyBullet's default 1/240 s step (see `urdf.py` on armature). Hand self-collision is
off unless asked for; contacts with any other body (a floor) can be switched off per body.
"""
import numpy as np
import pybullet as p
import torch
from scipy.spatial.transform import Rotation

from hoi.shadowhand.hand import ShadowHand

# Soft J1 -> J0 coupling: PyBullet's gear keeps q_J1 + ratio * q_J0 = 0 (velocity level, with erp
# pulling position drift back); ratio = coef_J0 / coef_J1 = 0.00705 / -0.00805 is the MJCF tendon at
# the centre of its band (PyBullet's `gearRatio=-1` would impose q_J0 = q_J1 instead).
GEAR_MAX_FORCE = 5.0  # N m; larger than any finger actuator (0.9 N m), so the gear wins
GEAR_ERP = 0.2


class BulletHand:
    """One hand body in `client`. Joint vectors are (24,) in `hand.joint_names` order; poses (4, 4)."""

    def __init__(self, hand: ShadowHand, client: int, palm_pose: np.ndarray, q: np.ndarray | None = None, *,
                 use_fixed_base: bool = False, self_collision: bool = False):
        self.hand, self.client = hand.to("cpu", torch.float64), client
        q = np.zeros(len(hand.joint_names)) if q is None else np.asarray(q, dtype=float)
        flags = p.URDF_USE_INERTIA_FROM_FILE | (p.URDF_USE_SELF_COLLISION if self_collision else 0)
        base = self.base_pose(palm_pose, q)
        self.body = p.loadURDF(str(hand.urdf_path), base[:3, 3], _quat(base[:3, :3]),
                               useFixedBase=use_fixed_base, flags=flags, physicsClientId=client)
        n_joints = p.getNumJoints(self.body, physicsClientId=client)
        info = [p.getJointInfo(self.body, j, physicsClientId=client) for j in range(n_joints)]
        by_joint = {i[1].decode(): i[0] for i in info}
        by_link = {i[12].decode(): i[0] for i in info} | {self.hand.link_names[0]: -1}
        self.joint_ids = [by_joint[n] for n in hand.joint_names]  # PyBullet joint index per hand joint
        self._effort = [info[j][10] for j in self.joint_ids]  # the MJCF actuators' force limits
        self.link_ids = [by_link[n] for n in hand.link_names]  # PyBullet link index per hand link (-1: base)
        dyn = p.getDynamicsInfo(self.body, -1, physicsClientId=client)
        self._base_inertial = _pose(dyn[3], dyn[4])  # base centre-of-mass frame in the base link frame
        if self_collision:
            self._filter_self_collision()
        self._distal = {d for d, _ in hand.coupled}
        self._add_gears()
        self.reset(palm_pose, q)
        self.set_targets(q)

    def _add_gears(self) -> None:
        for (distal, middle), (coef_distal, coef_middle) in zip(self.hand.coupled, self.hand.coupling_coef.tolist()):
            gear = p.createConstraint(self.body, self.joint_ids[middle], self.body, self.joint_ids[distal],
                                      p.JOINT_GEAR, [1, 0, 0], [0, 0, 0], [0, 0, 0], physicsClientId=self.client)
            p.changeConstraint(gear, gearRatio=coef_distal / coef_middle, maxForce=GEAR_MAX_FORCE, erp=GEAR_ERP,
                               physicsClientId=self.client)

    def base_pose(self, palm_pose: np.ndarray, q: np.ndarray) -> np.ndarray:
        """The forearm (URDF base) link pose that puts the palm at `palm_pose` with joints `q`."""
        palm = torch.as_tensor(np.asarray(palm_pose, dtype=float))[None]
        q = torch.as_tensor(np.asarray(q, dtype=float))[None]
        return self.hand.base_pose(palm[:, :3, 3], palm[:, :3, :3], q)[0].numpy()

    def reset(self, palm_pose: np.ndarray, q: np.ndarray) -> None:
        """Teleport: joints to q (as given: `couple` it first for a tendon-consistent state), palm to pose."""
        com = self.base_pose(palm_pose, q) @ self._base_inertial
        p.resetBasePositionAndOrientation(self.body, com[:3, 3], _quat(com[:3, :3]), physicsClientId=self.client)
        for joint, angle in zip(self.joint_ids, q):
            p.resetJointState(self.body, joint, float(angle), physicsClientId=self.client)

    def set_targets(self, q: np.ndarray, force_scale: float = 1.0) -> None:
        """Position control towards q. Each joint pushes with at most its MJCF actuator force times
        `force_scale`; coupled distal joints are left to their gear (their q entries are ignored)."""
        for i, (joint, angle) in enumerate(zip(self.joint_ids, q)):
            if i in self._distal:
                p.setJointMotorControl2(self.body, joint, p.VELOCITY_CONTROL, force=0, physicsClientId=self.client)
            else:
                p.setJointMotorControl2(self.body, joint, p.POSITION_CONTROL, targetPosition=float(angle),
                                        force=force_scale * self._effort[i], physicsClientId=self.client)

    def joint_positions(self) -> np.ndarray:
        """(24,)"""
        states = p.getJointStates(self.body, self.joint_ids, physicsClientId=self.client)
        return np.array([s[0] for s in states])

    def link_poses(self) -> np.ndarray:
        """(L, 4, 4) world poses of the URDF link frames, in `hand.link_names` order."""
        pos, quat = p.getBasePositionAndOrientation(self.body, physicsClientId=self.client)
        poses = {-1: _pose(pos, quat) @ np.linalg.inv(self._base_inertial)}
        ids = [i for i in self.link_ids if i >= 0]
        for i, state in zip(ids, p.getLinkStates(self.body, ids, computeForwardKinematics=True,
                                                 physicsClientId=self.client)):
            poses[i] = _pose(state[4], state[5])
        return np.stack([poses[i] for i in self.link_ids])

    def palm_pose(self) -> np.ndarray:
        return self.link_poses()[self.hand.tree.root]

    def set_collision_with(self, other_body: int, enabled: bool, other_link: int = -1) -> None:
        """Turn contacts between every hand link and `other_body`'s link (e.g. a floor) on or off."""
        for link in self.link_ids:
            p.setCollisionFilterPair(self.body, other_body, link, other_link, int(enabled),
                                     physicsClientId=self.client)

    def _filter_self_collision(self) -> None:
        """Keep only the link pairs `ShadowHand.self_penetration` checks (not touching ones, e.g. parent
        and child capsules, which overlap at every joint)."""
        allowed = set(self.hand.self_collision.link_pairs)
        n = len(self.link_ids)
        for a in range(n):
            for b in range(a + 1, n):
                if (a, b) not in allowed:
                    p.setCollisionFilterPair(self.body, self.body, self.link_ids[a], self.link_ids[b], 0,
                                             physicsClientId=self.client)


def _quat(rot: np.ndarray) -> list[float]:
    return Rotation.from_matrix(rot).as_quat().tolist()  # (x, y, z, w), PyBullet's order


def _pose(pos, quat_xyzw) -> np.ndarray:
    pose = np.eye(4)
    pose[:3, :3] = Rotation.from_quat(quat_xyzw).as_matrix()
    pose[:3, 3] = pos
    return pose
