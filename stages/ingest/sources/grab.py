"""GRAB (Taheri et al., ECCV 2020): whole-body grasp sequences at 120 fps; we take the right hand.

    <root>/s1 … s10/<obj>_<action>_<n>.npz      one sequence (pickled dicts in 0-d object arrays)
        rhand.params: global_orient (T, 3), hand_pose (T, 24 PCA), transl (T, 3) [, fullpose (T, 45)]
        rhand.vtemp:  the subject's hand template (tools/subject_meshes/<gender>/<sbj>_rhand.ply), optional
        object.params: global_orient (T, 3), transl (T, 3); the object's vertices are v @ R + t, i.e. R
                      applied transposed (R = Rodrigues(global_orient))
    <root>/tools/object_meshes/contact_meshes/<obj>.ply

The .npz is read member by member: plain arrays without pickle, object members through the
restricted loader (hoi.safe_pickle), never `np.load(allow_pickle=True)`. The hand uses MANO with 24 PCA
components and the flat hand mean (as GRAB's own code). GRAB poses a personal hand template per
subject; when the dataset has it, the betas that fit it best (least squares on the blend shapes) stand
in for it, so the stored pose is plain MANO; the fit's RMS goes to `source_record`.

Grasp frames are chosen by contact: every `grab_frame_stride`-th frame is posed, the right hand is
moved into the object frame, and a frame's contact is the number of hand vertices within 5 mm of the
object's surface; the `grab_frames_per_sequence` frames with the most contact (at least
`grab_min_contact_vertices`, and `grab_min_gap_frames` apart) become samples. GRAB's object split:
test mug, wineglass, camera, binoculars, fryingpan, toothpaste; val apple, toothbrush, elephant, hand.
"""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from stages.ingest.sources.common import (
    DatasetError,
    ImportedGrasp,
    ImportedObject,
    array,
    load_mesh,
    load_npz,
    need,
    relative,
    rodrigues,
)
from stages.ingest.sources.mano_grasps import MANOGrasps

SUBJECTS = tuple(f"s{i}" for i in range(1, 11))
MESH_DIR = "tools/object_meshes/contact_meshes"
FPS = 120
PCA = 24
CONTACT_M = 0.005
MAX_TRANSLATION_M = 5.0   # GRAB's capture volume is a few metres across
TEST_OBJECTS = ("mug", "wineglass", "camera", "binoculars", "fryingpan", "toothpaste")
VAL_OBJECTS = ("apple", "toothbrush", "elephant", "hand")
NAME = re.compile(r"^([a-z0-9]+)_([a-z0-9]+)(?:_.*)?$")


def split_of(obj: str) -> str:
    return "test" if obj in TEST_OBJECTS else ("val" if obj in VAL_OBJECTS else "train")


def discover(root: Path) -> list[Path]:
    files = sorted(p for s in SUBJECTS for p in (root / s).glob("*.npz"))
    if not files:
        raise DatasetError(root, "(dataset)", "layout", "no s1 … s10/<obj>_<action>_*.npz files found")
    return files


def read(spec, params, env) -> tuple[list[ImportedObject], list[ImportedGrasp]]:
    from scipy.spatial import cKDTree

    root = spec.path
    files = discover(root)
    objects: dict[str, tuple[ImportedObject, object]] = {}
    hands = MANOGrasps(env)
    progress = env.log.progress(len(files), "sequences")
    for path in files:
        seq = _read_sequence(path, root)
        if seq["obj"] not in objects:
            obj = _object(root, seq, spec)
            objects[seq["obj"]] = (obj, cKDTree(_surface(obj, env.rng(f"grab-surface-{obj.object_id}"))))
        obj, tree = objects[seq["obj"]]
        betas, fit_rms = np.zeros(10), None
        if seq["template"] is not None:
            from hoi.mano import fit_shape

            betas, fit_rms = fit_shape(env.mano(), seq["template"])
        seq["betas"] = betas
        for frame in _grasp_frames(seq, tree, params, env):
            R, t = seq["obj_rot"][frame], seq["obj_transl"][frame]
            hands.add(f"grab-{seq['subject']}-{path.stem}-f{frame:05d}", obj, seq["go"][frame], seq["pca"][frame],
                      betas, seq["transl"][frame], path, f"{seq['subject']}/{path.stem} frame {frame}",
                      rot=R, trans=-R @ t,
                      source={"file": relative(path, root), "frame": int(frame), "time_s": frame / FPS,
                              "subject": seq["subject"], "action": seq["action"], "template": seq["template_key"],
                              "template_fit_rms_m": fit_rms})
        progress.advance()
    return [o for o, _ in objects.values()], hands.grasps()


def _item(data: dict, key: str, path: Path, record: str) -> dict:
    value = need(data, key, path, record)
    if isinstance(value, np.ndarray) and value.dtype == object and value.shape == ():
        value = value.item()
    if not isinstance(value, dict):
        raise DatasetError(path, record, key, f"expected a dict (a 0-d object array), got {type(value).__name__}")
    return value


def _read_sequence(path: Path, root: Path) -> dict:
    subject = path.parent.name
    record = f"{subject}/{path.stem}"
    match = NAME.match(path.stem)
    if not match:
        raise DatasetError(path, record, "(file name)", "is not <obj>_<action>_<n>.npz")
    data = load_npz(path, record)
    obj_name = str(np.asarray(data["obj_name"]).item()) if "obj_name" in data else match.group(1)
    if obj_name != match.group(1):
        raise DatasetError(path, record, "obj_name",
                           f"{obj_name!r} disagrees with the file name's object {match.group(1)!r}")
    rhand, obj = _item(data, "rhand", path, record), _item(data, "object", path, record)
    hp = need(rhand, "params", path, f"{record} rhand")
    op = need(obj, "params", path, f"{record} object")
    go = array(need(hp, "global_orient", path, record), (-1, 3), path, record, "rhand.params.global_orient")
    T = len(go)
    if T == 0:
        raise DatasetError(path, record, "rhand.params.global_orient", "has no frames")
    fields = {}
    for name, source, width in (("pca", hp, PCA), ("transl", hp, 3), ("obj_go", op, 3), ("obj_transl", op, 3)):
        key = {"pca": "hand_pose", "obj_go": "global_orient", "obj_transl": "transl"}.get(name, name)
        label = f"{'rhand' if source is hp else 'object'}.params.{key}"
        fields[name] = array(need(source, key, path, record), (T, width), path, record, label)
    for name in ("transl", "obj_transl"):
        if np.abs(fields[name]).max() > MAX_TRANSLATION_M:
            label = "rhand.params.transl" if name == "transl" else "object.params.transl"
            raise DatasetError(path, record, label, f"reaches {np.abs(fields[name]).max():.1f} m; expected metres")
    if "framerate" in data and abs(float(np.asarray(data["framerate"]).item()) - FPS) > 1e-6:
        raise DatasetError(path, record, "framerate", f"is {np.asarray(data['framerate']).item()}, expected {FPS} fps")
    template, key = _template(root, rhand, path, record)
    return {"subject": subject, "obj": obj_name, "action": match.group(2), "go": go, "pca": fields["pca"],
            "transl": fields["transl"], "obj_rot": rodrigues(fields["obj_go"]), "obj_transl": fields["obj_transl"],
            "template": template, "template_key": key, "path": path, "record": record}


def _template(root: Path, rhand: dict, path: Path, record: str):
    """The subject's hand template, when the dataset ships it (a relative path in rhand.vtemp)."""
    vtemp = rhand.get("vtemp")
    if not isinstance(vtemp, str) or not vtemp:
        return None, ""
    file = root / vtemp
    if not file.is_file():
        return None, ""
    v, _ = load_mesh(file, record, "rhand.vtemp")
    if v.shape != (778, 3):
        raise DatasetError(file, record, "rhand.vtemp", f"has {len(v)} vertices, expected 778 (a MANO template)")
    return v, vtemp


def _object(root: Path, seq: dict, spec) -> ImportedObject:
    mesh = root / MESH_DIR / f"{seq['obj']}.ply"
    if not mesh.is_file():
        raise DatasetError(seq["path"], seq["record"], "obj_name",
                           f"unknown object {seq['obj']!r}: no mesh {relative(mesh, root)}")
    v, f = load_mesh(mesh, seq["obj"])
    return ImportedObject(f"grab-{seq['obj']}", seq["obj"], split_of(seq["obj"]), spec.role, v, f, None,
                          {"format": "grab", "obj_name": seq["obj"], "mesh_file": relative(mesh, root)})


def _surface(obj: ImportedObject, rng, n: int = 4096) -> np.ndarray:
    from hoi.hands import SurfaceSampler

    return np.concatenate([SurfaceSampler(obj.faces, obj.vertices, n, rng)(obj.vertices), obj.vertices])


def _grasp_frames(seq: dict, tree, params, env) -> list[int]:
    """The frames with the most hand–object contact (see the module docstring)."""
    import torch

    layer = env.mano()
    frames = np.arange(0, len(seq["go"]), params.grab_frame_stride)
    betas = np.tile(seq["betas"], (len(frames), 1))
    with torch.no_grad():
        out = layer(seq["go"][frames], seq["pca"][frames], betas, seq["transl"][frames])
    world = out.vertices.double().numpy()                                          # (n, 778, 3)
    R, t = seq["obj_rot"][frames], seq["obj_transl"][frames]
    local = np.einsum("nij,nvj->nvi", R, world - t[:, None])                       # v = R (x − t)
    distance, _ = tree.query(local.reshape(-1, 3), distance_upper_bound=CONTACT_M)
    contact = (distance.reshape(len(frames), -1) < CONTACT_M).sum(1)
    chosen = []
    for i in np.argsort(-contact, kind="stable"):
        if contact[i] < params.grab_min_contact_vertices or len(chosen) == params.grab_frames_per_sequence:
            break
        if all(abs(frames[i] - c) >= params.grab_min_gap_frames for c in chosen):
            chosen.append(int(frames[i]))
    return sorted(chosen)
