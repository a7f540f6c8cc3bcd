"""The test DAG's stages that use torch (declared in dagstages.py)."""
from __future__ import annotations

import os
import time

from tests.pipeline.dagstages import trace


def run_train(ctx):
    import torch
    from safetensors.torch import save_file

    torch.manual_seed(ctx.torch_seed("init"))
    model = torch.nn.Linear(8, 1)
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-2)
    ckpt = ctx.checkpointer("train", every=ctx.params.every)
    start = ckpt.restore(model, optimizer)
    for step in range(start, ctx.params.steps):
        trace(f"step {step}")
        x = torch.randn(16, 8)  # drawn from torch's global RNG, which the checkpoint restores
        loss = ((model(x) - x.sum(1, keepdim=True)) ** 2).mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        time.sleep(ctx.params.sleep_s)
        if ckpt.due(step + 1):
            ckpt.save(step + 1, model, optimizer)
    save_file({k: v.contiguous() for k, v in model.state_dict().items()}, str(ctx.out / "weights.safetensors"))
    ctx.metrics["final_loss"] = float(loss)


def run_probe(ctx):
    import random

    import numpy as np
    import torch

    seen = {"torch_threads": torch.get_num_threads(), "omp": os.environ.get("OMP_NUM_THREADS"),
            "leftover": os.environ.get("DAG_LEFTOVER"), "python_draw": random.random(),
            "numpy_draw": float(np.random.rand()), "torch_draw": float(torch.rand(1))}
    ctx.write_json("seen.json", seen)
    if ctx.params.disturb:
        torch.set_num_threads(3)
        os.environ["DAG_LEFTOVER"] = ctx.stage
        random.random(), np.random.rand(), torch.rand(1)
