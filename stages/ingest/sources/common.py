"""What every importer shares: the error that names file, record and field; checked reads of
arrays; OBJ text; rotations; and the records an importer hands to the writer."""
from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from schemas import errors
from schemas.ingest import SPLITS


class DatasetError(errors.DatasetError):
    """Bad input: `<file>: record <record>: field '<field>': <problem>`."""

    def __init__(self, file: Path | str, record: str, field_name: str, problem: str):
        super().__init__(f"{file}: record {record}: field {field_name!r}: {problem}")
        self.file, self.record, self.field = str(file), record, field_name


@dataclass
class ImportedObject:
    object_id: str
    category: str
    split: str
    pool: str
    vertices: np.ndarray                  # (V, 3) metres, object frame
    faces: np.ndarray                     # (F, 3)
    vertex_labels: np.ndarray | None      # (V,) AffordPose ids, or None where the dataset has none
    meta: dict                            # the dataset's own identifiers (format, ids, mesh file)


@dataclass
class ImportedGrasp:
    sample_id: str
    object_id: str
    label: int                            # AffordPose id, or schemas.ingest.UNLABELLED
    hand_model: str
    hand_pose: dict                       # hoi.hands pose fields, object frame, plus "source_record"
    hand_vertices: np.ndarray             # (V_h, 3) object frame
    hand_faces: np.ndarray                # (F_h, 3)
    keypoints: np.ndarray | None          # (21, 3) object frame, or None (no kinematic model)
    extra: dict = field(default_factory=dict)


def relative(path: Path, root: Path) -> str:
    try:
        return path.relative_to(root).as_posix()
    except ValueError:
        return str(path)


def array(value, shape: tuple, file, record: str, name: str, dtype=np.float64) -> np.ndarray:
    """`value` as a finite array of `shape` (-1: any length), or a DatasetError naming the field."""
    if value is None:
        raise DatasetError(file, record, name, "is missing (None)")
    try:
        a = np.asarray(value, dtype=dtype)
    except (TypeError, ValueError):
        raise DatasetError(file, record, name, f"is not numeric ({type(value).__name__})") from None
    if a.ndim > len(shape) and np.squeeze(a).ndim == len(shape):
        a = np.squeeze(a)   # (3, 1) Rodrigues vectors, (1, 48) poses
    if a.ndim != len(shape) or any(s != -1 and s != n for s, n in zip(shape, a.shape)):
        want = "(" + ", ".join("n" if s == -1 else str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"
        raise DatasetError(file, record, name, f"has shape {a.shape}, expected {want}")
    if not np.isfinite(a).all():
        raise DatasetError(file, record, name, "holds NaN or infinite values")
    return a


def need(mapping, key: str, file, record: str):
    if not isinstance(mapping, dict):
        raise DatasetError(file, record, key, f"cannot be read: the record is a {type(mapping).__name__}, not a dict")
    if key not in mapping:
        raise DatasetError(file, record, key, f"is missing (keys: {', '.join(sorted(map(str, mapping))) or 'none'})")
    return mapping[key]


def load_pickle(path: Path, record: str):
    """A dataset pickle through the restricted loader (hoi.safe_pickle): pickled code is never run."""
    from hoi import safe_pickle

    try:
        return safe_pickle.load(path)
    except safe_pickle.RefusedPickle as e:
        raise DatasetError(path, record, "(pickle)", e.reason) from None
    except OSError as e:
        raise DatasetError(path, record, "(file)", f"cannot be read ({e})") from None


def load_npz(path: Path, record: str) -> dict:
    """An .npz whose object members go through the restricted loader."""
    from hoi import safe_pickle

    try:
        return safe_pickle.load_npz(path)
    except safe_pickle.RefusedPickle as e:
        where = e.source[len(str(path)):] if e.source.startswith(str(path)) else ""
        raise DatasetError(path, record, f"(pickle){where}", e.reason) from None


def parse_obj_lines(lines, file, record: str, name: str, labelled: bool = False):
    """OBJ text as given in AffordPose's JSON (a list of lines, or one string): vertices (V, 3),
    faces (F, 3) 0-based, and with `labelled` the per-vertex label of `v x y z L` lines."""
    if isinstance(lines, str):
        lines = lines.splitlines()
    if not isinstance(lines, list):
        raise DatasetError(file, record, name, f"expected OBJ lines (a list of strings), got {type(lines).__name__}")
    fast = _parse_obj_fast(lines, labelled)
    if fast is not None:
        v, f, labels = fast
        _check_mesh(v, f, file, record, name)
        return v, f, labels
    # the slow path finds the line to blame
    verts, labels, faces = [], [], []
    for i, line in enumerate(lines):
        parts = str(line).split()
        if not parts or parts[0] not in ("v", "f"):
            continue
        try:
            if parts[0] == "v":
                values = [float(x) for x in parts[1:]]
                if len(values) < 3 or (labelled and len(values) != 4):
                    raise ValueError(f"{len(values)} numbers")
                verts.append(values[:3])
                if labelled:
                    if not float(values[3]).is_integer():
                        raise ValueError(f"label {values[3]} is not an integer")
                    labels.append(int(values[3]))
            else:
                face = [int(x.split("/")[0]) - 1 for x in parts[1:]]
                if len(face) != 3:
                    raise ValueError(f"{len(face)} corners; only triangles are read")
                faces.append(face)
        except ValueError as e:
            form = "v x y z L" if labelled and parts[0] == "v" else ("v x y z" if parts[0] == "v" else "f a b c")
            raise DatasetError(file, record, name, f"line {i + 1} {str(line).strip()!r} is not '{form}': {e}") from None
    v, f = np.asarray(verts, dtype=np.float64).reshape(-1, 3), np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    _check_mesh(v, f, file, record, name)
    return v, f, (np.asarray(labels, dtype=np.int64) if labelled else None)


def _parse_obj_fast(lines: list, labelled: bool):
    """Vectorised parse of well-formed `v` / `f` lines (AffordPose meshes have ~15k vertices per file);
    None when anything is irregular, and the line-by-line parser reports it."""
    try:
        v_text = [line[2:] for line in lines if line.startswith("v ")]
        f_text = [line[2:] for line in lines if line.startswith("f ")]
        mesh_lines = sum(1 for line in lines if line[:2] in ("v ", "f "))
        if len(v_text) + len(f_text) != mesh_lines or not v_text or not f_text:
            return None
        f_joined = " ".join(f_text)
        if "/" in f_joined:
            return None
        width = 4 if labelled else 3
        v = np.array(" ".join(v_text).split(), dtype=np.float64)
        f = np.array(f_joined.split(), dtype=np.int64)
        if v.size != width * len(v_text) or f.size != 3 * len(f_text):
            return None
        v, f = v.reshape(-1, width), f.reshape(-1, 3) - 1
    except (ValueError, TypeError, AttributeError):
        return None
    if labelled:
        if not (v[:, 3] == np.round(v[:, 3])).all():
            return None
        return v[:, :3].copy(), f, v[:, 3].astype(np.int64)
    return v, f, None


def _check_mesh(v: np.ndarray, f: np.ndarray, file, record: str, name: str) -> None:
    if not len(v) or not len(f):
        raise DatasetError(file, record, name, f"is an empty mesh ({len(v)} vertices, {len(f)} faces)")
    if not np.isfinite(v).all():
        raise DatasetError(file, record, name, "has NaN or infinite vertex coordinates")
    if f.min() < 0 or f.max() >= len(v):
        raise DatasetError(file, record, name, f"a face refers to vertex {int(f.max()) + 1} of {len(v)}")


def check_metres(vertices: np.ndarray, file, record: str, name: str, max_extent_m: float = 2.0) -> None:
    """Hand-held objects are centimetres to decimetres across: an extent of metres means millimetres."""
    extent = float(np.ptp(vertices, axis=0).max())
    if extent > max_extent_m:
        raise DatasetError(file, record, name, f"spans {extent:.1f} m; expected metres (is it in millimetres?)")
    if extent <= 0:
        raise DatasetError(file, record, name, "is degenerate (zero extent)")


def load_mesh(path: Path, record: str, name: str = "mesh"):
    """An object mesh file (.obj / .ply) as (vertices, faces), checked for emptiness and units."""
    import trimesh

    if not path.is_file():
        raise DatasetError(path, record, name, "mesh file is missing")
    try:
        mesh = trimesh.load(path, process=False, force="mesh", skip_materials=True)
    except Exception as e:   # trimesh raises many types for unreadable files
        raise DatasetError(path, record, name, f"cannot be read as a mesh ({type(e).__name__}: {e})") from None
    v = np.asarray(getattr(mesh, "vertices", np.zeros((0, 3))), np.float64)
    f = np.asarray(getattr(mesh, "faces", np.zeros((0, 3))), np.int64)
    if len(v) == 0 or len(f) == 0:
        raise DatasetError(path, record, name, f"is an empty mesh ({len(v)} vertices, {len(f)} faces)")
    if not np.isfinite(v).all():
        raise DatasetError(path, record, name, "has NaN or infinite vertex coordinates")
    check_metres(v, path, record, name)
    return v, f


def quat_wxyz_to_matrix(q, file, record: str, name: str) -> np.ndarray:
    q = array(q, (4,), file, record, name)
    norm = np.linalg.norm(q)
    if abs(norm - 1) > 1e-3:
        raise DatasetError(file, record, name, f"is not a unit quaternion (norm {norm:.4f}); expected (w, x, y, z)")
    from scipy.spatial.transform import Rotation

    return Rotation.from_quat(q[[1, 2, 3, 0]] / norm).as_matrix()


def rodrigues(v: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_rotvec(np.asarray(v, dtype=np.float64).reshape(-1, 3)).as_matrix()


def hash_bucket(text: str) -> int:
    """md5(text) mod 10, as OakInk splits its objects (and we split AffordPose's)."""
    return int(hashlib.md5(text.encode("utf-8")).hexdigest(), 16) % 10


def split_by_fractions(object_id: str, fractions) -> str:
    """train / val / test from md5(object_id) mod 10 and the params' split_fractions."""
    pattern = [s for s, f in zip(SPLITS, fractions) for _ in range(round(10 * f))]
    return pattern[hash_bucket(object_id) % len(pattern)]

