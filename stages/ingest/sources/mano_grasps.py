"""MANO grasps of the OakInk, GRAB and HO-3D importers: batched through the MANO layer, moved into the
object frame, checked to lie at the object, and stored in the smplx convention of hoi.mano."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from schemas.ingest import UNLABELLED
from stages.ingest.sources.common import DatasetError, ImportedGrasp, ImportedObject

BATCH = 256
MAX_WRIST_TO_OBJECT_M = 0.5   # a wrist this far from the object centre is not grasping it: wrong units


class MANOGrasps:
    """Collects grasps (`add`), then poses them all at once (`grasps`)."""

    def __init__(self, env):
        self.env = env
        self.items: list[dict] = []

    def add(self, sample_id: str, obj: ImportedObject, global_orient, hand_pose, betas, transl, path: Path, record: str,
            *, source: dict, rot=None, trans=None, transl_is_wrist: bool = False, wrist_field: str = "transl") -> None:
        """One grasp. hand_pose: 45 axis-angle or k PCA coefficients (flat hand mean). (rot, trans): the
        object frame from the data's frame, x_o = rot x + trans (None: already the object frame).
        transl_is_wrist: `transl` is the wrist's position (OakInk's tsl), not the smplx translation."""
        self.items.append(dict(sample_id=sample_id, obj=obj, go=np.asarray(global_orient, np.float64),
                               hp=np.asarray(hand_pose, np.float64), betas=np.asarray(betas, np.float64),
                               transl=np.asarray(transl, np.float64), path=path, record=record, source=source,
                               rot=None if rot is None else np.asarray(rot, np.float64),
                               trans=None if trans is None else np.asarray(trans, np.float64),
                               wrist=transl_is_wrist, wrist_field=wrist_field))

    def grasps(self) -> list[ImportedGrasp]:
        out = []
        groups: dict[tuple, list[dict]] = {}
        for item in self.items:   # one batch per kind of hand pose (45 axis-angle or k PCA)
            groups.setdefault((item["hp"].shape[-1], item["wrist"]), []).append(item)
        done = {}
        for members in groups.values():
            for start in range(0, len(members), BATCH):
                for item, grasp in zip(members[start:start + BATCH], self._pose(members[start:start + BATCH])):
                    done[id(item)] = grasp
        for item in self.items:
            out.append(done[id(item)])
        return out

    def _pose(self, items: list[dict]) -> list[ImportedGrasp]:
        import torch

        from hoi.mano import reframe

        layer = self.env.mano()

        def stack(key):
            return np.stack([it[key] for it in items])

        go, betas, transl = stack("go"), stack("betas"), stack("transl")
        with torch.no_grad():
            hand_pose = layer.full_pose(torch.as_tensor(stack("hp"), dtype=layer.dtype)).double().numpy()   # (B, 45)
            if items[0]["wrist"]:   # wrist position → smplx translation: t = wrist − J0(β)
                _, J = layer.shaped(torch.as_tensor(betas, dtype=layer.dtype))
                transl = transl - J[:, 0].double().numpy()
            rot = np.stack([np.eye(3) if it["rot"] is None else it["rot"] for it in items])            # (B, 3, 3)
            trans = np.stack([np.zeros(3) if it["trans"] is None else it["trans"] for it in items])    # (B, 3)
            go, transl = reframe(layer, go, transl, betas, rot, trans)
            out = layer(go, hand_pose, betas, transl)
        vertices, joints = out.vertices.numpy().astype(np.float32), out.joints.double().numpy()
        faces = layer.faces.numpy()
        grasps = []
        for i, it in enumerate(items):
            centre = (it["obj"].vertices.min(0) + it["obj"].vertices.max(0)) / 2
            gap = float(np.linalg.norm(joints[i, 0] - centre))
            if not np.isfinite(vertices[i]).all():
                raise DatasetError(it["path"], it["record"], "pose", "the posed hand has non-finite vertices")
            if gap > MAX_WRIST_TO_OBJECT_M:
                raise DatasetError(it["path"], it["record"], it["wrist_field"],
                                   f"puts the wrist {gap:.2f} m from the object's centre; expected metres in the "
                                   f"object's frame")
            pose = {"global_orient": go[i], "hand_pose": hand_pose[i], "betas": betas[i], "transl": transl[i],
                    "source_record": it["source"]}
            grasps.append(ImportedGrasp(it["sample_id"], it["obj"].object_id, UNLABELLED, "mano", pose,
                                        vertices[i], faces, joints[i]))
        return grasps
