"""ingest: build the synthetic world (objects, physics-checked ShadowHand grasps) and write it."""
from __future__ import annotations

import json

import numpy as np

from schemas import ingest as layout
from schemas.outputs import arrow_schema
from schemas.taxonomy import AFFORDANCES, CATEGORIES
from stages.ingest import world


def run(ctx):
    p = ctx.params
    if p.source != "synthetic":
        return run_datasets(ctx)
    plan = world.plan_instances(p)
    ctx.log(f"synthetic world: {len(plan)} object instances of {len(CATEGORIES)} categories")
    results = ctx.map(world.build_instance, plan, shard_size=1, name="instances", unit="objects")
    objects, samples = write_objects(ctx, results), write_samples(ctx, results)
    write_previews(ctx, results, samples)
    ctx.metrics.update(world.metrics(objects, samples, results, ctx.seed))
    ctx.log(f"{len(samples)} samples on {len(objects)} objects; "
            f"{sum(s['pool'] == 'unlabelled' for s in samples)} unlabelled")


def run_datasets(ctx):
    """Import the datasets the source names (stages/ingest/sources) and write the same artifact."""
    from stages.ingest.sources import importer

    results = importer.read_all(ctx)
    objects, samples = write_objects(ctx, results), write_samples(ctx, results)
    importer.write_sources(ctx, results)
    ctx.metrics.update(importer.metrics(objects, samples))
    ctx.log(f"{len(samples)} samples on {len(objects)} objects; "
            f"{sum(s['pool'] == 'unlabelled' for s in samples)} unlabelled")


def write_objects(ctx, results) -> list[dict]:
    import pyarrow as pa
    import pyarrow.parquet as pq
    import trimesh

    (ctx.out / layout.MESH_DIR).mkdir(parents=True)
    rows = []
    for row, r in enumerate(results):
        obj = r["object"]
        mesh_path = f"{layout.MESH_DIR}/{obj['object_id']}.obj"
        trimesh.Trimesh(r["mesh_vertices"], r["mesh_faces"], process=False).export(ctx.out / mesh_path)
        rows.append({**obj, "mesh": mesh_path, "row": row})
    for name, key in ((layout.OBJECT_POINTS, "points"), (layout.OBJECT_NORMALS, "normals"),
                      (layout.OBJECT_PART_INDEX, "part_index"), (layout.OBJECT_POINT_LABEL, "point_label")):
        np.save(ctx.out / name, np.stack([r[key] for r in results]))
    pq.write_table(pa.Table.from_pylist(rows, schema=arrow_schema(layout.OBJECT_COLUMNS)),
                   ctx.out / layout.OBJECTS_TABLE)
    return rows


def write_samples(ctx, results) -> list[dict]:
    import pyarrow as pa
    import pyarrow.parquet as pq

    (ctx.out / "samples").mkdir()
    (ctx.out / "sealed").mkdir()
    rows, truth = [], []
    for shard, r in enumerate(results):
        np.save(ctx.out / layout.HAND_POINTS.format(shard=shard), r["hand_points"])
        np.save(ctx.out / layout.KEYPOINTS.format(shard=shard), r["keypoints"])
        for i, s in enumerate(r["samples"]):
            label = s["label"]
            if s["pool"] == "unlabelled":
                truth.append({"sample_id": s["sample_id"], "label": label})
                label = layout.UNLABELLED
            rows.append({**s, "label": label, "shard": shard, "row": i})
    pq.write_table(pa.Table.from_pylist(rows, schema=arrow_schema(layout.SAMPLE_COLUMNS)),
                   ctx.out / layout.SAMPLES_TABLE)
    pq.write_table(pa.Table.from_pylist(truth, schema=arrow_schema(layout.TRUTH_COLUMNS)),
                   ctx.out / layout.SEALED_TRUTH)
    for row, t in zip((r for r in rows if r["pool"] == "unlabelled"), truth):
        row["true_label"] = t["label"]   # for previews and metrics in this process only
    return rows


def write_previews(ctx, results, samples) -> None:
    """Two views of one random sample per (category, class), and a contact sheet of them all."""
    import trimesh
    from PIL import Image

    from hoi.render import Scene, contact_sheet
    from hoi.shadowhand import ShadowHand

    folder = ctx.out / layout.PREVIEWS
    folder.mkdir()
    hand = ShadowHand.load()
    rng = ctx.rng("previews")
    by_combo: dict[tuple[str, int], list[dict]] = {}
    for s in samples:
        by_combo.setdefault((s["category"], s.get("true_label", s["label"])), []).append(s)
    images, labels = [], []
    for (category, label), group in sorted(by_combo.items()):
        for s in rng.choice(group, min(ctx.params.preview_samples, len(group)), replace=False):
            r = results[s["shard"]]
            pose = json.loads(s["hand_pose_json"])
            palm = np.eye(4)
            palm[:3, :3], palm[:3, 3] = np.reshape(pose["root_rot"], (3, 3)), pose["root_trans"]
            scene = Scene(trimesh.Trimesh(r["mesh_vertices"], r["mesh_faces"], process=False), hand, palm, pose["q"])
            for yaw in (35, 215):
                image = scene.render(yaw, target=np.asarray(pose["root_trans"]) * 0.3, distance_scale=4.0)
                Image.fromarray(image).save(folder / f"{s['sample_id']}-yaw{yaw}.png")
                images.append(image)
                labels.append(f"{category} {AFFORDANCES[label]}")
            scene.close()
    if images:
        Image.fromarray(contact_sheet(images, labels, columns=8)).save(folder / "contact-sheet.png")
    ctx.log(f"previews: {len(images)} renders of {len(by_combo)} (category, class) pairs")
