"""Small datasets written by the tests in the exact layouts of AffordPose, OakInk-Shape, GRAB and HO-3D,
and a fake MANO model (random but correctly shaped arrays, one of them a chumpy-like object).

None of it is real data: geometry is a box-shaped object and a blob-shaped hand placed so that the
hand touches the object, which is all the importers' checks need.
"""
from __future__ import annotations

import json
import pickle
import sys
import types
from pathlib import Path

import numpy as np
import scipy.sparse
import trimesh

MANO_PARENTS = [-1, 0, 1, 2, 0, 4, 5, 0, 7, 8, 0, 10, 11, 0, 13, 14]
OBJECT_EXTENTS = (0.06, 0.06, 0.12)


# -- MANO ----------------------------------------------------------------------------------------------

class _FakeChumpy:
    """Pickles as `chumpy.ch.Ch` with its array under `x`, as MANO_RIGHT.pkl's shapedirs do."""

    def __init__(self, x):
        self.x = x
        self._dirty_vars = set()


def _chumpy_module():
    chumpy = types.ModuleType("chumpy")
    ch = types.ModuleType("chumpy.ch")
    ch.Ch = _FakeChumpy
    _FakeChumpy.__module__, _FakeChumpy.__qualname__, _FakeChumpy.__name__ = "chumpy.ch", "Ch", "Ch"
    chumpy.ch = ch
    return {"chumpy": chumpy, "chumpy.ch": ch}


def mano_arrays(seed: int = 0) -> dict:
    """A MANO-shaped model: 778 template vertices in a 10 cm blob, joints regressed from vertex groups,
    skinning weights favouring each vertex's nearest joint, small blend shapes."""
    rng = np.random.default_rng(seed)
    v = rng.uniform(-0.05, 0.05, (778, 3)) * np.array([1.0, 0.4, 1.0])
    groups = np.array_split(np.argsort(v[:, 2] + 0.3 * v[:, 0]), 16)
    J_regressor = np.zeros((16, 778))
    for j, idx in enumerate(groups):
        J_regressor[j, idx] = 1.0 / len(idx)
    joints = J_regressor @ v
    d = np.linalg.norm(v[:, None] - joints[None], axis=2)
    weights = np.exp(-d / 0.01)
    weights /= weights.sum(1, keepdims=True)
    faces = np.stack([np.arange(1538) % 776, np.arange(1538) % 776 + 1, np.arange(1538) % 776 + 2], 1)
    q, _ = np.linalg.qr(rng.normal(size=(45, 45)))
    return {
        "v_template": v, "shapedirs": rng.normal(0, 1e-3, (778, 3, 10)), "posedirs": rng.normal(0, 1e-3, (778, 3, 135)),
        "J_regressor": scipy.sparse.csc_matrix(J_regressor), "weights": weights, "f": faces.astype(np.uint32),
        "kintree_table": np.array([[2 ** 32 - 1] + MANO_PARENTS[1:], list(range(16))], dtype=np.int64),
        "hands_components": q, "hands_mean": rng.normal(0, 0.1, 45),
        "bs_style": "lbs", "bs_type": "lrotmin",
    }


def write_mano(path: Path, seed: int = 0, **override) -> Path:
    data = {**mano_arrays(seed), **override}
    modules = _chumpy_module()
    saved = {k: sys.modules.get(k) for k in modules}
    sys.modules.update(modules)
    try:
        data["shapedirs"] = _FakeChumpy(data["shapedirs"])
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(pickle.dumps(data, protocol=2))
    finally:
        for k, old in saved.items():
            if old is None:
                sys.modules.pop(k, None)
            else:
                sys.modules[k] = old
    return path


def dump_pickle(path: Path, obj) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(pickle.dumps(obj, protocol=2))
    return path


def box_mesh():
    return trimesh.creation.box(extents=OBJECT_EXTENTS)


# -- AffordPose ----------------------------------------------------------------------------------------

def obj_lines(vertices, faces, labels=None) -> list[str]:
    v = [f"v {x:.6f} {y:.6f} {z:.6f}" + ("" if labels is None else f" {int(label)}") + "\n"
         for (x, y, z), label in zip(vertices, labels if labels is not None else [None] * len(vertices))]
    return v + [f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in faces]


def graspit_hand(offset) -> tuple[np.ndarray, np.ndarray]:
    """946 vertices in a 6 cm blob at `offset` (metres), with strip triangles."""
    rng = np.random.default_rng(1)
    v = rng.uniform(-0.03, 0.03, (946, 3)) + np.asarray(offset)
    f = np.stack([np.arange(944), np.arange(944) + 1, np.arange(944) + 2], 1)
    return v, f


def affordpose_record(category="mug", affordance="Handle-grasp", obj_trans_mm=(0, 0, 0), obj_quat=(1, 0, 0, 0)):
    """One AffordPose JSON record: the object at its pose, the hand touching its +x side."""
    box = box_mesh().subdivide().subdivide().subdivide()
    labels = np.where(box.vertices[:, 2] > 0.02, 1, np.where(box.vertices[:, 2] < -0.04, 5, 0))
    from scipy.spatial.transform import Rotation

    R = Rotation.from_quat(np.asarray(obj_quat, float)[[1, 2, 3, 0]]).as_matrix()
    t = np.asarray(obj_trans_mm, float) / 1000
    hand_v, hand_f = graspit_hand((0.06, 0.0, 0.02))
    def world(x):
        return x @ R.T + t

    palm = world(hand_v.mean(0, keepdims=True))[0]
    return {
        "rhand_mesh": obj_lines(world(hand_v), hand_f), "dofs": np.linspace(0, 0.5, 16).tolist(),
        "rhand_trans": (palm * 1000).tolist(), "rhand_quat": list(Rotation.from_matrix(R).as_quat()[[3, 0, 1, 2]]),
        "object_mesh": obj_lines(box.vertices, box.faces, labels), "trans_obj": list(obj_trans_mm),
        "quat_obj": list(obj_quat), "afford_name": affordance, "class_name": category,
    }


def write_affordpose(root: Path, items=(("mug", "8501", "Handle-grasp", 2), ("mug", "8501", "Wrap-grasp", 1),
                                        ("bottle", "3415", "Twist", 2)), **record_kw) -> Path:
    for category, obj_id, affordance, n in items:
        folder = root / category / obj_id / f"{obj_id}_{affordance}"
        folder.mkdir(parents=True, exist_ok=True)
        for i in range(1, n + 1):
            (folder / f"{i}.json").write_text(json.dumps(affordpose_record(category, affordance, **record_kw)))
    return root


# -- OakInk-Shape ---------------------------------------------------------------------------------------

def oakink_params(seed=0) -> dict:
    rng = np.random.default_rng(seed)
    return {"pose": rng.normal(0, 0.2, 48).astype(np.float32), "shape": rng.normal(0, 0.5, 10).astype(np.float32),
            "tsl": np.array([0.02, 0.0, 0.0], np.float32)}


def write_oakink(root: Path, grasps=(("mug", "C90001", "0000000001", "0001", None),
                                     ("mug", "C90001", "0000000002", "0002", None),
                                     ("mug", "C90001", "0000000003", "0004", "V90001"),
                                     ("knife", "K90002", "0000000001", "0003", None))) -> Path:
    shape = root / "shape"
    real, virtual = {}, {}
    for i, (cat, obj_id, grasp_id, intent, virtual_id) in enumerate(grasps):
        folder = shape / "oakink_shape_v2" / cat / obj_id / grasp_id
        folder.mkdir(parents=True, exist_ok=True)
        (folder / "source.txt").write_text(f"pass1/{obj_id}_{intent}_0003/2021-10-04-15-40-37\n")
        target = folder / virtual_id if virtual_id else folder
        dump_pickle(target / "hand_param.pkl", oakink_params(i))
        (virtual if virtual_id else real)[virtual_id or obj_id] = {"name": f"obj_{virtual_id or obj_id}"}
    (shape / "metaV2").mkdir(parents=True, exist_ok=True)
    (shape / "metaV2" / "object_id.json").write_text(json.dumps(real))
    (shape / "metaV2" / "virtual_object_id.json").write_text(json.dumps(virtual))
    for table, folder in ((real, "OakInkObjectsV2"), (virtual, "OakInkVirtualObjectsV2")):
        for entry in table.values():
            mesh = box_mesh()
            mesh.apply_translation([0.3, 0.2, 0.1])   # stored off-centre: the importer bbox-centres it
            out = shape / folder / entry["name"] / "align" / f"{entry['name']}.obj"
            out.parent.mkdir(parents=True, exist_ok=True)
            mesh.export(out)
    return root


# -- GRAB --------------------------------------------------------------------------------------------------

def grab_sequence(T=240, obj="mug", seed=0) -> dict:
    """A right hand that travels to the object and holds it for the second half of the sequence."""
    rng = np.random.default_rng(seed)
    from scipy.spatial.transform import Rotation

    obj_go = np.tile(Rotation.from_euler("z", 30, degrees=True).as_rotvec(), (T, 1))
    obj_t = np.tile([0.4, -0.1, 0.8], (T, 1))
    R = Rotation.from_rotvec(obj_go[0]).as_matrix()
    # GRAB's object vertices are v @ R + t: the object-frame point p sits at p @ R + t in the world
    approach = np.clip(1 - np.arange(T) / (T / 2), 0, 1)[:, None]
    hand_in_obj = np.array([0.02, 0.0, 0.0]) + approach * np.array([0.4, 0.0, 0.0])
    transl = hand_in_obj @ R + obj_t
    rhand = {"params": {"global_orient": np.zeros((T, 3)), "hand_pose": rng.normal(0, 0.1, (T, 24)),
                        "transl": transl, "fullpose": np.zeros((T, 45))},
             "vtemp": "tools/subject_meshes/male/s1_rhand.ply"}
    return {"obj_name": np.array(obj), "framerate": np.array(120.0), "n_frames": np.array(T),
            "rhand": np.array(rhand, dtype=object),
            "object": np.array({"params": {"global_orient": obj_go, "transl": obj_t},
                                "object_mesh": f"tools/object_meshes/contact_meshes/{obj}.ply"}, dtype=object)}


def write_grab(root: Path,
               seqs=(("s1", "mug", "drink", 1), ("s1", "apple", "eat", 1), ("s2", "mug", "pass", 1))) -> Path:
    for subject, obj, action, n in seqs:
        (root / subject).mkdir(parents=True, exist_ok=True)
        np.savez(root / subject / f"{obj}_{action}_{n}.npz", **grab_sequence(obj=obj))
        mesh = root / "tools/object_meshes/contact_meshes" / f"{obj}.ply"
        if not mesh.exists():
            mesh.parent.mkdir(parents=True, exist_ok=True)
            box_mesh().export(mesh)
    return root


# -- HO-3D -------------------------------------------------------------------------------------------------

def ho3d_meta(obj="025_mug", seed=0) -> dict:
    rng = np.random.default_rng(seed)
    obj_rot = np.array([[0.3], [-0.2], [0.5]])
    obj_trans = np.array([0.05, -0.02, -0.5])
    from scipy.spatial.transform import Rotation

    R = Rotation.from_rotvec(obj_rot[:, 0]).as_matrix()
    return {"handPose": rng.normal(0, 0.2, 48), "handTrans": R @ np.array([0.02, 0.0, 0.0]) + obj_trans,
            "handBeta": rng.normal(0, 0.5, 10), "objRot": obj_rot, "objTrans": obj_trans, "objName": obj,
            "camMat": np.array([[614.6, 0, 320.0], [0, 614.6, 240.0], [0, 0, 1]]),
            "handJoints3D": rng.normal(size=(21, 3)), "objCorners3D": rng.normal(size=(8, 3)), "objLabel": 1}


def write_ho3d(root: Path, frames=(("train", "MC1", "0000", "025_mug"), ("train", "MC1", "0001", "025_mug"),
                                   ("evaluation", "SM1", "0000", "006_mustard_bottle"))) -> Path:
    for i, (split, seq, frame, obj) in enumerate(frames):
        dump_pickle(root / split / seq / "meta" / f"{frame}.pkl", ho3d_meta(obj, i))
        model = root / "models" / obj / "textured_simple.obj"
        if not model.exists():
            model.parent.mkdir(parents=True, exist_ok=True)
            box_mesh().export(model)
    return root


# -- running ingest in this process -----------------------------------------------------------------------

def engine(store: Path, source: str, **params):
    from pipeline.registry import load_dag
    from pipeline.runner import Engine
    from pipeline.store import Store

    overrides = {"source": source, **{k: str(v) for k, v in params.items()}}
    return Engine(load_dag(), Store(store), "tiny", {"ingest": overrides})


def run_ingest(store: Path, source: str, **params) -> Path:
    """Build ingest from `source`; the artifact's folder."""
    e = engine(store, source, **params)
    e.run(["ingest"], report=lambda line: None)
    return store / "ingest" / e.plan("ingest").key


class InProcess:
    """Runs a stage's shards in this process, one after another: a one-worker pool without starting it."""

    def run(self, fn, shards, on_done) -> None:
        from pipeline.shards import run_shard

        for shard in shards:
            on_done(shard, run_shard(fn, shard))


def refused(store: Path, source: str, **params) -> str:
    """Ingest's code on bad input, run in this process (a build process costs seconds of imports): the
    error's message. `refused_by_the_engine` checks the engine's part too."""
    from pipeline.context import Context
    from pipeline.progress import Logger
    from schemas.errors import GrasplineError
    from stages.ingest.run import run

    plan = engine(store, source, **params).plan("ingest")
    out = store / "partial"
    out.mkdir(parents=True)
    inputs = {name: Path(path) for name, path in plan.input_paths.items()}
    try:
        run(Context("ingest", plan.key, plan.params, plan.seed, out, {}, inputs, InProcess(), Logger("ingest")))
    except (GrasplineError, ValueError) as e:
        return str(e)
    raise AssertionError(f"ingest of {source} succeeded; expected an error")


def refused_by_the_engine(store: Path, source: str, **params) -> str:
    """Run ingest on bad input through the engine: the error message, after checking that nothing was
    committed."""
    from pipeline.runner import StageFailed

    try:
        run_ingest(store, source, **params)
    except (StageFailed, ValueError) as e:
        message = str(e)
    else:
        raise AssertionError(f"ingest of {source} succeeded; expected an error")
    assert not list((store / "ingest").glob("*/manifest.json")), "an artifact was committed from bad input"
    current = store / "ingest" / "current.json"
    assert not current.exists() or "tiny" not in json.loads(current.read_text())
    return message
