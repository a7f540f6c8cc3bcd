"""action_affordance: the network's output range, guided backprop, the frozen pathway, the metrics,
the bounds and the folds."""
import numpy as np
import pytest
import torch

from stages.action_affordance import evaluate
from stages.action_affordance.model import AffordanceNet, _GuidedReLUFunction
from stages.action_affordance.run import assign_folds
from stages.action_affordance.train import guided_saliency, loss_fn


def tiny_net(pathways=2, size_head=True):
    torch.manual_seed(0)
    return AffordanceNet((4, 8, 8), hidden=8, dropout=0.5, pathways=pathways, size_head=size_head)


def test_scores_are_softmax_expectations_inside_5_to_95_and_size_head_is_optional():
    x = torch.rand(3, 3, 32, 32) * 20 - 10
    scores, size = tiny_net().eval()(x)
    assert scores.shape == (3, 4) and size.shape == (3, 3)
    assert torch.all(scores >= 5) and torch.all(scores <= 95)
    assert tiny_net(pathways=1, size_head=False)(x)[1] is None


def test_guided_relu_passes_gradient_only_where_input_and_gradient_are_positive():
    x = torch.tensor([-1.0, 2.0, 3.0], requires_grad=True)
    y = _GuidedReLUFunction.apply(x)
    y.backward(torch.tensor([5.0, -4.0, 6.0]))
    assert y.tolist() == [0.0, 2.0, 3.0]
    assert x.grad.tolist() == [0.0, 0.0, 6.0]


def test_saliency_is_one_nonnegative_map_per_action_and_guiding_is_switched_off_after():
    net = tiny_net()
    sal = guided_saliency(net, torch.rand(5, 3, 32, 32), batch_size=2)
    assert sal.shape == (5, 4, 32, 32) and torch.all(sal >= 0) and sal.sum() > 0
    assert not any(getattr(m, "guided", False) for m in net.modules())


def test_training_step_leaves_the_frozen_pathway_untouched():
    net = tiny_net()
    before = {k: v.clone() for k, v in net.second.state_dict().items()}
    opt = torch.optim.Adam([q for q in net.parameters() if q.requires_grad], lr=0.1)
    net.train()
    loss = loss_fn(net, torch.rand(4, 3, 32, 32), torch.rand(4, 4) * 100, torch.randn(4, 3))
    loss.backward()
    opt.step()
    assert all(torch.equal(before[k], v) for k, v in net.second.state_dict().items())  # BN statistics too
    assert not torch.equal(dict(net.trunk.named_parameters())["stem.0.weight"],
                           tiny_net().trunk.stem[0].weight)


def test_murray_gordo_accuracy_binarises_at_the_truths_median():
    truth = np.array([[10.0], [20.0], [30.0], [40.0]])
    medians = np.median(truth, 0)
    assert evaluate.accuracy(truth, truth + 1, medians)[0] == 1.0
    assert evaluate.accuracy(truth, np.array([[40.0], [30.0], [20.0], [10.0]]), medians)[0] == 0.0


def test_random_agent_is_near_one_half_and_a_noiseless_crowd_has_a_perfect_ceiling():
    rng = np.random.default_rng(0)
    truth = rng.uniform(0, 100, (200, 4))
    medians = np.median(truth, 0)
    assert evaluate.random_agent(truth, medians, rng, 200).mean() == pytest.approx(0.5, abs=0.02)
    ids = [f"i{k}" for k in range(len(truth))]
    ratings = [{"worker_id": f"w{w}", "image_id": i, "action": a, "score": float(truth[k, j]), "familiarity": 50.0 + w}
               for k, i in enumerate(ids) for w in range(3) for j, a in enumerate(("pinch", "clench", "poke", "palm"))]
    ceiling, measurement = evaluate.noise_ceiling(truth, ratings, ids, medians, rng, 20)
    assert measurement == 0.0 and np.all(ceiling == 1.0)


def test_noise_ceiling_falls_as_annotators_disagree():
    rng = np.random.default_rng(0)
    truth = rng.uniform(20, 80, (300, 4))
    medians = np.median(truth, 0)
    ids = [f"i{k}" for k in range(len(truth))]
    ceilings = []
    for spread in (5.0, 30.0):
        ratings = [{"worker_id": f"w{w}", "image_id": i, "action": a,
                    "score": float(truth[k, j] + rng.normal(0, spread)), "familiarity": 50.0}
                   for k, i in enumerate(ids) for w in range(6)
                   for j, a in enumerate(("pinch", "clench", "poke", "palm"))]
        ceilings.append(evaluate.noise_ceiling(truth, ratings, ids, medians, rng, 50)[0].mean())
    assert 1.0 > ceilings[0] > ceilings[1] > 0.5


def test_folds_keep_an_objects_views_together_and_spread_categories():
    views = [{"object_id": f"{c}-{o}", "category": c, "view": v} for c in "abc" for o in range(5) for v in range(3)]
    folds = assign_folds(views, 5, np.random.default_rng(0))
    for o in {v["object_id"] for v in views}:
        assert len({f for f, v in zip(folds, views) if v["object_id"] == o}) == 1
    for c in "abc":
        assert len({f for f, v in zip(folds, views) if v["category"] == c}) == 5
