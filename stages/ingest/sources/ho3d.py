"""HO-3D (Hampali et al., CVPR 2020): video frames of a MANO hand holding a YCB object.

    <root>/train/<seq>/meta/<id>.pkl, <root>/evaluation/<seq>/meta/<id>.pkl    (pickles, latin1)
        handPose (48 axis-angle, flat hand mean), handTrans (3), handBeta (10), objRot (3 Rodrigues),
        objTrans (3), objName (YCB id), camMat (3, 3)
    <root>/models/<objName>/textured_simple.obj      the YCB models (HO-3D ships them separately)

Poses are in HO-3D's OpenGL camera frame (x right, y up, the camera looks down −z), in metres: an
object in view has z < 0. Hand and object share that frame, so the hand goes into the object frame
with x_o = Rᵀ (x_c − t), R = Rodrigues(objRot). The camera pose is kept per sample in the OpenCV
convention (`camera_from_object_opencv`, diag(1, −1, −1) applied) with `camMat`, so pixels are
camMat · x for OpenCV camera points. Splits: train → train, evaluation → test (HO-3D's; the same
objects appear in both). Every `ho3d_frame_stride`-th frame of a sequence is taken.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from stages.ingest.sources.common import (
    DatasetError,
    ImportedGrasp,
    ImportedObject,
    array,
    load_mesh,
    load_pickle,
    need,
    relative,
    rodrigues,
)
from stages.ingest.sources.mano_grasps import MANOGrasps

SPLITS = {"train": "train", "evaluation": "test"}
MODEL_FILE = "models/{name}/textured_simple.obj"
OBJECTS = ("003_cracker_box", "004_sugar_box", "006_mustard_bottle", "010_potted_meat_can", "011_banana",
           "019_pitcher_base", "021_bleach_cleanser", "025_mug", "035_power_drill", "037_scissors")
OPENGL_TO_OPENCV = np.diag([1.0, -1.0, -1.0])
MAX_DISTANCE_M = 5.0


def discover(root: Path, stride: int) -> list[tuple[str, Path]]:
    out = []
    for folder, split in SPLITS.items():
        for seq in sorted(p for p in (root / folder).glob("*") if (p / "meta").is_dir()):
            metas = sorted((seq / "meta").glob("*.pkl"))
            out += [(split, p) for p in metas[::stride]]
    if not out:
        raise DatasetError(root, "(dataset)", "layout", "no train|evaluation/<seq>/meta/<id>.pkl files found")
    return out


def read(spec, params, env) -> tuple[list[ImportedObject], list[ImportedGrasp]]:
    root = spec.path
    records = [_read_meta(path, split, root) for split, path in discover(root, params.ho3d_frame_stride)]
    objects: dict[str, ImportedObject] = {}
    hands = MANOGrasps(env)
    progress = env.log.progress(len(records), "frames")
    for r in records:
        if r["name"] not in objects:
            objects[r["name"]] = _object(root, r, spec)
        R, t = r["obj_rot"], r["obj_trans"]
        hands.add(r["sample_id"], objects[r["name"]], r["hand_pose"][:3], r["hand_pose"][3:], r["betas"],
                  r["hand_trans"], r["path"], r["record"], rot=R.T, trans=-R.T @ t, wrist_field="handTrans",
                  source=r["source"])
        progress.advance()
    grasps = hands.grasps()
    for r, g in zip(records, grasps):   # a sample keeps its sequence's split, whatever its object's
        g.extra["split"] = r["split"]
    return list(objects.values()), grasps


def _read_meta(path: Path, split: str, root: Path) -> dict:
    seq = path.parent.parent.name
    record = f"{seq}/{path.stem}"
    data = load_pickle(path, record)

    def get(key):
        return need(data, key, path, record)

    name = get("objName")
    if not isinstance(name, str) or name not in OBJECTS:
        raise DatasetError(path, record, "objName",
                           f"unknown object {name!r}; expected a HO-3D YCB id ({', '.join(OBJECTS)})")
    hand_pose = array(get("handPose"), (48,), path, record, "handPose")
    obj_rot = rodrigues(array(get("objRot"), (3,), path, record, "objRot"))[0]
    fields = {key: array(get(key), (3,), path, record, key) for key in ("handTrans", "objTrans")}
    for key, value in fields.items():
        if np.linalg.norm(value) > MAX_DISTANCE_M:
            raise DatasetError(path, record, key, f"is {np.linalg.norm(value):.1f} m from the camera; expected metres")
    if fields["objTrans"][2] >= 0:
        raise DatasetError(path, record, "objTrans", f"has z = {fields['objTrans'][2]:+.3f}: an object in view of an "
                                                     f"OpenGL camera has z < 0 (is it in the OpenCV frame?)")
    cam = array(get("camMat"), (3, 3), path, record, "camMat")
    camera_from_object = np.eye(4)
    camera_from_object[:3, :3] = OPENGL_TO_OPENCV @ obj_rot
    camera_from_object[:3, 3] = OPENGL_TO_OPENCV @ fields["objTrans"]
    return {"path": path, "record": record, "name": name, "hand_pose": hand_pose,
            "betas": array(get("handBeta"), (10,), path, record, "handBeta"), "hand_trans": fields["handTrans"],
            "obj_rot": obj_rot, "obj_trans": fields["objTrans"], "sample_id": f"ho3d-{split}-{seq}-{path.stem}",
            "split": split,
            "source": {"file": relative(path, root), "sequence": seq, "frame": path.stem, "camMat": cam.tolist(),
                       "camera_from_object_opencv": camera_from_object.tolist()}}


def _object(root: Path, r: dict, spec) -> ImportedObject:
    mesh = root / MODEL_FILE.format(name=r["name"])
    if not mesh.is_file():
        raise DatasetError(r["path"], r["record"], "objName",
                           f"no YCB model for {r['name']!r} at {relative(mesh, root)}")
    v, f = load_mesh(mesh, r["name"])
    # HO-3D reuses its objects across splits: the object's split is that of its first frame seen
    return ImportedObject(f"ho3d-{r['name']}", r["name"], r["split"], spec.role, v, f, None,
                          {"format": "ho3d", "objName": r["name"], "mesh_file": relative(mesh, root)})
