"""point_affordance speed: one training step and inference per map at the default profile's sizes,
with 1 and 2 torch threads, on random spheres of the default point count (after 3 warm-up steps)."""
from __future__ import annotations

import os
import statistics
import time

import numpy as np

REPEATS = 5


def run() -> dict:
    os.environ.pop("GRASPLINE_STAGES", None)
    import torch

    from hoi.models.point_affordance import affordance_loss
    from hoi.text import encode
    from pipeline.profiles import build_params, load_profiles
    from pipeline.progress import Logger
    from pipeline.registry import load_dag
    from stages.point_affordance import data
    from stages.point_affordance.train import augment, build

    dag = load_dag()
    p = build_params(dag.stages["point_affordance"], load_profiles(dag.profiles_file), "default", {}, "profiles.toml")
    points = 2048
    n_objects = max(1, p.batch_size // p.per_object)
    objects = spheres(n_objects, points, p.groups, p.group_size, data)
    texts = [f"Press the part number {i} of the ball." for i in range(p.batch_size)]
    emb = encode(texts, "hashing", 32, 64, Logger("bench"))
    rows = [{"object_row": i // p.per_object, "text_row": i} for i in range(p.batch_size)]
    gt = torch.from_numpy((objects.xyz[[r["object_row"] for r in rows], :, 2] > 0).astype(np.float32))
    out = {"points": points, "batch_size": p.batch_size, "steps_default_profile": p.steps}
    for threads in (1, 2):
        torch.set_num_threads(threads)
        torch.manual_seed(0)
        model = build(p)
        optimiser = torch.optim.AdamW(model.parameters(), lr=p.lr)
        gen = torch.Generator().manual_seed(0)
        step_s = []
        for i in range(3 + REPEATS):
            t0 = time.perf_counter()
            xyz, normals = augment(objects, list(range(n_objects)), p, gen)
            inputs = data.batch(objects, emb, rows, xyz=xyz, repeats=p.per_object)
            inputs["normals"] = normals
            query = torch.rand(len(rows), points, generator=gen).argsort(1)[:, :p.train_points]
            loss = affordance_loss(model(**inputs, query=query, repeats=p.per_object), torch.gather(gt, 1, query),
                                   p.focal_alpha, p.focal_gamma, p.dice_weight)[0]
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
            if i >= 3:
                step_s.append(time.perf_counter() - t0)
        model.eval()
        infer = [{"object_row": i % n_objects, "text_row": i % p.batch_size} for i in range(p.eval_batch_size)]
        infer_s = []
        with torch.no_grad():
            for i in range(2 + REPEATS):
                t0 = time.perf_counter()
                model(**data.batch(objects, emb, infer))
                if i >= 2:
                    infer_s.append(time.perf_counter() - t0)
        step = statistics.median(step_s)
        out[f"train_step_s_{threads}_threads"] = step
        out[f"train_default_steps_estimate_s_{threads}_threads"] = step * p.steps
        out[f"inference_ms_per_map_{threads}_threads"] = 1000 * statistics.median(infer_s) / len(infer)
    return out


def spheres(n: int, points: int, groups: int, group_size: int, data):
    rng = np.random.default_rng(0)
    xyz = rng.standard_normal((n, points, 3)).astype(np.float32)
    xyz /= np.linalg.norm(xyz, axis=2, keepdims=True)
    from hoi.models.point_affordance import patches

    parts = [patches(c, groups, group_size) for c in xyz]
    return data.Objects([f"ball-{i}" for i in range(n)], ["ball"] * n, ["train"] * n, xyz, xyz.copy(),
                        *(np.stack([q[j] for q in parts]) for j in range(4)), np.zeros((n, points, 10), bool))
