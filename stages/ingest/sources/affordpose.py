"""AffordPose (Jian et al., ICCV 2023): GraspIt hand grasps with per-vertex object affordance labels.

    <root>/<class>/<obj_id>/<obj_id>_<Affordance>/<n>.json
        rhand_mesh   OBJ lines of the posed hand (946 vertices, metres, world frame)
        dofs         16 GraspIt joint values (radians)
        rhand_trans  palm position, millimetres          rhand_quat  palm rotation (w, x, y, z)
        object_mesh  OBJ lines `v x y z L` (metres, L = AffordPose affordance id) and `f a b c`
        trans_obj    object position, millimetres        quat_obj    object rotation (w, x, y, z)
        afford_name  the grasp's affordance              class_name  the object class

The dataset has no split: objects go to train / val / test by md5(obj_id) mod 10 and the params'
split_fractions, so test objects are unseen. Everything is moved into the object frame (the object
never moves; the hand is posed around it). The sample's label is `afford_name`.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from schemas.taxonomy import ACTIONS, AFFORDANCES, CATEGORIES, NO_GRASP
from stages.ingest.sources.common import (
    DatasetError,
    ImportedGrasp,
    ImportedObject,
    array,
    check_metres,
    need,
    parse_obj_lines,
    quat_wxyz_to_matrix,
    relative,
    split_by_fractions,
)

HAND_VERTICES = 946
MM = 1e-3
PALM_TO_MESH_MAX_M = 0.02   # the palm origin lies on the hand: farther means wrong translation units
POINT_LABELS = frozenset(range(len(AFFORDANCES))) - {NO_GRASP}   # id 2 is a hand-pose class only


def discover(root: Path) -> list[Path]:
    files = sorted(root.glob("*/*/*/*.json"))
    if not files:
        raise DatasetError(root, "(dataset)", "layout",
                           "no <class>/<obj_id>/<obj_id>_<Affordance>/<n>.json files found")
    return files


def category_of(name: str) -> str:
    """AffordPose class names as our categories ("handlebottle", "Handle_Bottle" → "handle-bottle")."""
    canon = name.strip().lower().replace("_", "-").replace(" ", "-")
    return {"handlebottle": "handle-bottle", "scissor": "scissors"}.get(canon, canon)


def read(spec, params, env) -> tuple[list[ImportedObject], list[ImportedGrasp]]:
    root = spec.path
    objects: dict[str, ImportedObject] = {}
    grasps = []
    files = discover(root)
    progress = env.log.progress(len(files), "files")
    for path in files:
        obj, grasp = read_file(path, root, spec, params)
        objects.setdefault(obj.object_id, obj)
        grasps.append(grasp)
        progress.advance()
    return list(objects.values()), grasps


def read_file(path: Path, root: Path, spec, params) -> tuple[ImportedObject, ImportedGrasp]:
    rel = relative(path, root)
    class_dir, obj_id, afford_dir = path.relative_to(root).parts[:3]
    record = f"{afford_dir}/{path.stem}"
    data = _load_json(path, record)
    category = category_of(str(need(data, "class_name", path, record)))
    if category not in CATEGORIES:
        raise DatasetError(path, record, "class_name", f"unknown category {data['class_name']!r}; "
                                                       f"expected one of {', '.join(CATEGORIES)}")
    if category != category_of(class_dir):
        raise DatasetError(path, record, "class_name",
                           f"{data['class_name']!r} disagrees with its folder {class_dir!r}")
    label = _affordance(need(data, "afford_name", path, record), afford_dir, obj_id, path, record)

    R_o = quat_wxyz_to_matrix(need(data, "quat_obj", path, record), path, record, "quat_obj")
    t_o = array(need(data, "trans_obj", path, record), (3,), path, record, "trans_obj") * MM
    R_h = quat_wxyz_to_matrix(need(data, "rhand_quat", path, record), path, record, "rhand_quat")
    t_h = array(need(data, "rhand_trans", path, record), (3,), path, record, "rhand_trans") * MM
    dofs = array(need(data, "dofs", path, record), (16,), path, record, "dofs")
    hand_v, hand_f, _ = parse_obj_lines(need(data, "rhand_mesh", path, record), path, record, "rhand_mesh")
    if len(hand_v) != HAND_VERTICES:
        raise DatasetError(path, record, "rhand_mesh",
                           f"has {len(hand_v)} vertices, expected {HAND_VERTICES} (the GraspIt hand)")
    check_metres(hand_v, path, record, "rhand_mesh", max_extent_m=0.5)
    palm_gap = float(np.linalg.norm(hand_v - t_h, axis=1).min())
    if palm_gap > PALM_TO_MESH_MAX_M:
        raise DatasetError(path, record, "rhand_trans", f"puts the palm {palm_gap * 100:.1f} cm from the hand mesh; "
                                                        f"expected millimetres")
    obj_v, obj_f, labels = parse_obj_lines(need(data, "object_mesh", path, record), path, record, "object_mesh",
                                           labelled=True)
    check_metres(obj_v, path, record, "object_mesh")
    bad = sorted(set(labels.tolist()) - POINT_LABELS)
    if bad:
        raise DatasetError(path, record, "object_mesh", f"per-vertex affordance id(s) {bad} are not part labels "
                                                        f"(expected {sorted(POINT_LABELS)})")

    from scipy.spatial.transform import Rotation

    # world → object frame: x_o = R_oᵀ (x_w − t_o)
    def to_obj(x):
        return (x - t_o) @ R_o

    palm_rot = R_o.T @ R_h
    quat = Rotation.from_matrix(palm_rot).as_quat()[[3, 0, 1, 2]]
    object_id = f"affordpose-{category}-{obj_id}"
    obj = ImportedObject(object_id, category, split_by_fractions(obj_id, params.split_fractions), spec.role,
                         obj_v, obj_f, labels, {"format": "affordpose", "class_name": data["class_name"],
                                                "obj_id": obj_id, "mesh_file": rel})
    pose = {"root_trans": to_obj(t_h[None])[0], "root_quat_wxyz": quat * np.sign(quat[0] or 1), "dofs": dofs,
            "source_record": {"file": rel, "afford_name": data["afford_name"]}}
    grasp = ImportedGrasp(f"affordpose-{obj_id}-{AFFORDANCES[label]}-{path.stem}", object_id, label, "graspit16", pose,
                          to_obj(hand_v), hand_f, None)
    return obj, grasp


def _load_json(path: Path, record: str) -> dict:
    try:
        data = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise DatasetError(path, record, "(file)", f"is not valid JSON ({e}); truncated?") from None
    if not isinstance(data, dict):
        raise DatasetError(path, record, "(file)", f"expected a JSON object, got {type(data).__name__}")
    return data


def _affordance(name, afford_dir: str, obj_id: str, path: Path, record: str) -> int:
    by_name = {a.lower(): i for i, a in enumerate(AFFORDANCES)}
    label = by_name.get(str(name).strip().lower())
    if label is None or label not in ACTIONS:
        raise DatasetError(path, record, "afford_name", f"unknown affordance {name!r}; expected one of "
                                                        f"{', '.join(AFFORDANCES[a] for a in ACTIONS)}")
    prefix, _, folder_name = afford_dir.partition("_")
    if prefix != obj_id or by_name.get(folder_name.lower()) != label:
        raise DatasetError(path, record, "afford_name", f"{name!r} disagrees with its folder {afford_dir!r} "
                                                        f"(expected <obj_id>_<Affordance>)")
    return label
