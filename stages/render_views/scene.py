"""An object as one PyBullet body per part, so TinyRenderer's segmentation mask is the part mask."""
from __future__ import annotations

import colorsys

import numpy as np
import pybullet as p


def part_colours(n_parts: int, rng: np.random.Generator, change: float) -> np.ndarray:
    """(n_parts, 4) RGBA: a product colour, with some parts in a colour of their own."""
    def draw():
        return np.array(colorsys.hsv_to_rgb(rng.uniform(), rng.uniform(0.25, 0.85), rng.uniform(0.35, 0.85)))

    base = draw()
    colours = []
    for _ in range(n_parts):
        own = rng.uniform() < change
        shade = draw() if own else np.clip(base * rng.uniform(0.8, 1.1), 0, 1)
        colours.append([*shade, 1.0])
    return np.asarray(colours)


OUT_OF_PICTURE_M = 1e3  # a hidden part's body is moved this far up: beyond the camera's far plane (10 m)


class PartsScene:
    def __init__(self, mesh, face_part: np.ndarray, colours: np.ndarray):
        self.client = p.connect(p.DIRECT)
        self.body_part = {}
        for part in range(len(colours)):
            faces = np.asarray(mesh.faces)[face_part == part]
            if not len(faces):
                continue
            used, local = np.unique(faces, return_inverse=True)
            shape = p.createVisualShape(p.GEOM_MESH, vertices=np.asarray(mesh.vertices)[used].tolist(),
                                        indices=local.reshape(-1).tolist(), rgbaColor=colours[part].tolist(),
                                        physicsClientId=self.client)
            self.body_part[p.createMultiBody(0, -1, shape, physicsClientId=self.client)] = part
        self.centre = np.asarray(mesh.bounds.mean(0))
        self.radius = float(np.linalg.norm(mesh.extents)) / 2

    def close(self) -> None:
        p.disconnect(self.client)

    def distance(self, fov_deg: float, fill: float) -> float:
        """Camera distance at which the bounding sphere spans `fill` of the image height."""
        return self.radius / (fill * np.tan(np.radians(fov_deg) / 2))

    def render(self, yaw_deg: float, pitch_deg: float, size: int, fov_deg: float, fill: float, hidden=()):
        """RGB (size, size, 3) uint8 on white, and (size, size) int16 part index (-1 background); the
        parts in `hidden` are moved out of the picture (the framing stays that of the whole object)."""
        for body, part in self.body_part.items():
            p.resetBasePositionAndOrientation(body, [0, 0, OUT_OF_PICTURE_M if part in hidden else 0], [0, 0, 0, 1],
                                              physicsClientId=self.client)
        view = p.computeViewMatrixFromYawPitchRoll(self.centre.tolist(), self.distance(fov_deg, fill), yaw_deg,
                                                   pitch_deg, 0, 2, physicsClientId=self.client)
        projection = p.computeProjectionMatrixFOV(fov_deg, 1.0, 0.01, 10.0, physicsClientId=self.client)
        _, _, rgb, _, seg = p.getCameraImage(size, size, view, projection, renderer=p.ER_TINY_RENDERER,
                                             flags=p.ER_SEGMENTATION_MASK_OBJECT_AND_LINKINDEX,
                                             lightDirection=[0.4, -0.6, 1.0], physicsClientId=self.client)
        rgb = np.asarray(rgb, dtype=np.uint8).reshape(size, size, 4)[..., :3].copy()
        body = np.asarray(seg, dtype=np.int64).reshape(size, size) & ((1 << 24) - 1)
        mask = np.full((size, size), -1, dtype=np.int16)
        seen = np.asarray(seg).reshape(size, size) >= 0
        for b, part in self.body_part.items():
            mask[seen & (body == b)] = part
        rgb[mask < 0] = 255
        return rgb, mask

    def pixels_per_metre(self, size: int, fov_deg: float, fill: float) -> float:
        """Image scale at the object's centre."""
        return size / (2 * self.distance(fov_deg, fill) * np.tan(np.radians(fov_deg) / 2))
