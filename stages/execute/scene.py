"""The execution scene: a table, one free object resting on it in a stable pose, and a ShadowHand whose
forearm is pulled by a force-limited constraint and whose joints are position motors (hoi.shadowhand.bullet).

World frame: z up, the table's top at z = 0. The object's own frame (ingest's, where grasps live) sits
at `ObjectBody.pose()` in the world.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet as p
import torch
from scipy.spatial.transform import Rotation

from hoi.physics import compound_obj
from hoi.shadowhand import ShadowHand
from hoi.shadowhand.bullet import BulletHand
from stages.execute import params as constants

PARKED_Z_M = 1.0  # where the hand waits, far above the table, while the object settles
TABLE_RGBA, OBJECT_RGBA = (0.80, 0.72, 0.60, 1.0), (0.55, 0.65, 0.85, 1.0)
TABLE_BLIND_LINKS = ("forearm", "wrist")  # REFERENCE.md: the 4 kg forearm would hit the table; no contacts


@dataclass(frozen=True)
class ObjectModel:
    """One object in its own frame, metres: what the scene simulates and what contacts are read against."""
    object_id: str
    category: str
    mesh: object                # trimesh.Trimesh, watertight
    pieces: list                # convex pieces (trimesh) for the simulator
    points: np.ndarray          # (N, 3) surface sample (ingest's)
    normals: np.ndarray         # (N, 3) outward unit normals
    part_index: np.ndarray      # (N,) part of each point
    part_names: list[str]

    @property
    def mass_kg(self) -> float:
        return constants.CATEGORY_MASS_KG.get(self.category, constants.DEFAULT_MASS_KG)

    @property
    def friction(self) -> float:
        return constants.CATEGORY_FRICTION.get(self.category, constants.DEFAULT_FRICTION)


def stable_placements(mesh, count: int) -> list[np.ndarray]:
    """Up to `count` (4, 4) object-frame → world transforms that rest the mesh on z = 0, centred over
    the table's origin: trimesh's quasi-static stable poses, the most probable first, keeping those that
    tip over only past STABLE_POSE_MIN_TIP_DEG."""
    transforms, probabilities = mesh.compute_stable_poses(center_mass=mesh.center_mass, n_samples=1, threshold=0.0)
    placements = []
    for i in np.argsort(-np.asarray(probabilities), kind="stable"):
        pose = np.asarray(transforms[i], dtype=float).copy()
        vertices = mesh.vertices @ pose[:3, :3].T + pose[:3, 3]
        centre = pose[:3, :3] @ mesh.center_mass + pose[:3, 3]
        pose[:2, 3] -= centre[:2]
        pose[2, 3] -= vertices[:, 2].min()
        if tipping_angle_deg(vertices - [*centre[:2], vertices[:, 2].min()], centre[2] - vertices[:, 2].min()) \
                >= constants.STABLE_POSE_MIN_TIP_DEG:
            placements.append(pose)
        if len(placements) == count:
            break
    return placements


def tipping_angle_deg(vertices: np.ndarray, com_height: float, support_m: float = 1e-3) -> float:
    """How far an object resting on z = 0 (vertices (V, 3), its centre of mass over the origin at
    `com_height`) must tilt before it topples: atan(distance from the centre of mass's foot to the edge
    of the support polygon / its height)."""
    from scipy.spatial import ConvexHull, QhullError

    foot = vertices[vertices[:, 2] < support_m, :2]
    try:
        hull = ConvexHull(foot)
    except (QhullError, ValueError):  # fewer than 3 points or all on a line: it rests on an edge
        return 0.0
    inside = -(hull.equations[:, :2] @ np.zeros(2) + hull.equations[:, 2])  # distance to each edge
    return float(np.degrees(np.arctan2(max(inside.min(), 0.0), com_height)))


def feasible_placement(placements: list[np.ndarray], hand_points: np.ndarray, depth_m: float) -> int | None:
    """The first placement that keeps every point of the target hand (H, 3), object frame, at most
    `depth_m` below the table's top; None when no placement does (the grasp is infeasible on a table)."""
    for i, pose in enumerate(placements):
        if (hand_points @ pose[:3, :3].T + pose[:3, 3])[:, 2].min() >= -depth_m:
            return i
    return None


class TableScene:
    """One PyBullet world: table, object, hand. Poses are (4, 4) world transforms."""

    def __init__(self, hand: ShadowHand, model: ObjectModel):
        self.model = model
        self.client = p.connect(p.DIRECT)
        p.setPhysicsEngineParameter(fixedTimeStep=constants.TIME_STEP_S, physicsClientId=self.client)
        p.setGravity(0, 0, -constants.GRAVITY, physicsClientId=self.client)
        self.table = self._table()
        self.object, self.centre_of_mass = self._object(model), np.asarray(model.mesh.center_mass, dtype=float)
        self.hand = BulletHand(hand, self.client, _parked(), np.zeros(len(hand.joint_names)))
        for name in TABLE_BLIND_LINKS:
            p.setCollisionFilterPair(self.hand.body, self.table, self.hand.link_ids[hand.link_names.index(name)], -1, 0,
                                     physicsClientId=self.client)
        self._link_of = {pid: i for i, pid in enumerate(self.hand.link_ids)}
        self._palm_link = self.hand.link_ids[hand.tree.root]
        self._palm_in_base: dict[tuple, np.ndarray] = {}   # by wrist joint angles: the palm seen from the forearm
        self._wrist = self._wrist_constraint()

    def close(self) -> None:
        p.disconnect(self.client)

    def _table(self) -> int:
        half = constants.TABLE_HALF_EXTENT_M
        shape = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=self.client)
        visual = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=TABLE_RGBA, physicsClientId=self.client)
        body = p.createMultiBody(0, shape, visual, basePosition=[0, 0, -half[2]], physicsClientId=self.client)
        p.changeDynamics(body, -1, lateralFriction=constants.TABLE_FRICTION, physicsClientId=self.client)
        return body

    def _object(self, model: ObjectModel) -> int:
        shape = p.createCollisionShape(p.GEOM_MESH, fileName=str(compound_obj(model.pieces)),
                                       physicsClientId=self.client)
        visual = p.createVisualShape(p.GEOM_MESH, fileName=str(compound_obj([model.mesh])), rgbaColor=OBJECT_RGBA,
                                     physicsClientId=self.client)
        body = p.createMultiBody(model.mass_kg, shape, visual, baseInertialFramePosition=list(model.mesh.center_mass),
                                 physicsClientId=self.client)
        p.changeDynamics(body, -1, lateralFriction=model.friction, restitution=0.0,
                         rollingFriction=constants.ROLLING_FRICTION, spinningFriction=constants.SPINNING_FRICTION,
                         physicsClientId=self.client)
        return body

    def _wrist_constraint(self) -> int:
        # A base's constraint frame is its centre-of-mass frame: the forearm link frame sits at the
        # inverse of the inertial offset in it, so the constraint's child frame is the link's pose.
        info = p.getDynamicsInfo(self.hand.body, -1, physicsClientId=self.client)
        link_in_com = np.linalg.inv(_pose(info[3], info[4]))
        base = self.hand.link_poses()[0]
        wrist = p.createConstraint(self.hand.body, -1, -1, -1, p.JOINT_FIXED, [0, 0, 0],
                                   parentFramePosition=link_in_com[:3, 3].tolist(),
                                   childFramePosition=base[:3, 3].tolist(),
                                   parentFrameOrientation=_quat(link_in_com[:3, :3]),
                                   childFrameOrientation=_quat(base[:3, :3]), physicsClientId=self.client)
        p.changeConstraint(wrist, maxForce=constants.WRIST_MAX_FORCE_N, physicsClientId=self.client)
        return wrist

    # --- state -----------------------------------------------------------------------------------
    def place_object(self, placement: np.ndarray, settle_steps: int) -> np.ndarray:
        """Object frame at `placement`, hand parked; settle; returns the object's rest pose (4, 4)."""
        self.teleport_hand(_parked(), np.zeros(len(self.hand.hand.joint_names)))
        com = placement @ np.append(self.centre_of_mass, 1.0)
        p.resetBasePositionAndOrientation(self.object, com[:3].tolist(), _quat(placement[:3, :3]),
                                          physicsClientId=self.client)
        p.resetBaseVelocity(self.object, [0, 0, 0], [0, 0, 0], physicsClientId=self.client)
        self.step(settle_steps)
        return self.object_pose()

    def object_pose(self) -> np.ndarray:
        pos, quat = p.getBasePositionAndOrientation(self.object, physicsClientId=self.client)  # at the COM
        pose = _pose(pos, quat)
        pose[:3, 3] -= pose[:3, :3] @ self.centre_of_mass
        return pose

    def teleport_hand(self, palm_pose: np.ndarray, q: np.ndarray) -> None:
        self.hand.reset(palm_pose, q)
        p.resetBaseVelocity(self.hand.body, [0, 0, 0], [0, 0, 0], physicsClientId=self.client)
        self.drive(palm_pose, q)

    def drive(self, palm_pose: np.ndarray, q: np.ndarray) -> None:
        """Pull the palm towards `palm_pose` (through the forearm) and the joints towards `q` (24,)."""
        base = palm_pose @ np.linalg.inv(self._palm_from_base(q))
        p.changeConstraint(self._wrist, jointChildPivot=base[:3, 3].tolist(),
                           jointChildFrameOrientation=_quat(base[:3, :3]), maxForce=constants.WRIST_MAX_FORCE_N,
                           physicsClientId=self.client)
        self.hand.set_targets(q)

    def _palm_from_base(self, q: np.ndarray) -> np.ndarray:
        """(4, 4) the palm in the forearm's frame: the two wrist joints alone place it (the torch FK once
        per wrist angle pair; an episode keeps one)."""
        wrist = tuple(np.asarray(q[:2], dtype=float).tolist())
        if wrist not in self._palm_in_base:
            self._palm_in_base[wrist] = np.linalg.inv(self.hand.base_pose(np.eye(4), np.asarray(q, dtype=float)))
        return self._palm_in_base[wrist]

    def palm_pose(self) -> np.ndarray:
        """(4, 4) the palm link's world pose."""
        state = p.getLinkState(self.hand.body, self._palm_link, computeForwardKinematics=True,
                               physicsClientId=self.client)
        return _pose(state[4], state[5])

    def step(self, steps: int) -> None:
        for _ in range(steps):
            p.stepSimulation(physicsClientId=self.client)

    def joint_state(self) -> tuple[np.ndarray, np.ndarray]:
        """(24,) positions and (24,) applied motor torques."""
        states = p.getJointStates(self.hand.body, self.hand.joint_ids, physicsClientId=self.client)
        return np.array([s[0] for s in states]), np.array([s[3] for s in states])

    def render(self, size: int, yaw_deg: float = 45.0, pitch_deg: float = -20.0) -> np.ndarray:
        """(size, size, 3) uint8 TinyRenderer picture, looking at the object from 60 cm."""
        target = self.object_pose()[:3, 3] + [0, 0, 0.05]
        view = p.computeViewMatrixFromYawPitchRoll(target.tolist(), 0.6, yaw_deg, pitch_deg, 0, 2,
                                                   physicsClientId=self.client)
        projection = p.computeProjectionMatrixFOV(45, 1.0, 0.01, 5.0, physicsClientId=self.client)
        _, _, rgb, _, _ = p.getCameraImage(size, size, view, projection, renderer=p.ER_TINY_RENDERER,
                                           flags=p.ER_NO_SEGMENTATION_MASK, lightDirection=[0.4, -0.6, 1.0],
                                           physicsClientId=self.client)
        return np.asarray(rgb, dtype=np.uint8).reshape(size, size, 4)[..., :3]

    def contacts(self) -> np.ndarray:
        """(n, 5) hand–object contacts: hand link index (hand.link_names order), position on the object
        (world, m), normal force (N)."""
        points = p.getContactPoints(self.hand.body, self.object, physicsClientId=self.client)
        return np.array([[self._link_of[c[3]], *c[6], c[9]] for c in points], dtype=float).reshape(-1, 5)


def _parked() -> np.ndarray:
    pose = np.eye(4)
    pose[2, 3] = PARKED_Z_M
    return pose


def _quat(rot: np.ndarray) -> list[float]:
    return Rotation.from_matrix(rot).as_quat().tolist()  # (x, y, z, w), PyBullet's order


def _pose(pos, quat_xyzw) -> np.ndarray:
    pose = np.eye(4)
    pose[:3, :3] = Rotation.from_quat(quat_xyzw).as_matrix()
    pose[:3, 3] = pos
    return pose


def palm_keypoints(hand: ShadowHand, palm_pose: np.ndarray, q: np.ndarray) -> np.ndarray:
    """(21, 3) keypoints of the hand with its palm at `palm_pose` (4, 4) and joints q (24,)."""
    pose = torch.as_tensor(palm_pose, dtype=torch.float64)[None]
    poses = hand.forward_kinematics(pose[:, :3, 3], pose[:, :3, :3], torch.as_tensor(q, dtype=torch.float64)[None])
    return hand.keypoints(poses)[0].numpy()
