"""Grasp synthesis: optimisation iterates, and judging at the latest one that passes the geometry."""
import numpy as np
import pytest
import torch

from hoi import metrics
from hoi.grasp.energy import SNAPSHOT_EVERY, EnergyWeights
from hoi.grasp.judge import Limits, judge
from hoi.grasp.scene import GraspScene
from hoi.objects import generate, sample_surface
from hoi.objects.physics import convex_decomposition
from hoi.objects.sdf import ObjectSDF
from hoi.physics import GraspSimulator
from hoi.shadowhand import ShadowHand
from schemas.taxonomy import PRESS
from stages.ingest.params import IngestParams
from stages.ingest.synthesis import GraspSynthesizer

STEPS = 2 * SNAPSHOT_EVERY
LIMITS = Limits(max_penetration_cm3=2.0, max_displacement_cm=2.0)


@pytest.fixture(scope="module")
def press():
    """Six Press grasps on a dispenser's pump head, optimised, with what judging them needs."""
    rng = np.random.default_rng(0)
    torch.manual_seed(0)
    instance = generate("dispenser", rng)
    points, normals, part_index = sample_surface(instance, 1024, rng)
    sdf = ObjectSDF(instance.mesh)
    scene = GraspScene(ShadowHand.load(n_surface_points=1024), points, normals, part_index, sdf)
    defaults = IngestParams()
    synth = GraspSynthesizer(scene, STEPS, EnergyWeights(defaults.contact_weight, defaults.penetration_weight,
                                                         defaults.prior_weight))
    candidates = synth.close(synth.candidates([(PRESS, instance.part_names.index("pump-head"), 6)], rng))
    iterates = synth.optimise(candidates, rng)
    voxels = metrics.voxel_centres(instance.mesh.bounds)
    simulator = GraspSimulator(convex_decomposition(instance), instance.mesh.center_mass)
    yield synth, candidates, iterates, voxels[sdf.contains(voxels)], simulator
    simulator.close()


def test_optimise_returns_an_iterate_every_few_steps_the_last_first(press):
    _, _, iterates, _, _ = press
    assert len(iterates) == STEPS // SNAPSHOT_EVERY
    assert not torch.equal(iterates[0]["trans"], iterates[1]["trans"])  # copies, not the optimised tensor
    for grasp in iterates:
        assert grasp["trans"].shape == (6, 3) and grasp["rot"].shape == (6, 3, 3) and grasp["q"].shape == (6, 24)
        assert torch.isfinite(grasp["energy"]).all()


def test_judge_falls_back_to_an_earlier_iterate_where_the_last_fails_the_geometry(press):
    synth, candidates, iterates, voxels, simulator = press
    before, verdicts_before = judge(synth.scene, iterates, candidates.intent(), voxels, simulator, LIMITS)
    assert any(v.accepted for v in verdicts_before)
    away = {**iterates[0], "trans": iterates[0]["trans"] + torch.tensor([1.0, 0.0, 0.0])}  # touches nothing
    judged, verdicts = judge(synth.scene, [away, *iterates], candidates.intent(), voxels, simulator, LIMITS)
    for b, (was, now) in enumerate(zip(verdicts_before, verdicts)):
        if was.accepted:
            assert now.accepted and now.penetration_volume_cm3 == was.penetration_volume_cm3
            assert torch.equal(judged["trans"][b], before["trans"][b])
        else:  # no iterate passes: judged (and reported) at the last
            assert now.reason == "too few fingers on the target part"
            assert torch.equal(judged["trans"][b], away["trans"][b])
