"""grasp_model inference speed: seconds per grasp at batch 64, end to end (condition encoding, DDIM,
guidance, DAM, decoder, forward kinematics to surface points), with 1 and 2 torch threads, at the
default profile's sizes and chosen guidance's cost (both branches: w > 0), after 2 warm-up batches; again
with penetration and contact guidance at every DDIM step (`energy_guided_*`: their gradients through
decoder and FK)."""
from __future__ import annotations

import os
import statistics
import time

BATCH = 64
REPEATS = 5


def run() -> dict:
    os.environ.pop("GRASPLINE_STAGES", None)
    import numpy as np
    import torch

    from hoi.grasp.scene import GraspScene
    from hoi.hand_layers import hand_layer
    from hoi.shadowhand import ShadowHand
    from pipeline.profiles import build_params, load_profiles
    from pipeline.registry import load_dag
    from schemas.taxonomy import WRAP_GRASP
    from stages.grasp_model.evaluate import Frame, Sampling, energy_guides
    from stages.grasp_model.train import build

    dag = load_dag()
    p = build_params(dag.stages["grasp_model"], load_profiles(dag.profiles_file), "default", {}, "profiles.toml")
    layer = hand_layer("shadowhand", p.hand_points)
    hand = ShadowHand.load(n_surface_points=1000)                    # the judge's hand, for its finger pads
    scene = GraspScene(hand, np.zeros((1, 3)), np.zeros((1, 3)), np.zeros(1, int), None)
    pads = [(hand.surface.link[idx], hand.surface.points[idx]) for idx in scene.group_points]
    out = {"batch": BATCH, "ddim_steps": p.ddim_steps, "hand_points": p.hand_points, "object_points": p.object_points,
           "dam_heads": p.dam_heads, "denoiser_attention": p.denoiser_attention,
           "paper_s_per_grasp_gpu": 0.45, "target_s_per_grasp_2_threads": 0.045}
    gen = torch.Generator().manual_seed(0)
    points = torch.randn(BATCH, p.object_points, 3, generator=gen) * 0.05
    normals = torch.nn.functional.normalize(torch.randn(BATCH, p.object_points, 3, generator=gen), dim=-1)
    affordance = torch.rand(BATCH, p.object_points, generator=gen)
    tokens, mask = torch.randn(BATCH, 16, 384, generator=gen), torch.ones(BATCH, 16, dtype=torch.bool)
    sentence = torch.nn.functional.normalize(torch.randn(BATCH, 384, generator=gen), dim=-1)
    for threads in (1, 2):
        torch.set_num_threads(threads)
        torch.manual_seed(0)
        model = build(p, layer.param_dim).eval()
        with torch.no_grad():
            frame = Frame(model.condition(points, normals, affordance, tokens, mask, sentence), None, points,
                          affordance)
        guided = energy_guides(model, layer, frame, Sampling(1.0, 0.1, 0.1), pads, np.full(BATCH, WRAP_GRASP))
        for name, guides in (("", ()), ("energy_guided_", guided)):
            seconds = []
            for i in range(2 + REPEATS):
                t0 = time.perf_counter()
                with torch.no_grad():
                    condition = model.condition(points, normals, affordance, tokens, mask, sentence)
                    layer(model.sample(condition, p.ddim_steps, guidance=1.0, generator=gen, guides=guides))
                if i >= 2:
                    seconds.append(time.perf_counter() - t0)
            out[f"{name}s_per_grasp_{threads}_threads"] = statistics.median(seconds) / BATCH
            out[f"{name}s_per_batch_{threads}_threads"] = statistics.median(seconds)
    return out
