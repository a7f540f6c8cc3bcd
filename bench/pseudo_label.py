"""pseudo_label inference throughput: samples/s of the default-profile classifier on CPU, with 1 and 2
threads, for the network alone and with the input pipeline (canonicalise, FPS, grouping) included.

The weights are random: the cost of a forward pass does not depend on their values.
"""
from __future__ import annotations

import time

import numpy as np

OBJECT_POINTS, HAND_POINTS, BATCH, REPEATS = 2048, 1024, 64, 5


def _network_rate(params, threads: int) -> float:
    import torch

    from hoi.models.grasp_classifier import CHANNELS, PointBertClassifier
    from schemas.taxonomy import NUM_CLASSES

    torch.set_num_threads(threads)
    torch.manual_seed(0)
    model = PointBertClassifier.from_params(params, NUM_CLASSES).eval()
    groups = torch.randn(BATCH, params.groups, params.group_size, CHANNELS)
    centres = torch.randn(BATCH, params.groups, 3)
    with torch.no_grad():
        model(groups, centres)  # warm-up
        t0 = time.perf_counter()
        for _ in range(REPEATS):
            model(groups, centres)
    return BATCH * REPEATS / (time.perf_counter() - t0)


def _input_rate(params, n: int = 64) -> float:
    from hoi.models.grasp_classifier import canonicalise, sample_and_group

    rng = np.random.default_rng(0)
    clouds = [(rng.normal(size=(OBJECT_POINTS, 3)) * 0.1, rng.normal(size=(HAND_POINTS, 3)) * 0.05 + 0.1)
              for _ in range(n)]
    t0 = time.perf_counter()
    for obj, hand in clouds:
        sample_and_group(canonicalise(obj, hand, np.eye(3)), params.num_points, params.groups, params.group_size)
    return n / (time.perf_counter() - t0)


def run() -> dict:
    from stages.pseudo_label.params import PseudoLabelParams

    params = PseudoLabelParams()  # the default profile keeps the dataclass defaults
    out = {"pseudo_label_points": params.num_points, "pseudo_label_groups": params.groups,
           "pseudo_label_batch": BATCH}
    inputs = _input_rate(params)
    out["pseudo_label_input_pipeline_samples_per_s"] = inputs
    for threads in (1, 2):
        network = _network_rate(params, threads)
        out[f"pseudo_label_network_samples_per_s_{threads}_threads"] = network
        out[f"pseudo_label_end_to_end_samples_per_s_{threads}_threads"] = 1 / (1 / network + 1 / inputs)
    return out
