"""render_views: every ingest object from several viewpoints, with part masks and size information."""
from __future__ import annotations

import json

import numpy as np

from pipeline.shards import seed_sequence
from schemas import images as layout
from schemas import ingest
from schemas.outputs import arrow_schema


def run(ctx):
    import pyarrow.parquet as pq

    objects = pq.read_table(ctx.upstream["ingest"].path / ingest.OBJECTS_TABLE).to_pylist()
    p = ctx.params
    ctx.log(f"{len(objects)} objects x {p.views_per_object} views at {p.size}x{p.size}")
    results = ctx.map(render_objects, objects, shard_size=p.objects_per_shard, name="objects", unit="objects")
    views = [v for r in results for v in r["views"]]
    parts = [q for r in results for q in r["parts"]]
    images = np.concatenate([r["images"] for r in results])
    masks = np.concatenate([r["masks"] for r in results])
    write(ctx, views, parts, images, masks)
    ctx.metrics.update(metrics(views, parts, masks))
    ctx.log(f"{len(views)} images of {len(objects)} objects, {len(parts)} parts")


def render_objects(shard) -> dict:
    """Shard function: render the shard's objects; seeds per object, so shard size does not matter."""
    out = {"views": [], "parts": [], "images": [], "masks": []}
    for obj in shard.items:
        rng = np.random.default_rng(seed_sequence(shard.seed, shard.stage, "object", obj["object_id"]))
        views, parts, images, masks = render_object(shard.upstream["ingest"], obj, shard.params, rng)
        out["views"] += views
        out["parts"] += parts
        out["images"].append(images)
        out["masks"].append(masks)
    out["images"] = np.concatenate(out["images"])
    out["masks"] = np.concatenate(out["masks"])
    return out


def render_object(ingest_path, obj: dict, p, rng: np.random.Generator):
    import trimesh

    from stages.render_views import hand_actions
    from stages.render_views.scene import PartsScene, part_colours

    mesh = trimesh.load(ingest_path / obj["mesh"], process=False, force="mesh")
    row = obj["row"]
    points = np.load(ingest_path / ingest.OBJECT_POINTS, mmap_mode="r")[row].astype(np.float64)
    normals = np.load(ingest_path / ingest.OBJECT_NORMALS, mmap_mode="r")[row].astype(np.float64)
    point_part = np.load(ingest_path / ingest.OBJECT_PART_INDEX, mmap_mode="r")[row].astype(np.int64)
    names = json.loads(obj["part_names_json"])
    affordances = json.loads(obj["part_affordances_json"])
    if point_part.max() >= len(names):
        raise ValueError(f"ingest {ingest.OBJECT_PART_INDEX}: object {obj['object_id']!r} (row {row}) has part index "
                         f"{point_part.max()} but {len(names)} part names")
    face_part = face_parts(mesh, obj, points, point_part)
    thickness = hand_actions.local_thickness(mesh, points, normals)
    parts = []
    for i, name in enumerate(names):
        sel = point_part == i
        features = hand_actions.part_features(points[sel], normals[sel], thickness[sel])
        parts.append({"object_id": obj["object_id"], "part": i, "name": name,
                      **hand_actions.degrees(features, tuple(affordances[i])), **features})

    scene = PartsScene(mesh, face_part, part_colours(len(names), rng, p.part_colour_change))
    scale = (layout.SIZE_REFERENCE_PX / layout.SIZE_REFERENCE_M) / scene.pixels_per_metre(p.size, p.fov_deg, p.fill)
    views, images, masks = [], [], []
    offset = rng.uniform(0, 360)
    droppable = droppable_parts(point_part, len(names))
    for v in range(p.views_per_object):
        yaw = (offset + 360.0 * v / p.views_per_object + rng.uniform(-20, 20)) % 360
        pitch = rng.uniform(*p.pitch_range_deg)
        rgb, mask = scene.render(yaw, pitch, p.size, p.fov_deg, p.fill, dropped_parts(droppable, p, rng))
        views.append({"image_id": layout.image_id(obj["object_id"], v), "object_id": obj["object_id"],
                      "category": obj["category"], "view": v, "yaw_deg": yaw, "pitch_deg": pitch,
                      **size_information(mask, scale), "extent_m": float(np.max(mesh.extents))})
        images.append(rgb)
        masks.append(mask)
    scene.close()
    return views, parts, np.stack(images), np.stack(masks)


def droppable_parts(point_part: np.ndarray, n_parts: int) -> list[int]:
    """The parts a view may leave out: all but the largest (by surface points)."""
    largest = int(np.bincount(point_part, minlength=n_parts).argmax())
    return [q for q in range(n_parts) if q != largest]


def dropped_parts(droppable: list[int], p, rng) -> tuple[int, ...]:
    """The parts a view leaves out: each droppable part independently, with chance p.part_dropout.
    No random draw when part_dropout is 0, so the default world's views stay as they were."""
    if not p.part_dropout or not droppable:
        return ()
    return tuple(q for q in droppable if rng.uniform() < p.part_dropout)


def face_parts(mesh, obj: dict, points: np.ndarray, point_part: np.ndarray) -> np.ndarray:
    """(F,) part index per face: exact when the object is one of the synthetic world's generators
    (rebuilt from its stored parameters, same mesh), else the part of the labelled surface point
    nearest each face's centroid."""
    from scipy.spatial import cKDTree

    from hoi.objects import CATEGORIES, generate

    params = json.loads(obj["params_json"] or "{}")
    if obj["category"] in CATEGORIES and params:
        instance = generate(obj["category"], np.random.default_rng(0), overrides=params)
        same_mesh = (instance.mesh.faces.shape == mesh.faces.shape
                     and np.allclose(instance.mesh.vertices, mesh.vertices, atol=1e-5))
        if same_mesh:
            return np.asarray(instance.face_part, dtype=np.int64)
    return point_part[cKDTree(points).query(mesh.triangles_center)[1]]


def size_information(mask: np.ndarray, scale: float) -> dict:
    """§4's size information on the fixed human-scale reference: pixel count, longer and shorter side."""
    import cv2

    fg = mask >= 0
    count = int(fg.sum())
    if count == 0:
        raise ValueError("render_views: an object rendered to no pixels (camera misplaced)")
    (_, _), (w, h), _ = cv2.minAreaRect(cv2.findNonZero(fg.astype(np.uint8)))
    return {"pixel_count": count, "size_pixels": count * scale ** 2,
            "size_long_px": max(w, h) * scale, "size_short_px": min(w, h) * scale}


def write(ctx, views, parts, images, masks) -> None:
    from PIL import Image

    from hoi.render import contact_sheet

    _write_table(ctx.out / layout.VIEWS_TABLE, views, layout.VIEW_COLUMNS)
    _write_table(ctx.out / layout.PARTS_TABLE, parts, layout.PART_COLUMNS)
    np.save(ctx.out / layout.IMAGES, images)
    np.save(ctx.out / layout.PART_MASKS, masks)
    rng = ctx.rng("previews")
    pick = np.sort(rng.choice(len(views), min(ctx.params.preview_images, len(views)), replace=False))
    tiles, labels = [], []
    for i in pick:
        tiles += [images[i], colour_parts(masks[i])]
        labels += [views[i]["image_id"], "parts"]
    (ctx.out / layout.RENDER_PREVIEW).parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(contact_sheet(tiles, labels, columns=8)).save(ctx.out / layout.RENDER_PREVIEW)


def colour_parts(mask: np.ndarray) -> np.ndarray:
    palette = np.array([[228, 26, 28], [55, 126, 184], [77, 175, 74], [152, 78, 163], [255, 127, 0],
                        [166, 86, 40], [247, 129, 191], [153, 153, 153]], dtype=np.uint8)
    out = np.full(mask.shape + (3,), 255, dtype=np.uint8)
    out[mask >= 0] = palette[mask[mask >= 0] % len(palette)]
    return out


def metrics(views, parts, masks) -> dict:
    m = {"images": len(views), "objects": len({v["object_id"] for v in views}), "parts": len(parts),
         "object_pixels_mean": float(np.mean([v["pixel_count"] for v in views])),
         "image_side_px": int(masks.shape[1])}
    by_object: dict[str, list[dict]] = {}
    for q in parts:
        by_object.setdefault(q["object_id"], []).append(q)
    for a in layout.HAND_ACTIONS:
        m[f"parts_affording_{a}"] = sum(q[a] >= layout.AFFORDS_THRESHOLD for q in parts)
        ids = [[q["part"] for q in by_object[v["object_id"]] if q[a] >= layout.AFFORDS_THRESHOLD] for v in views]
        m[f"images_with_{a}_pixels"] = int(sum(np.isin(masks[i], ids[i]).any() for i in range(len(views))))
    return m


def _write_table(path, rows, columns) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.Table.from_pylist(rows, schema=arrow_schema(columns)), path)
