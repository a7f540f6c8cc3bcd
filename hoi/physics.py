"""Grasp physics in PyBullet, as GraspTTA and DexGraspNet test grasps (REFERENCE.md).

The hand is fixed (mass 0: a static body made of its collision capsules and boxes where the grasp
put them); the object is dynamic: its convex pieces (per-part V-HACD), 1 kg, friction 3, restitution 0. Under
gravity of 9.8 m/s² along each of the six axis directions, for 1 s at 1/240 s steps, a grasp holds if
the object stays in contact with the hand and its centre of mass moves less than a threshold. The
displacement under −z gravity (the object frame's down) is GraspTTA's simulation displacement; its
public code stops after 35 steps, we run the full second.
"""
from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pybullet as p

from hoi.cache import cache_dir

TIME_STEP_S = 1 / 240
GRAVITY = 9.8
OBJECT_MASS_KG = 1.0
FRICTION = 3.0
CHECK_EVERY = 24  # steps between early-exit checks of a test with give_up_cm
DIRECTIONS = np.array([[0, 0, -1], [0, 0, 1], [1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0]], dtype=float)


@dataclass(frozen=True)
class HoldResult:
    displacement_cm: np.ndarray  # (6,) per gravity direction, DIRECTIONS order; [0] is −z
    contact_kept: np.ndarray     # (6,) bool

    def held(self, max_displacement_cm: float) -> bool:
        return bool(self.contact_kept.all() and (self.displacement_cm < max_displacement_cm).all())


@dataclass(frozen=True)
class HandShapes:
    """Collision primitives of one posed hand, in the object frame."""
    kind: np.ndarray   # (K,) "capsule" | "box"
    size: np.ndarray   # (K, 3): capsule (radius, half length, 0), box half extents
    rot: np.ndarray    # (K, 3, 3)
    pos: np.ndarray    # (K, 3)


class GraspSimulator:
    """One PyBullet world holding one object; grasps are tested one after another."""

    def __init__(self, convex_pieces: list, centre_of_mass: np.ndarray, seconds: float = 1.0):
        """convex_pieces: trimesh meshes (hoi.objects.physics.convex_decomposition), in the object frame."""
        self.client = p.connect(p.DIRECT)
        p.setPhysicsEngineParameter(fixedTimeStep=TIME_STEP_S, physicsClientId=self.client)
        self.steps = int(round(seconds / TIME_STEP_S))
        self.com = np.asarray(centre_of_mass, dtype=float)
        shape = p.createCollisionShape(p.GEOM_MESH, fileName=str(compound_obj(convex_pieces)),
                                       physicsClientId=self.client)
        self.object = p.createMultiBody(baseMass=OBJECT_MASS_KG, baseCollisionShapeIndex=shape,
                                        baseInertialFramePosition=self.com.tolist(), physicsClientId=self.client)
        p.changeDynamics(self.object, -1, lateralFriction=FRICTION, restitution=0.0, physicsClientId=self.client)

    def close(self) -> None:
        p.disconnect(self.client)

    def _hand_body(self, hand: HandShapes) -> int:
        kinds, radii, lengths, extents, positions, orientations = [], [], [], [], [], []
        for kind, size, rot, pos in zip(hand.kind, hand.size, hand.rot, hand.pos):
            kinds.append(p.GEOM_CAPSULE if kind == "capsule" else p.GEOM_BOX)
            radii.append(float(size[0]))
            lengths.append(float(2 * size[1]))
            extents.append(size.tolist())
            positions.append(pos.tolist())
            orientations.append(_quat_xyzw(rot))
        shape = p.createCollisionShapeArray(kinds, radii=radii, lengths=lengths, halfExtents=extents,
                                            collisionFramePositions=positions,
                                            collisionFrameOrientations=orientations, physicsClientId=self.client)
        body = p.createMultiBody(baseMass=0, baseCollisionShapeIndex=shape, physicsClientId=self.client)
        p.changeDynamics(body, -1, lateralFriction=FRICTION, restitution=0.0, physicsClientId=self.client)
        return body

    def test(self, hand: HandShapes, directions: np.ndarray = DIRECTIONS,
             give_up_cm: float | None = None) -> HoldResult:
        """Hold the object in `hand` under gravity along each direction for `steps` steps. With
        `give_up_cm`, the first direction in which the object moves farther than that ends the test
        (checked every CHECK_EVERY steps): the rest are recorded as NaN and not kept."""
        body = self._hand_body(hand)
        moved, kept = np.full(len(directions), np.nan), np.zeros(len(directions), dtype=bool)
        try:
            for i, d in enumerate(directions):
                # PyBullet places a base by its centre of mass: at self.com the object is where the grasp saw it.
                p.resetBasePositionAndOrientation(self.object, self.com.tolist(), [0, 0, 0, 1],
                                                  physicsClientId=self.client)
                p.resetBaseVelocity(self.object, [0, 0, 0], [0, 0, 0], physicsClientId=self.client)
                p.setGravity(*(GRAVITY * d), physicsClientId=self.client)
                for step in range(1, self.steps + 1):
                    p.stepSimulation(physicsClientId=self.client)
                    if give_up_cm is not None and step % CHECK_EVERY == 0 and self._moved_cm() > give_up_cm:
                        break
                moved[i] = self._moved_cm()
                kept[i] = len(p.getContactPoints(body, self.object, physicsClientId=self.client)) > 0
                if give_up_cm is not None and (moved[i] > give_up_cm or not kept[i]):
                    break
            return HoldResult(moved, kept)
        finally:
            p.removeBody(body, physicsClientId=self.client)

    def _moved_cm(self) -> float:
        """How far the object's centre of mass is from where it started, in cm."""
        com, _ = p.getBasePositionAndOrientation(self.object, physicsClientId=self.client)  # PyBullet: the COM
        return 100 * float(np.linalg.norm(np.asarray(com) - self.com))


def compound_obj(pieces: list) -> Path:
    """The pieces as one OBJ with an `o` group each, which PyBullet loads as a compound of convex
    hulls; cached by content."""
    lines, offset = [], 1
    for i, piece in enumerate(pieces):
        lines.append(f"o piece{i}")
        lines += [f"v {x:.7f} {y:.7f} {z:.7f}" for x, y, z in np.asarray(piece.vertices)]
        lines += [f"f {a + offset} {b + offset} {c + offset}" for a, b, c in np.asarray(piece.faces)]
        offset += len(piece.vertices)
    text = "\n".join(lines) + "\n"
    path = cache_dir("compound") / f"{hashlib.sha256(text.encode()).hexdigest()[:32]}.obj"
    if not path.exists():
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        tmp.write_text(text)
        os.replace(tmp, path)
    return path


def _quat_xyzw(rot: np.ndarray) -> list[float]:
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(rot).as_quat().tolist()
