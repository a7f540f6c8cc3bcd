"""CPU renders of a hand and an object with PyBullet's TinyRenderer (no GPU, no display)."""
from __future__ import annotations

import numpy as np
import pybullet as p

from hoi.physics import compound_obj

WHITE = (1.0, 1.0, 1.0)


class Scene:
    """A PyBullet world for pictures: one object mesh, optionally a ShadowHand posed around it."""

    def __init__(self, mesh, hand=None, palm_pose: np.ndarray | None = None, q: np.ndarray | None = None,
                 object_rgba=(0.55, 0.65, 0.85, 1.0)):
        self.client = p.connect(p.DIRECT)
        visual = p.createVisualShape(p.GEOM_MESH, fileName=str(compound_obj([mesh])), rgbaColor=object_rgba,
                                     physicsClientId=self.client)
        self.object = p.createMultiBody(0, -1, visual, physicsClientId=self.client)
        self.hand = None
        if hand is not None:
            from hoi.shadowhand.bullet import BulletHand

            self.hand = BulletHand(hand, self.client, palm_pose, q, use_fixed_base=True)
        self.centre = np.asarray(mesh.bounds.mean(0))
        self.radius = float(np.linalg.norm(mesh.extents)) / 2

    def close(self) -> None:
        p.disconnect(self.client)

    def render(self, yaw_deg: float, pitch_deg: float = -25.0, size: int = 224, distance_scale: float = 2.6,
               target=None, segmentation: bool = False):
        """RGB (size, size, 3) uint8, and with `segmentation` the per-pixel body/link ids."""
        target = self.centre if target is None else target
        view = p.computeViewMatrixFromYawPitchRoll(list(map(float, target)), max(self.radius * distance_scale, 0.12),
                                                   yaw_deg, pitch_deg, 0, 2, physicsClientId=self.client)
        projection = p.computeProjectionMatrixFOV(40, 1.0, 0.01, 5.0, physicsClientId=self.client)
        flags = p.ER_SEGMENTATION_MASK_OBJECT_AND_LINKINDEX if segmentation else p.ER_NO_SEGMENTATION_MASK
        _, _, rgb, _, seg = p.getCameraImage(size, size, view, projection, renderer=p.ER_TINY_RENDERER, flags=flags,
                                             lightDirection=[0.4, -0.6, 1.0], physicsClientId=self.client)
        rgb = np.asarray(rgb, dtype=np.uint8).reshape(size, size, 4)[..., :3]
        return (rgb, np.asarray(seg).reshape(size, size)) if segmentation else rgb


def contact_sheet(images: list[np.ndarray], labels: list[str], columns: int) -> np.ndarray:
    """Tile equally sized RGB images into one, each with its label written under it."""
    from PIL import Image, ImageDraw

    h, w = images[0].shape[:2]
    rows = -(-len(images) // columns)
    sheet = Image.new("RGB", (columns * w, rows * (h + 14)), WHITE and (255, 255, 255))
    draw = ImageDraw.Draw(sheet)
    for i, (image, label) in enumerate(zip(images, labels)):
        x, y = (i % columns) * w, (i // columns) * (h + 14)
        sheet.paste(Image.fromarray(image), (x, y))
        draw.text((x + 3, y + h), label[:40], fill=(0, 0, 0))
    return np.asarray(sheet)
