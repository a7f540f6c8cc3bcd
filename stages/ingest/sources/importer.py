"""Run the importers a source names and turn their records into ingest's per-object results (the
dicts `stages.ingest.run.write_objects` / `write_samples` write, as the synthetic world's shards do),
plus `objects/sources.json`: per object, the dataset's own identifiers.

Everything is read and checked before anything is written, so bad input leaves no artifact.
"""
from __future__ import annotations

import importlib
import json
import time
from collections import Counter

import numpy as np

from pipeline.shards import seed_sequence
from schemas.ingest import SOURCES, UNLABELLED
from schemas.taxonomy import AFFORDANCES
from stages.ingest.sources import FORMATS, parse
from stages.ingest.sources.common import ImportedGrasp, ImportedObject

CONTACT_M = 0.005   # REFERENCE "contact ratio": any hand point within 5 mm of the object
CONTACT_SURFACE_POINTS = 8192


class Env:
    """What importers get: the log, seeded generators, and the MANO layer (loaded on first use)."""

    def __init__(self, log, seed: int):
        self.log, self.seed = log, seed
        self._mano = None
        self._samplers = {}

    def rng(self, *stream):
        return np.random.default_rng(seed_sequence(self.seed, "ingest", *stream))

    def mano(self):
        if self._mano is None:
            from hoi.mano import MANOLayer, MANOModel, model_path

            path = model_path()
            self._mano = MANOLayer(MANOModel.load(path))
            self.log(f"MANO model: {path}")
        return self._mano

    def hand_sampler(self, grasp: ImportedGrasp, n: int):
        """MANO samples share one set of surface points; a GraspIt mesh gets its own per sample."""
        from hoi.hands import SurfaceSampler

        if grasp.hand_model == "mano":
            if "mano" not in self._samplers:
                self._samplers["mano"] = SurfaceSampler(grasp.hand_faces, self.mano().v_template.double().numpy(), n,
                                                        self.rng("mano-surface"))
            return self._samplers["mano"]
        return SurfaceSampler(grasp.hand_faces, grasp.hand_vertices, n, self.rng("hand-surface", grasp.sample_id))


def read_all(ctx) -> list[dict]:
    """Every dataset of ctx.params.source, as one result dict per object."""
    env = Env(ctx.log, ctx.seed)
    if any(FORMATS[s.format].uses_mano for s in parse(ctx.params.source)):
        env.mano()   # the model file is read (and refused if it must be) before any dataset
    objects: dict[str, ImportedObject] = {}
    grasps: list[ImportedGrasp] = []
    for spec in parse(ctx.params.source):
        t0 = time.perf_counter()
        ctx.log(f"reading {spec.format} ({spec.role}) from {spec.path}")
        found, taken = importlib.import_module(FORMATS[spec.format].module).read(spec, ctx.params, env)
        for obj in found:
            if obj.object_id in objects:
                raise ValueError(f"source {spec}: object {obj.object_id} is also in an earlier source")
            objects[obj.object_id] = obj
        grasps += taken
        ctx.log(f"{spec.format}: {len(taken)} samples on {len(found)} objects in {time.perf_counter() - t0:.1f} s")
    by_object: dict[str, list[ImportedGrasp]] = {}
    for g in grasps:
        by_object.setdefault(g.object_id, []).append(g)
    progress = ctx.log.progress(len(objects), "objects")
    results = []
    for object_id in sorted(by_object):
        results.append(object_result(objects[object_id], by_object[object_id], ctx.params, env))
        progress.advance()
    return results


def object_result(obj: ImportedObject, grasps: list[ImportedGrasp], params, env) -> dict:
    from scipy.spatial import cKDTree

    from hoi.hands import SurfaceSampler

    sampler = SurfaceSampler(obj.faces, obj.vertices, params.object_points, env.rng("object-surface", obj.object_id))
    points = sampler(obj.vertices).astype(np.float32)                                      # (P, 3)
    tri = obj.vertices[obj.faces[sampler.face_index]]
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normals = (normals / np.linalg.norm(normals, axis=1, keepdims=True)).astype(np.float32)
    parts, part_index, point_label = _parts(obj, sampler)
    dense = SurfaceSampler(obj.faces, obj.vertices, CONTACT_SURFACE_POINTS, env.rng("contact-surface", obj.object_id))
    tree = cKDTree(np.concatenate([dense(obj.vertices), obj.vertices]))
    hand_points = np.stack([env.hand_sampler(g, params.hand_points)(g.hand_vertices)
                            for g in grasps]).astype(np.float32)
    for g in grasps:   # a dataset's hand meshes are the bulk of its records: let them go once sampled
        g.hand_vertices = None
    keypoints = np.stack([np.full((21, 3), np.nan) if g.keypoints is None else g.keypoints
                          for g in grasps]).astype(np.float32)
    distance, _ = tree.query(hand_points.reshape(-1, 3), distance_upper_bound=CONTACT_M)
    contact = (distance.reshape(len(grasps), -1) < CONTACT_M).any(1)
    samples = []
    for g, touching in zip(grasps, contact):
        samples.append({
            "sample_id": g.sample_id, "object_id": obj.object_id, "category": obj.category, "pool": obj.pool,
            "split": g.extra.get("split", obj.split), "hand_model": g.hand_model, "label": int(g.label),
            "target_part": AFFORDANCES[g.label] if g.label != UNLABELLED and g.label in parts else "",
            "hand_pose_json": _json(g.hand_pose), "sim_displacement_cm": float("nan"),
            "penetration_volume_cm3": float("nan"), "contact": bool(touching), "held_6dir": False})
    names = [AFFORDANCES[p] for p in parts] if obj.vertex_labels is not None else ["object"]
    return {
        # params_json holds a synthetic instance's generator parameters: a dataset object has none
        "object": {"object_id": obj.object_id, "category": obj.category, "pool": obj.pool, "split": obj.split,
                   "params_json": "{}", "part_names_json": json.dumps(names),
                   "part_affordances_json": json.dumps([[p] if p else [] for p in parts]
                                                       if obj.vertex_labels is not None else [[]])},
        "mesh_vertices": obj.vertices, "mesh_faces": obj.faces,
        "points": points, "normals": normals, "part_index": part_index, "point_label": point_label,
        "hand_points": hand_points, "keypoints": keypoints, "samples": samples, "source": obj.meta,
    }


def write_sources(ctx, results: list[dict]) -> None:
    """objects/sources.json: each object's dataset identifiers (format, the dataset's ids, mesh file)."""
    ctx.write_json(SOURCES, {r["object"]["object_id"]: r["source"] for r in results})


def _parts(obj: ImportedObject, sampler) -> tuple[list[int], np.ndarray, np.ndarray]:
    """Parts are the affordance ids present on the mesh (AffordPose); a point takes the label of its
    triangle's nearest corner. Without labels: one part, and point labels UNLABELLED."""
    n = len(sampler.face_index)
    if obj.vertex_labels is None:
        return [], np.zeros(n, np.int16), np.full(n, UNLABELLED, np.int16)
    corner = sampler.faces[np.arange(n), sampler.bary.argmax(1)]
    point_label = obj.vertex_labels[corner]
    parts = sorted(set(obj.vertex_labels.tolist()))
    part_index = np.searchsorted(parts, point_label)
    return parts, part_index.astype(np.int16), point_label.astype(np.int16)


def _json(pose: dict) -> str:
    return json.dumps({k: np.asarray(v).tolist() if isinstance(v, np.ndarray) else v for k, v in pose.items()},
                      sort_keys=True)


def metrics(objects: list[dict], samples: list[dict]) -> dict[str, float]:
    """metrics.json of a dataset import: counts by format, pool, split, hand model and (category, class)."""
    out: dict[str, float] = {"objects": len(objects), "samples": len(samples),
                             "samples_labelled": sum(s["pool"] == "labelled" for s in samples),
                             "samples_unlabelled": sum(s["pool"] == "unlabelled" for s in samples)}

    def fmt(row):
        return row["object_id"].split("-", 1)[0]

    for name, n in sorted(Counter(fmt(o) for o in objects).items()):
        out[f"objects_{name}"] = n
    for name, n in sorted(Counter(fmt(s) for s in samples).items()):
        out[f"samples_{name}"] = n
    for key in ("split", "hand_model"):
        for name, n in sorted(Counter(s[key] for s in samples).items()):
            out[f"samples_{key}_{name}"] = n
    for (category, label), n in sorted(Counter((s["category"], s.get("true_label", s["label"])) for s in samples
                                               if s.get("true_label", s["label"]) != UNLABELLED).items()):
        out[f"count_{category}_{AFFORDANCES[label]}"] = n
    if samples:
        out["contact_ratio"] = float(np.mean([s["contact"] for s in samples]))
    return out
