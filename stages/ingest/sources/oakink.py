"""OakInk-Shape (Yang et al., CVPR 2022): MANO grasps on real and virtual objects, with intents.

    <root>/shape/oakink_shape_v2/<cat>/<obj_id>/<grasp_id>/hand_param.pkl           (real object)
    <root>/shape/oakink_shape_v2/<cat>/<obj_id>/<grasp_id>/<virtual_id>/hand_param.pkl (virtual object)
    <root>/shape/oakink_shape_v2/<cat>/<obj_id>/<grasp_id>/source.txt   <stage>/<obj>_<intent>_<subject>/<time>
    <root>/shape/metaV2/object_id.json, virtual_object_id.json          {obj_id: {"name": ...}}
    <root>/shape/OakInkObjectsV2/<name>/align/*.obj|ply, OakInkVirtualObjectsV2/<name>/align/...

hand_param.pkl is a pickle, read with the restricted loader (hoi.safe_pickle): `pose` holds 48
axis-angle values (root + 15 joints, flat hand mean) although OakInk's documentation calls them
quaternions; `shape` 10 betas; `tsl` the wrist position in the object frame (oikit builds its MANO
layer centred on joint 0). Meshes are bbox-centred, in metres: that frame is the object frame.
Intent codes: use 0001, hold 0002, liftup 0003, handover 0004. Split (OakInk's): md5(obj_id) mod 10,
< 8 train, 8 val, 9 test.
"""
from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np

from stages.ingest.sources.common import (
    DatasetError,
    ImportedGrasp,
    ImportedObject,
    array,
    hash_bucket,
    load_mesh,
    load_pickle,
    need,
    relative,
)
from stages.ingest.sources.mano_grasps import MANOGrasps

SHAPE_DIR = "shape/oakink_shape_v2"
META_DIR = "shape/metaV2"
MESH_DIRS = {False: ("shape/OakInkObjectsV2", "shape/yodaObjectsV2"),
             True: ("shape/OakInkVirtualObjectsV2", "shape/yodaVirtualObjectsV2")}
INTENTS = {"0001": "use", "0002": "hold", "0003": "liftup", "0004": "handover"}
CATEGORIES = ("apple", "banana", "binoculars", "bottle", "bowl", "cameras", "can", "cup", "cylinder_bottle", "donut",
              "eyeglasses", "flashlight", "fryingpan", "gamecontroller", "hammer", "headphones", "knife", "lightbulb",
              "lotion_pump", "mouse", "mug", "pen", "phone", "pincer", "power_drill", "scissors", "screwdriver",
              "squeezable", "stapler", "teapot", "toothbrush", "trigger_sprayer", "wineglass", "wrench")
SOURCE_PATTERN = re.compile(r"(.+)/(.{6})_(.{4})_([_0-9]+)/([\-0-9]+)")
ID_PATTERN = re.compile(r"^[A-Za-z0-9]{6}$")


def split_of(obj_id: str) -> str:
    bucket = hash_bucket(obj_id)
    return "train" if bucket < 8 else ("val" if bucket == 8 else "test")


def discover(root: Path) -> list[Path]:
    base = root / SHAPE_DIR
    files = sorted(base.glob("*/*/*/hand_param.pkl")) + sorted(base.glob("*/*/*/*/hand_param.pkl"))
    if not files:
        raise DatasetError(base, "(dataset)", "layout", "no <cat>/<obj_id>/<grasp_id>/hand_param.pkl files found")
    return sorted(files)


def read(spec, params, env) -> tuple[list[ImportedObject], list[ImportedGrasp]]:
    root = spec.path
    files = discover(root)
    records = [_read_params(path, root) for path in files]   # every pickle is checked before anything else
    meta = _Meta(root)
    objects: dict[str, ImportedObject] = {}
    hands = MANOGrasps(env)
    progress = env.log.progress(len(records), "grasps")
    for r in records:
        if r["object_id"] not in objects:
            objects[r["object_id"]] = _object(r, meta, spec)
        obj = objects[r["object_id"]]
        hands.add(r["sample_id"], obj, r["pose"][:3], r["pose"][3:], r["shape"], r["tsl"], r["path"], r["record"],
                  transl_is_wrist=True, source=r["source_record"], wrist_field="tsl")
        progress.advance()
    return list(objects.values()), hands.grasps()


def _read_params(path: Path, root: Path) -> dict:
    rel = relative(path, root / SHAPE_DIR)
    parts = Path(rel).parts
    category, raw_id, grasp_id = parts[:3]
    virtual_id = parts[3] if len(parts) == 5 else None
    record = "/".join(parts[:-1])
    if category not in CATEGORIES:
        raise DatasetError(path, record, "category",
                           f"unknown category {category!r}; expected one of {', '.join(CATEGORIES)}")
    for name, value in (("obj_id", raw_id), ("virtual obj_id", virtual_id)):
        if value is not None and not ID_PATTERN.match(value):
            raise DatasetError(path, record, name, f"{value!r} is not a 6-character OakInk object id")
    data = load_pickle(path, record)
    pose = need(data, "pose", path, record)
    if np.size(pose) in (64, 16 * 4):
        raise DatasetError(path, record, "pose", f"has {np.size(pose)} values (quaternions?); OakInk-Shape's "
                                                 f"hand_param.pkl holds 48 axis-angle values")
    pose = array(pose, (48,), path, record, "pose")
    shape = array(need(data, "shape", path, record), (10,), path, record, "shape")
    tsl = array(need(data, "tsl", path, record), (3,), path, record, "tsl")
    intent, seq = _intent(path.parent if virtual_id is None else path.parent.parent, raw_id, record)
    obj_id = virtual_id or raw_id
    return {"path": path, "record": record, "category": category, "obj_id": obj_id, "raw_obj_id": raw_id,
            "virtual": virtual_id is not None, "object_id": f"oakink-{obj_id}", "pose": pose, "shape": shape,
            "tsl": tsl,
            "sample_id": "oakink-" + "-".join(parts[:-1]),
            "source_record": {"file": relative(path, root), "intent": intent, "sequence": seq, "grasp_id": grasp_id}}


def _intent(grasp_dir: Path, raw_id: str, record: str) -> tuple[str, str]:
    path = grasp_dir / "source.txt"
    if not path.is_file():
        raise DatasetError(path, record, "source.txt", "is missing (it names the capture sequence and its intent)")
    text = path.read_text(errors="replace").strip()
    match = SOURCE_PATTERN.search(text)
    if not match:
        raise DatasetError(path, record, "source.txt", f"{text[:80]!r} is not <stage>/<obj>_<intent>_<subject>/<time>")
    _, seq_obj, code, _, _ = match.groups()
    if code not in INTENTS:
        raise DatasetError(path, record, "intent", f"unknown intent code {code!r}; expected one of "
                                                   f"{', '.join(f'{k} ({v})' for k, v in INTENTS.items())}")
    if seq_obj != raw_id:
        raise DatasetError(path, record, "source.txt",
                           f"names object {seq_obj!r}, but the grasp is filed under {raw_id!r}")
    return INTENTS[code], text


class _Meta:
    """OakInk's object tables: object id → mesh folder name, for real and virtual objects."""

    def __init__(self, root: Path):
        self.root = root
        self.tables = {virtual: self._table(root / META_DIR / name)
                       for virtual, name in ((False, "object_id.json"), (True, "virtual_object_id.json"))}

    @staticmethod
    def _table(path: Path) -> dict:
        if not path.is_file():
            return {}
        try:
            table = json.loads(path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise DatasetError(path, "(table)", "(file)", f"is not valid JSON ({e}); truncated?") from None
        if not isinstance(table, dict):
            raise DatasetError(path, "(table)", "(file)", "expected {obj_id: {\"name\": ...}}")
        return table

    def mesh(self, obj_id: str, virtual: bool, record: str) -> Path:
        table_file = self.root / META_DIR / ("virtual_object_id.json" if virtual else "object_id.json")
        entry = self.tables[virtual].get(obj_id)
        if not isinstance(entry, dict) or not isinstance(entry.get("name"), str):
            raise DatasetError(table_file, obj_id, "name", f"object {obj_id!r} (grasp {record}) is not in the table")
        for folder in MESH_DIRS[virtual]:
            found = sorted((self.root / folder / entry["name"] / "align").glob("*.obj")) + \
                    sorted((self.root / folder / entry["name"] / "align").glob("*.ply"))
            if len(found) > 1:
                found = [p for p in found if "align" in p.name] or found[:1]
            if found:
                return found[0]
        raise DatasetError(self.root / MESH_DIRS[virtual][0] / entry["name"] / "align", obj_id, "mesh",
                           "no .obj or .ply mesh found")


def _object(r: dict, meta: _Meta, spec) -> ImportedObject:
    path = meta.mesh(r["obj_id"], r["virtual"], r["record"])
    v, f = load_mesh(path, r["obj_id"])
    v = v - (v.min(0) + v.max(0)) / 2   # OakInk's hand parameters are in the bbox-centred frame
    return ImportedObject(r["object_id"], r["category"], split_of(r["obj_id"]), spec.role, v, f, None,
                          {"format": "oakink", "obj_id": r["obj_id"], "virtual": r["virtual"],
                           "raw_obj_id": r["raw_obj_id"], "mesh_file": relative(path, meta.root)})
