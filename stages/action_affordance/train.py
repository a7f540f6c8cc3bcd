"""One cross-validation fold (a shard): train on 3/5, stop early on 1/5, predict and take saliency on 1/5."""
from __future__ import annotations

import copy
import time

import numpy as np

from pipeline.progress import Logger
from schemas import images as layout


def load_inputs(upstream: dict, size: int, index: np.ndarray):
    """Images (N, 3, size, size) float32 in [0, 1] and the targets of the chosen rows."""
    import cv2

    images = np.load(upstream["render_views"] / layout.IMAGES, mmap_mode="r")
    small = np.stack([cv2.resize(np.asarray(images[i]), (size, size), interpolation=cv2.INTER_AREA) for i in index])
    return small.transpose(0, 3, 1, 2).astype(np.float32) / 255.0


def augment(x, generator):
    """§5.2's augmentations on a batch (B, 3, s, s) in [0, 1]: flips, colour jitter, random grey."""
    import torch

    b = x.shape[0]

    def chance(p):
        return (torch.rand(b, generator=generator) < p).view(b, 1, 1, 1)

    def factor(spread):
        return (1 + spread * (2 * torch.rand(b, generator=generator) - 1)).view(b, 1, 1, 1)

    x = torch.where(chance(0.5), x.flip(-1), x)
    x = torch.where(chance(0.5), x.flip(-2), x)
    x = x * factor(0.2)                                          # brightness
    mean = x.mean((1, 2, 3), keepdim=True)
    x = (x - mean) * factor(0.2) + mean                          # contrast
    grey = (0.299 * x[:, :1] + 0.587 * x[:, 1:2] + 0.114 * x[:, 2:]).expand_as(x)
    x = grey + (x - grey) * factor(0.2)                          # saturation
    x = torch.where(chance(0.1), grey, x)                        # random grey
    return x.clamp(0, 1)


def normalise(x):
    return (x - 0.5) / 0.5


def loss_fn(model, x, scores, sizes):
    """§5.2: Huber loss (δ = 1) summed over the four actions and the size information."""
    from torch.nn import functional as F

    pred, size_pred = model(normalise(x))
    loss = F.huber_loss(pred, scores, reduction="none", delta=1.0).sum(1)
    if size_pred is not None:
        loss = loss + F.huber_loss(size_pred, sizes, reduction="none", delta=1.0).sum(1)
    return loss.mean()


def batches(n: int, size: int, generator=None):
    import torch

    order = torch.randperm(n, generator=generator) if generator is not None else torch.arange(n)
    return [order[i:i + size] for i in range(0, n, size)]


def train_fold(shard) -> dict:
    import torch

    from stages.action_affordance.model import AffordanceNet

    torch.manual_seed(shard.torch_seed())
    g = torch.Generator().manual_seed(shard.torch_seed())
    item, p = shard.items[0], shard.params
    log = Logger(shard.stage)
    t0 = time.perf_counter()
    split = {k: np.asarray(item[k], dtype=np.int64) for k in ("train", "val", "test")}
    rows = np.concatenate([split["train"], split["val"], split["test"]])
    x_all = torch.from_numpy(load_inputs(shard.upstream, p.train_size, np.asarray(item["image_rows"])[rows]))
    scores = torch.tensor(item["scores"], dtype=torch.float32)[rows]   # (N, 4)
    sizes = torch.tensor(item["sizes"], dtype=torch.float32)[rows]     # (N, 3) log sizes
    n_tr, n_va = len(split["train"]), len(split["val"])
    mu, sd = sizes[:n_tr].mean(0), sizes[:n_tr].std(0).clamp(min=1e-6)
    sizes = (sizes - mu) / sd
    tr, va, te = slice(0, n_tr), slice(n_tr, n_tr + n_va), slice(n_tr + n_va, None)

    model = AffordanceNet(tuple(p.widths), p.hidden, p.dropout, p.pathways, p.size_head)
    if p.trunk_weights:
        from safetensors.torch import load_file

        model.trunk.load_state_dict(load_file(p.trunk_weights))
    if model.second is not None:
        categories = np.asarray(item["category"])[rows]
        model.second.load_state_dict(pretrain_categories(x_all[:n_tr + n_va], categories[:n_tr + n_va], p, g, log,
                                                         item["fold"]))
    optimiser = torch.optim.Adam([q for q in model.parameters() if q.requires_grad], lr=p.lr,
                                 weight_decay=p.weight_decay)
    best = (float("inf"), 0, copy.deepcopy(model.state_dict()))
    progress = log.progress(p.epochs * n_tr, f"fold-{item['fold']} images")
    epoch, since_decay = 0, 0
    for epoch in range(1, p.epochs + 1):
        model.train()
        for idx in batches(n_tr, p.batch_size, g):
            loss = loss_fn(model, augment(x_all[tr][idx], g), scores[tr][idx], sizes[tr][idx])
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
            progress.advance(len(idx))
        val = evaluate_loss(model, x_all[va], scores[va], sizes[va], p.batch_size)
        if val < best[0]:
            best = (val, epoch, copy.deepcopy(model.state_dict()))
            since_decay = 0
        elif epoch - best[1] >= p.patience:
            break
        else:
            since_decay += 1
            if since_decay >= p.decay_after:
                # the paper decays its rate tenfold every 30 epochs; on our short runs, on a plateau
                for group in optimiser.param_groups:
                    group["lr"] *= 0.1
                since_decay = 0
    model.load_state_dict(best[2])
    pred, size_pred = predict(model, x_all[te], p.batch_size)
    saliency = guided_saliency(model, x_all[te], p.batch_size)
    log(f"fold {item['fold']}: best epoch {best[1]} of {epoch} (val loss {best[0]:.2f}), "
        f"{time.perf_counter() - t0:.0f} s")
    weights = {f"w.{k}": v.detach().numpy() for k, v in model.state_dict().items() if v.dtype.is_floating_point}
    return {"test": split["test"], "pred": pred.numpy(), "size_pred": size_pred.numpy(),
            "saliency": saliency.numpy().astype(np.float16), **weights,
            "fold": item["fold"], "epochs": epoch, "best_epoch": best[1], "best_val_loss": best[0],
            "seconds": time.perf_counter() - t0}


def pretrain_categories(x, categories, p, g, log, fold: int) -> dict:
    """Train a trunk to tell the object categories of the training and early-stopping images apart;
    its weights become the frozen second pathway."""
    import torch
    from torch.nn import functional as F

    from stages.action_affordance.model import CategoryNet

    names = sorted(set(categories))
    y = torch.tensor([names.index(c) for c in categories])
    net = CategoryNet(tuple(p.widths), len(names))
    optimiser = torch.optim.Adam(net.parameters(), lr=p.lr, weight_decay=p.weight_decay)
    net.train()
    for _ in range(p.category_epochs):
        correct = 0
        for idx in batches(len(x), p.batch_size, g):
            logits = net(normalise(augment(x[idx], g)))
            loss = F.cross_entropy(logits, y[idx])
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
            correct += int((logits.argmax(1) == y[idx]).sum())
    log(f"fold {fold}: category pathway trained, last-epoch accuracy {correct / max(len(x), 1):.2f}")
    return net.trunk.state_dict()


def evaluate_loss(model, x, scores, sizes, batch_size: int) -> float:
    import torch

    model.eval()
    with torch.no_grad():
        total = sum(float(loss_fn(model, x[i], scores[i], sizes[i])) * len(i) for i in batches(len(x), batch_size))
    return total / max(len(x), 1)


def predict(model, x, batch_size: int):
    import torch

    model.eval()
    with torch.no_grad():
        out = [model(normalise(x[i])) for i in batches(len(x), batch_size)]
    pred = torch.cat([o[0] for o in out]) if out else torch.zeros(0, 4)
    size = torch.cat([o[1] for o in out]) if out and out[0][1] is not None else torch.zeros(len(x), 3)
    return pred, size


def guided_saliency(model, x, batch_size: int):
    """(N, 4, s, s): |∂ score_a / ∂ pixel| by guided backprop, the max over colour channels (§6.1)."""
    import torch

    from stages.action_affordance.model import guided

    model.eval()
    guided(model, True)
    maps = []
    for i in batches(len(x), batch_size):
        xi = normalise(x[i]).requires_grad_(True)
        scores, _ = model(xi)
        grads = [torch.autograd.grad(scores[:, a].sum(), xi, retain_graph=a < 3)[0] for a in range(4)]
        maps.append(torch.stack([gr.abs().amax(1) for gr in grads], dim=1))  # (b, 4, s, s)
    guided(model, False)
    return torch.cat(maps) if maps else torch.zeros(0, 4, x.shape[-2], x.shape[-1])
