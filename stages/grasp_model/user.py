"""`graspline grasp`: the trained generator on a user's own mesh and instruction.

The mesh is read with trimesh (OBJ, STL, PLY, GLB), stood upright (`--up`, hoi.objects.upright),
scaled (`--scale`), centred on its bounding box as ingest centres objects, sampled as ingest samples
them; point_affordance's network predicts the instruction's map; the generator samples `n` grasps; each
is judged with ingest's judge, the predicted affordance region (map ≥ 0.5) standing in for the part a
user's mesh does not name. Every check of the input runs before anything is written, and the output
folder appears whole or not at all.
"""
from __future__ import annotations

import json
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.progress import Logger
from schemas import grasp_model as grasp_layout
from schemas import point_affordance as affordance_layout
from schemas import pseudo_label as label_layout
from schemas.errors import MissingArtifact, UsageError
from stages.grasp_model.data import even_subset

MAX_EXTENT_M = 2.0       # a larger object is taken to be in other units (millimetres: a 30 cm mug reads 300)


@dataclass(frozen=True)
class UserObject:
    mesh: object             # trimesh.Trimesh, upright, metres, bounding-box centre at the origin
    points: np.ndarray       # (P, 3) surface sample
    normals: np.ndarray      # (P, 3)
    how: str                 # what was done to it, in words


def read_mesh(path: Path, up: str, scale: float, n_points: int, seed: int = 0) -> UserObject:
    """The user's mesh in the models' pose and units, or a UsageError naming the file and the reason."""
    import trimesh

    from hoi.objects.upright import upright

    if not path.is_file():
        raise UsageError(f"{path}: no such file")
    try:
        mesh = trimesh.load(path, force="mesh", process=False)
    except Exception as e:   # trimesh raises many kinds for a file it cannot parse
        raise UsageError(f"{path}: cannot read it as a mesh ({type(e).__name__}: {e})") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0 or len(mesh.vertices) < 3:
        raise UsageError(f"{path}: the mesh is empty (no triangles)")
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    if not np.isfinite(vertices).all():
        bad = int((~np.isfinite(vertices)).any(1).sum())
        raise UsageError(f"{path}: {bad} vertices are NaN or infinite")
    if not scale > 0:
        raise UsageError(f"--scale must be positive, got {scale}")
    vertices = vertices * scale
    extent = float(np.ptp(vertices, axis=0).max())
    if extent > MAX_EXTENT_M:
        raise UsageError(f"{path}: the mesh is {extent:.1f} units across; read as metres that is larger than "
                         f"{MAX_EXTENT_M} m — if it is in millimetres, pass --scale 0.001 (centimetres: --scale 0.01)")
    if extent <= 0:
        raise UsageError(f"{path}: the mesh has no extent")
    try:
        pose = upright(vertices, np.asarray(mesh.faces), up)
    except ValueError as e:
        raise UsageError(f"--up: {e}") from None
    vertices = vertices @ pose.rotation.T
    vertices -= (vertices.min(0) + vertices.max(0)) / 2
    mesh = trimesh.Trimesh(vertices, np.asarray(mesh.faces), process=True)
    how = [f"up: {up} ({pose.how}, p = {pose.probability:.2f})", f"scale {scale:g}", f"{extent * 100:.1f} cm across"]
    if not mesh.is_watertight:
        trimesh.repair.fill_holes(mesh)
        how.append("watertight after filling holes" if mesh.is_watertight else
                   "not watertight: inside/outside decided by a 3-ray parity vote (open3d), depths near holes unsure")
    points, face = trimesh.sample.sample_surface(mesh, n_points, seed=seed)
    return UserObject(mesh, points.astype(np.float32), mesh.face_normals[face].astype(np.float32), "; ".join(how))


def load_models(store, profile: str):
    """The profile's current ingest, point_affordance, grasp_model, pseudo_label and instructions artifacts."""
    out = {}
    for stage in ("ingest", "point_affordance", "grasp_model", "pseudo_label", "instructions"):
        try:
            out[stage] = store.current_artifact(stage, profile)
        except MissingArtifact:
            raise UsageError(f"no {stage} artifact for profile {profile!r} in {store.root}: build it with "
                             f"`make grasp-model PROFILE={profile}`") from None
    return out


def grasp(store, profile: str, mesh_path: Path, instruction: str, n: int, out: Path, up: str = "z",
          scale: float = 1.0, action: str | None = None, refine_steps: int = 0, log=print) -> list[str]:
    """Generate and judge `n` grasps (each refined for `refine_steps` first, when > 0); write them under
    `out`; return one verdict line per grasp."""
    import torch

    from hoi.models.grasp_generator import frame_origin
    from schemas.taxonomy import affordance_id
    from stages.grasp_model.evaluate import Frame, Sampling, energy_guides

    instruction = (instruction or "").strip()
    if not instruction:
        raise UsageError("--instruction is empty: say what the hand should do, e.g. \"Hold the mug by its handle.\"")
    if n < 1:
        raise UsageError(f"--n must be ≥ 1, got {n}")
    if refine_steps < 0:
        raise UsageError(f"--refine must be ≥ 0, got {refine_steps}")
    wanted = None
    if action is not None:
        try:
            wanted = affordance_id(action)
        except ValueError as e:
            raise UsageError(f"--action: {e}") from None
    artifacts = load_models(store, profile)
    config = json.loads((artifacts["grasp_model"].path / grasp_layout.CONFIG).read_text())
    user = read_mesh(Path(mesh_path), up, scale, config["ingest_points"])
    log(f"{mesh_path}: {user.how}")
    sentence, tokens, token_mask = embed(artifacts["instructions"].path, instruction)
    affordance = predict_map(artifacts, user, (sentence, tokens, token_mask))
    model, layer = load_generator(artifacts["grasp_model"].path, config)
    subset = even_subset(len(user.points), config["object_points"])
    points, normals, maps, tokens, token_mask, sentence = (torch.from_numpy(a).expand(n, *a.shape) for a in (
        user.points[subset], user.normals[subset], affordance[subset].astype(np.float32), tokens, token_mask,
        sentence))
    origin = frame_origin(points, maps, config["centre"])
    with torch.no_grad():
        condition = model.condition(points - origin[:, None], normals, maps, tokens, token_mask, sentence)
    judge = user_judge(config, user, affordance)
    # contact guidance pulls the fingers the action needs onto the region: only when the action is named
    sampling = Sampling(config["guidance"], config["penetration_guidance"],
                        config["contact_guidance"] if wanted is not None else 0.0)
    guides = energy_guides(model, layer, Frame(condition, origin, points - origin[:, None], maps), sampling,
                           judge.finger_pads(), None if wanted is None else np.full(n, wanted))
    with torch.no_grad():
        params = layer.translate(model.sample(condition, config["ddim_steps"], sampling.guidance,
                                              torch.Generator().manual_seed(0), guides=guides), origin)
        hand = layer(params)
    if refine_steps:
        params = refine_user_grasps(artifacts, judge, user, affordance, hand, layer, wanted, refine_steps)
        hand = layer(params)
        log(f"refined each grasp for {refine_steps} steps of ingest's grasp energy towards the predicted region")
    verdicts = judge_user_grasps(artifacts, judge, user, hand, wanted)
    write_output(out, user, affordance, params.numpy(), hand.points.numpy(), verdicts, instruction, mesh_path)
    return [v["line"] for v in verdicts]


def predict_map(artifacts, user: UserObject, text: tuple) -> np.ndarray:
    """(P,) the affordance network's map of the instruction (text: its embedding) on the user's points."""
    from hoi.models.point_affordance import affordance_map, load_network, load_text_bank

    folder = artifacts["point_affordance"].path
    config = json.loads((folder / affordance_layout.CONFIG).read_text())
    net = load_network(folder / affordance_layout.WEIGHTS, config)
    return affordance_map(net, config, load_text_bank(folder / affordance_layout.TEXT_BANK), user.points,
                          user.normals, *text)


def embed(instructions_path: Path, instruction: str):
    """(sentence (384,), tokens (T, 384), mask (T,)) with the instructions stage's own encoder settings."""
    from hoi.text import encode

    params = json.loads((instructions_path / "manifest.json").read_text())["params"]
    sentence, tokens, mask = encode([instruction], params["encoder"], params["max_tokens"], 1, Logger("grasp"))
    return sentence[0], tokens[0].astype(np.float32), mask[0]


def load_generator(folder: Path, config: dict):
    from safetensors.torch import load_file

    from hoi.hand_layers import hand_layer
    from hoi.models.grasp_generator import GeneratorConfig, GraspGenerator

    model = GraspGenerator(GeneratorConfig(**config["generator"]))
    model.load_state_dict(load_file(str(folder / grasp_layout.WEIGHTS)))
    return model.eval(), hand_layer(config["hand_model"], config["hand_points"])


def user_judge(config: dict, user: UserObject, affordance: np.ndarray):
    """Ingest's judge on the user's mesh, the predicted affordance region (part 1) standing in for the
    part it does not name."""
    from hoi.grasp.judge import Limits
    from hoi.objects.physics import convex_parts
    from hoi.shadowhand import ShadowHand
    from stages.grasp_model.judging import ObjectJudge, affordance_region

    judge_hand = ShadowHand.load(n_surface_points=config["ingest_hand_points"])
    region = affordance_region(affordance).astype(np.int64)
    return ObjectJudge(judge_hand, user.mesh, user.points, user.normals, region, convex_parts(user.mesh),
                       Limits(*config["limits"]))


def refine_user_grasps(artifacts, judge, user: UserObject, affordance: np.ndarray, hand, layer,
                       wanted: int | None, steps: int):
    """Hand parameters (n, D) after `steps` of ingest's grasp energy (its weights) from each grasp, the
    finger groups of the grasp's class (--action's, else the classifier's) pulled onto the predicted
    affordance region: the stage's `refine_steps`, on the user's mesh."""
    from hoi.grasp.energy import EnergyWeights
    from stages.grasp_model.judging import affordance_region

    ingest = artifacts["ingest"].manifest["params"]
    weights = EnergyWeights(ingest["contact_weight"], ingest["penetration_weight"], ingest["prior_weight"])
    classes = np.full(len(hand.q), wanted) if wanted is not None else classify_user_grasps(artifacts, judge, user, hand)
    region = user.points[affordance_region(affordance)]
    refined = judge.refine(hand.trans, hand.rot, hand.q, classes, [region] * len(classes), steps, weights,
                           np.random.default_rng(0))
    return layer.params_from_hand(refined["trans"], refined["rot"], refined["q"])


def classify_user_grasps(artifacts, judge, user: UserObject, hand) -> np.ndarray:
    """(n,) the pseudo_label classifier's class of each grasp on the user's object."""
    from hoi.models.grasp_classifier import GraspClassifier
    from stages.grasp_model.evaluate import classify

    labels = artifacts["pseudo_label"].path
    classifier = GraspClassifier(labels / label_layout.CLASSIFIER,
                                 json.loads((labels / label_layout.CLASSIFIER_CONFIG).read_text()))
    return classify(classifier, judge.scene.hand, user.points, hand)


def judge_user_grasps(artifacts, judge, user: UserObject, hand, wanted: int | None) -> list[dict]:
    from schemas.taxonomy import AFFORDANCES

    predicted = classify_user_grasps(artifacts, judge, user, hand)
    classes = np.full(len(predicted), wanted) if wanted is not None else predicted
    results = judge.judge(hand.trans, hand.rot, hand.q, classes, [np.array([1])] * len(classes))
    out = []
    for k, (c, r) in enumerate(zip(classes, results)):
        source = "--action" if wanted is not None else "the classifier's class"
        test = "passed" if r.accepted else f"failed: {r.reason}"
        line = (f"grasp {k}: {AFFORDANCES[c]} ({source}); its test {test}; penetration "
                f"{r.penetration_volume_cm3:.2f} cm³; contact {'yes' if r.contact else 'no'}; "
                f"{100 * r.part_share:.0f}% of contacts on the predicted affordance region")
        out.append({"grasp": k, "class": AFFORDANCES[c], "class_source": source,
                    "classifier_class": AFFORDANCES[predicted[k]], "accepted": r.accepted, "reason": r.reason,
                    "penetration_volume_cm3": r.penetration_volume_cm3, "max_depth_mm": r.max_depth_mm,
                    "contact": r.contact, "region_share": r.part_share, "line": line})
    return out


def write_output(out: Path, user: UserObject, affordance, params, hand_points, verdicts, instruction: str,
                 mesh_path) -> None:
    """Everything into a temporary folder beside `out`, then renamed into place."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from stages.grasp_model.previews import contact_sheet

    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}-", dir=out.parent))
    try:
        pq.write_table(pa.Table.from_pylist(verdicts), tmp / "grasps.parquet")
        np.save(tmp / "params.npy", params.astype(np.float32))
        np.save(tmp / "points.npy", user.points)
        np.save(tmp / "affordance.npy", affordance.astype(np.float32))
        (tmp / "verdicts.txt").write_text("\n".join(v["line"] for v in verdicts) + "\n")
        (tmp / "request.json").write_text(json.dumps({"mesh": str(mesh_path), "instruction": instruction,
                                                      "preparation": user.how}, indent=1) + "\n")
        panels = [[(f"grasp {v['grasp']}: {v['class']} ({'pass' if v['accepted'] else 'fail'})", points)]
                  for v, points in zip(verdicts[:6], hand_points)]
        contact_sheet(tmp / "grasps.png", user.points, panels, instruction)
        if out.exists():
            shutil.rmtree(out)
        os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise

