"""Image branch kernels, one thread: render a 224 px view, a training step and guided-backprop saliency
of the default network at 64 px, and §6.1's post-processing of a 224 px image (box blur, 4 GrabCuts at
the default grabcut_size, and at the full 224 px for comparison)."""
from __future__ import annotations

import time

import numpy as np


def _timed(fn, repeat: int) -> float:
    fn()  # warm-up
    t0 = time.perf_counter()
    for _ in range(repeat):
        fn()
    return (time.perf_counter() - t0) / repeat


def run() -> dict:
    import torch

    from hoi.objects import generate
    from stages.action_affordance.model import AffordanceNet
    from stages.action_affordance.params import ActionAffordanceParams
    from stages.action_affordance.train import guided_saliency, loss_fn
    from stages.action_segmentation import segment
    from stages.action_segmentation.params import ActionSegmentationParams
    from stages.render_views.scene import PartsScene, part_colours

    torch.set_num_threads(1)
    out = {}
    inst = generate("mug", np.random.default_rng(0))
    colours = part_colours(len(inst.parts), np.random.default_rng(0), 0.5)
    scene = PartsScene(inst.mesh, np.asarray(inst.face_part), colours)
    rgb, _ = scene.render(30.0, -25.0, 224, 40.0, 0.95)
    out["render_224px_ms"] = 1000 * _timed(lambda: scene.render(30.0, -25.0, 224, 40.0, 0.95), 10)
    scene.close()

    p = ActionAffordanceParams()
    net = AffordanceNet(tuple(p.widths), p.hidden, p.dropout, p.pathways, p.size_head)
    opt = torch.optim.Adam([q for q in net.parameters() if q.requires_grad], lr=p.lr)
    x = torch.rand(p.batch_size, 3, p.train_size, p.train_size)
    y, s = torch.rand(p.batch_size, 4) * 100, torch.randn(p.batch_size, 3)

    def step():
        net.train()
        loss = loss_fn(net, x, y, s)
        opt.zero_grad()
        loss.backward()
        opt.step()

    out["train_images_per_s_64px"] = p.batch_size / _timed(step, 5)
    out["saliency_images_per_s_64px"] = p.batch_size / _timed(lambda: guided_saliency(net, x, p.batch_size), 3)
    import cv2

    # smooth maps like a trained model's (white noise makes GrabCut's regions needlessly ragged)
    coarse = np.random.default_rng(0).random((4, 4, 4)).astype(np.float32)
    sal = np.stack([cv2.resize(c, (p.train_size, p.train_size)) for c in coarse])
    out["segment_image_4_actions_ms"] = 1000 * _timed(lambda: segment.segment(rgb, sal, ActionSegmentationParams()), 3)
    full = ActionSegmentationParams(grabcut_size=224)
    out["segment_image_4_actions_ms_grabcut_224px"] = 1000 * _timed(lambda: segment.segment(rgb, sal, full), 3)
    return out
