"""grasp_model's pieces on hand-built cases: the loss terms, the noise schedule and DDIM's timesteps,
condition dropout and guidance, the DAM, the hand layer, the finger groups the judge requires."""
import numpy as np
import pytest
import torch

from hoi.grasp.intent import REQUIRED_GROUPS
from hoi.hand_layers import hand_layer
from hoi.models.grasp_generator import Condition, GeneratorConfig, GraspGenerator, NoiseSchedule, frame_origin
from hoi.shadowhand import matrix_to_rot6d
from schemas.taxonomy import PRESS
from stages.grasp_model import losses
from stages.grasp_model.params import GraspModelParams


@pytest.fixture(scope="module")
def layer():
    return hand_layer("shadowhand", 128)


def flat_hand(layer, batch: int = 1, trans=(0.0, 0.0, 0.0)) -> torch.Tensor:
    """Open hand, palm at `trans`, root frame = object frame: (batch, 29) parameters."""
    q = layer.hand.reduce(layer.hand.couple(torch.zeros(batch, 24)))
    rot6d = matrix_to_rot6d(torch.eye(3).expand(batch, 3, 3))
    return torch.cat([torch.tensor(trans, dtype=torch.float32).expand(batch, 3), rot6d, q], 1)


def test_a_hand_through_the_object_is_penetration_and_one_beside_it_is_not(layer):
    hand = layer(flat_hand(layer))
    palm = hand.points[0].mean(0)
    through = palm + 0.01 * torch.randn(200, 3, generator=torch.Generator().manual_seed(0))   # inside the palm
    far = palm + torch.tensor([0.5, 0.0, 0.0]) + 0.01 * torch.randn(200, 3)
    inside = losses.penetration(layer.penetration_depth(through[None], hand))
    outside = losses.penetration(layer.penetration_depth(far[None], hand))
    assert inside > 0 and outside == 0


def test_identical_hands_keep_every_contact_and_a_far_hand_keeps_none(layer):
    hand = layer(flat_hand(layer, 2))
    objects = hand.points[:, ::3] + 0.002          # object points touching the hand
    d = losses.to_hand(objects, hand.points)
    assert losses.consistency(d, d, 0.005, lambda_c=1.0).item() == pytest.approx(-1.0)
    assert losses.consistency(d + 1.0, d, 0.005).item() == 0.0
    # the indicator is exact in value but its gradient moves the generated hand towards contact (d down)
    d_far = (d + 0.004).requires_grad_()
    losses.consistency(d_far, d, 0.005).backward()
    assert (d_far.grad >= 0).all() and (d_far.grad > 0).any()


def test_contact_map_and_mesh_distance_are_zero_for_the_data_hand_and_grow_away_from_it(layer):
    hand = layer(flat_hand(layer))
    moved = layer(flat_hand(layer, trans=(0.02, 0.0, 0.0)))
    objects = hand.points[:, ::4] + 0.001
    d_gt = losses.to_hand(objects, hand.points)
    assert losses.contact_map(d_gt, d_gt, 0.005) < 0.2               # cm
    assert losses.contact_map(losses.to_hand(objects, moved.points), d_gt, 0.005) > 1.0
    assert losses.mesh_distance(hand.points, hand.points).item() == 0
    assert losses.mesh_distance(hand.points, moved.points).item() == pytest.approx(2.0, abs=1e-3)   # cm


def test_the_ddim_timesteps_are_the_schedules_own_integers_from_the_last_to_zero():
    schedule = NoiseSchedule(1000, 1e-4, 0.02)
    steps = schedule.ddim_timesteps(20)
    assert steps[0] == 999 and steps[-1] == 0 and len(steps) == 20
    assert all(isinstance(t, int) for t in steps) and steps == sorted(steps, reverse=True)
    assert schedule.alpha_bar[0] == pytest.approx(1 - 1e-4) and schedule.alpha_bar[-1] < 1e-4


def tiny_model(**config) -> GraspGenerator:
    torch.manual_seed(0)
    return GraspGenerator(GeneratorConfig(29, 16, latent_dim=8, width=32, cond_dim=16, **config))


def condition(model: GraspGenerator, batch: int = 3, seed: int = 1) -> Condition:
    g = torch.Generator().manual_seed(seed)
    return model.condition(torch.randn(batch, 10, 3, generator=g) * 0.05, torch.randn(batch, 10, 3, generator=g),
                           torch.rand(batch, 10, generator=g), torch.randn(batch, 4, 384, generator=g),
                           torch.ones(batch, 4, dtype=torch.bool), torch.randn(batch, 384, generator=g))


@pytest.mark.parametrize("attention", [False, True])
def test_sampling_feeds_the_denoiser_the_schedules_timesteps_and_guidance_runs_both_branches(attention):
    model = tiny_model(denoiser_attention=attention)
    seen = []
    forward = model.denoiser.forward

    def spy(z_t, t, f, drop=None):
        seen.append((t.tolist(), drop))
        return forward(z_t, t, f, drop)

    model.denoiser.forward = spy
    out = model.sample(condition(model), steps=5, guidance=1.0)
    assert out.shape == (3, 29)
    assert [ts[0] for ts, _ in seen] == model.schedule.ddim_timesteps(5) == [999, 749, 500, 250, 0]
    assert all(drop.tolist() == [False] * 3 + [True] * 3 for _, drop in seen)         # ε_u: f dropped
    seen.clear()
    model.sample(condition(model), steps=5, guidance=0.0)
    assert all(len(ts) == 3 and drop is None for ts, drop in seen)                    # no ε_u without guidance


@pytest.mark.parametrize("attention", [False, True])
def test_a_dropped_row_does_not_see_its_condition_and_dropout_keeps_its_rate(attention):
    model = tiny_model(denoiser_attention=attention)
    with torch.no_grad():   # trained-looking weights: the attention's output layer and the null slots away from 0
        for x in model.denoiser.parameters():
            x.add_(0.3 * torch.randn(x.shape, generator=torch.Generator().manual_seed(x.numel())))
    f, other = condition(model), condition(model, seed=2)
    z_t, t = torch.randn(3, 8), torch.tensor([10, 500, 900])
    drop = torch.tensor([True, False, True])
    eps, eps_other = model.denoiser(z_t, t, f, drop), model.denoiser(z_t, t, other, drop)
    torch.testing.assert_close(eps[drop], eps_other[drop])                            # f does not reach ε_u
    assert not torch.allclose(eps[~drop], eps_other[~drop])                           # it does reach ε_c
    torch.testing.assert_close(model.denoiser(z_t, t, f, torch.zeros(3, dtype=torch.bool)), model.denoiser(z_t, t, f))
    rate = model.denoiser.drop_mask(4000, 0.25, torch.Generator().manual_seed(0)).float().mean()
    assert 0.22 < rate < 0.28 and not model.denoiser.drop_mask(100, 0.0).any()


def test_the_denoisers_attention_reads_the_object_points_and_starts_as_the_pooled_model():
    model = tiny_model(denoiser_attention=True)
    f = condition(model)
    z_t, t = torch.randn(3, 8), torch.tensor([10, 500, 900])
    moved = Condition(f.tokens.clone(), f.pad, f.pooled)
    moved.tokens[:, 2] = torch.randn(3, 16)                       # one object point's token, the pooled f unchanged
    torch.testing.assert_close(model.denoiser(z_t, t, f), model.denoiser(z_t, t, moved))   # untrained: no effect
    with torch.no_grad():
        model.denoiser.attention.out.weight.normal_(generator=torch.Generator().manual_seed(0))
    assert not torch.allclose(model.denoiser(z_t, t, f), model.denoiser(z_t, t, moved))
    hidden = Condition(moved.tokens, moved.pad.clone(), f.pooled)
    hidden.pad[:, 2] = True                                       # a padded token is not read
    unpadded = Condition(f.tokens, hidden.pad, f.pooled)
    torch.testing.assert_close(model.denoiser(z_t, t, hidden), model.denoiser(z_t, t, unpadded))


def test_map_pooling_adds_the_mean_token_of_the_points_the_map_lights():
    model = tiny_model(map_pool=True)
    g = torch.Generator().manual_seed(1)
    points, normals = torch.randn(2, 10, 3, generator=g) * 0.05, torch.randn(2, 10, 3, generator=g)
    one_hot = torch.zeros(2, 10)
    one_hot[0, 3], one_hot[1, 7] = 1.0, 1.0
    tokens, mask = torch.randn(2, 4, 384, generator=g), torch.ones(2, 4, dtype=torch.bool)
    f = model.condition(points, normals, one_hot, tokens, mask, torch.randn(2, 384, generator=g))
    assert f.pooled.shape == (2, 3 * 16) and model.denoiser.null_condition.shape == (3 * 16,)
    lit = f.tokens[[0, 1], [3, 7]]                                   # the lit point's own token
    torch.testing.assert_close(f.pooled[:, 16:32], lit, atol=1e-4, rtol=1e-4)
    assert model.sample(f, steps=2, guidance=1.0).shape == (2, 29)
    assert tiny_model().condition(points, normals, one_hot, tokens, mask, torch.zeros(2, 384)).pooled.shape == (2, 32)


def test_an_untrained_dam_passes_the_estimate_through_and_no_dam_is_the_identity():
    with_dam, without = tiny_model(dam_heads=2), tiny_model(dam_heads=0)
    z = torch.randn(3, 8)
    assert torch.allclose(with_dam.adjust(z, condition(with_dam)), z)
    assert without.dam is None and torch.equal(without.adjust(z, condition(without)), z)


def test_the_ablations_take_the_map_or_the_text_out_of_f():
    no_map, no_text = tiny_model(use_map=False), tiny_model(use_text=False)
    base = condition(no_map)
    g = torch.Generator().manual_seed(1)
    points, normals = torch.randn(3, 10, 3, generator=g) * 0.05, torch.randn(3, 10, 3, generator=g)
    mask = torch.ones(3, 4, dtype=torch.bool)
    other_map = no_map.condition(points, normals, torch.rand(3, 10), torch.randn(3, 4, 384), mask, torch.randn(3, 384))
    same_text = no_map.condition(points, normals, torch.zeros(3, 10), torch.randn(3, 4, 384), mask, torch.randn(3, 384))
    assert torch.allclose(other_map.tokens[:, :10], same_text.tokens[:, :10]) and base.tokens.shape == (3, 14, 16)
    text_free = condition(no_text)
    assert text_free.pad[:, 10:].all() and (text_free.pooled[:, 16:] == 0).all()


def test_the_hand_layer_round_trips_a_pose_and_turns_with_the_world(layer):
    rng = np.random.default_rng(0)
    from scipy.spatial.transform import Rotation

    rot = Rotation.random(random_state=1).as_matrix()
    q = layer.hand.couple(layer.hand.sample_joints(1, torch.Generator().manual_seed(0)))[0]
    pose = {"root_trans": rng.normal(size=3).tolist(), "root_rot": rot.reshape(-1).tolist(), "q": q.tolist()}
    params = torch.from_numpy(layer.params_from_poses([pose]))
    hand = layer(params)
    assert torch.allclose(hand.rot[0].double(), torch.from_numpy(rot), atol=1e-5)
    assert torch.allclose(hand.q[0], q.float(), atol=1e-5)
    turn = torch.from_numpy(Rotation.from_euler("z", 40, degrees=True).as_matrix()).float()[None]
    turned = layer(layer.rotate(params, turn))
    assert torch.allclose(turned.points, hand.points @ turn[0].T, atol=1e-5)
    moved = layer(layer.translate(params, torch.tensor([[0.1, -0.2, 0.05]])))
    assert torch.allclose(moved.points, hand.points + torch.tensor([0.1, -0.2, 0.05]), atol=1e-6)


def test_the_frame_origin_is_the_maps_weighted_centroid_or_the_objects_own():
    points = torch.tensor([[[0.0, 0, 0], [1, 0, 0], [0, 2, 0], [0, 0, 4]]])
    affordance = torch.tensor([[0.0, 1.0, 1.0, 0.0]])
    assert torch.allclose(frame_origin(points, affordance, "affordance"), torch.tensor([[0.5, 1.0, 0.0]]), atol=1e-5)
    assert torch.allclose(frame_origin(points, torch.zeros(1, 4), "affordance"), points.mean(1))   # empty map
    assert torch.equal(frame_origin(points, affordance, "object"), torch.zeros(1, 3))


def test_the_autoencoder_jitter_keeps_hands_valid_and_near(layer):
    from stages.grasp_model.train import jittered

    params = flat_hand(layer, 64)
    gen = torch.Generator().manual_seed(0)
    spread = torch.full((params.shape[1],), 0.3)
    moved = jittered(layer, params, spread, gen)
    hand = layer(moved)
    assert not torch.allclose(moved, params)
    assert torch.allclose(hand.rot @ hand.rot.transpose(1, 2), torch.eye(3).expand(64, 3, 3), atol=1e-5)
    assert bool(((hand.q >= layer.hand.lower - 1e-6) & (hand.q <= layer.hand.upper + 1e-6)).all())
    assert torch.allclose(layer(jittered(layer, params, torch.zeros_like(spread), gen)).points, layer(params).points)


def test_centring_moves_object_and_hand_together():
    """The sampler's batch in the affordance-centred frame is the object-frame batch shifted as a whole:
    the hand's geometry relative to the object is unchanged, and the map's centroid is the origin."""
    from types import SimpleNamespace

    from stages.grasp_model.train import Sampler

    layer = hand_layer("shadowhand", 64)
    rng = np.random.default_rng(0)
    points = rng.normal(size=(2, 32, 3)).astype(np.float32) * 0.05
    objects = SimpleNamespace(points=points, normals=points, subset=np.arange(32))
    grasps = SimpleNamespace(sample_ids=["a", "b"], split=np.array(["train", "train"]), label=np.array([1, 1]),
                             object_row=np.array([0, 1]), params=flat_hand(layer, 2, (0.1, 0.0, 0.02)).numpy())
    maps = rng.uniform(size=(2, 32)).astype(np.float32)
    rows = [{"sample_id": s, "split": "train", "phrasing": "seen", "label": 1, "text_row": 0, "map_row": k}
            for k, s in enumerate(grasps.sample_ids)]
    instructions = SimpleNamespace(rows=rows, maps=maps, tokens=np.zeros((1, 4, 384), np.float16),
                                   token_mask=np.ones((1, 4), bool), sentence=np.zeros((1, 384), np.float32))
    draw = [Sampler(objects, grasps, instructions, layer, "yaw", centre).draw(8, torch.Generator().manual_seed(3))
            for centre in ("object", "affordance")]
    plain, centred = draw

    def relative(batch):                                                   # hand − object, (B, H, N, 3)
        return layer(batch.params).points[:, :, None] - batch.points[:, None]

    assert torch.allclose(relative(plain), relative(centred), atol=1e-5)
    assert not torch.allclose(plain.points, centred.points)
    weights = centred.maps + 1e-6
    centroid = (weights[..., None] * centred.points).sum(1) / weights.sum(1)[:, None]
    assert torch.allclose(centroid, torch.zeros(8, 3), atol=1e-5)


def test_the_judges_finger_groups_are_the_ones_ingest_builds_grasps_with():
    from stages.ingest.actions import ACTION_SHAPES

    assert {a: tuple(shape.groups) for a, shape in ACTION_SHAPES.items()} == \
        {a: g for a, g in REQUIRED_GROUPS.items() if a in ACTION_SHAPES}


def test_params_refuse_what_cannot_work():
    for bad in ({"dam_heads": 3}, {"condition_dropout": 1.0}, {"rotation": "so3"}, {"dam_max_t": 0},
                {"centre": "palm"}, {"autoencoder_jitter": -0.1}):
        with pytest.raises(ValueError):
            GraspModelParams(**bad)


def test_the_predicted_region_is_the_map_above_one_half_else_its_top_tenth():
    from stages.grasp_model.judging import affordance_region

    lit = np.array([0.9, 0.2, 0.6, 0.1])
    assert affordance_region(lit).tolist() == [True, False, True, False]
    dim = np.linspace(0.0, 0.4, 20)
    assert np.flatnonzero(affordance_region(dim)).tolist() == [18, 19]


def test_refinement_pulls_the_fingers_towards_the_region_it_is_given():
    import trimesh

    from hoi.grasp.energy import EnergyWeights
    from hoi.grasp.judge import Limits
    from hoi.grasp.scene import points_on_links
    from hoi.shadowhand import ShadowHand
    from stages.grasp_model.judging import ObjectJudge

    box = trimesh.creation.box((0.08, 0.08, 0.08))
    points, faces = trimesh.sample.sample_surface_even(box, 1500, seed=0)
    hand = ShadowHand.load(n_surface_points=1000)
    judge = ObjectJudge(hand, box, points, box.face_normals[faces], np.zeros(len(points), int), [box], Limits(2.0, 2.0))
    trans, rot = torch.tensor([[0.0, 0.0, 0.255]]), torch.diag(torch.tensor([1.0, -1.0, -1.0]))[None]  # fingers down
    q = hand.couple(torch.zeros(1, 24))
    tip = judge.scene.group("index_tip")

    def tip_distance(pose, region):
        tips = points_on_links(hand.forward_kinematics(pose["trans"], pose["rot"], pose["q"]),
                               hand.surface.link[tip], hand.surface.points[tip])[0]
        return float(torch.cdist(tips, torch.tensor(region, dtype=torch.float32)).min())

    top = points[points[:, 2] > 0.039]
    faces = [top[top[:, 1] > 0.01], top[top[:, 1] < -0.01]]                 # two halves of the top face
    refined = [judge.refine(trans, rot, q, np.array([PRESS]), [region], 15, EnergyWeights(1.0, 10.0, 0.0),
                            np.random.default_rng(0)) for region in faces]
    start = {"trans": trans, "rot": rot, "q": q}
    for mine, other in ((0, 1), (1, 0)):
        assert tip_distance(refined[mine], faces[mine]) < tip_distance(start, faces[mine]) - 0.003
        assert tip_distance(refined[mine], faces[mine]) < tip_distance(refined[other], faces[mine])


def test_energy_guidance_moves_a_costly_estimate_its_step_downhill_and_leaves_a_free_one():
    from hoi.models.grasp_generator import EnergyGuidance

    guide = EnergyGuidance(lambda z: torch.relu(z[:, 0]) ** 2, step=0.5)
    moved = guide(torch.tensor([[2.0, 1.0], [-1.0, 1.0]]))
    assert torch.allclose(moved, torch.tensor([[1.5, 1.0], [-1.0, 1.0]]))


def guided_samples(layer, make_sampling, region_of):
    """Tiny-model samples without and with the guidance make_sampling() asks for, around a blob of object
    points at each unguided hand's palm; the guided energies' calls; the frame."""
    from hoi.grasp.scene import GraspScene
    from hoi.models.grasp_generator import EnergyGuidance
    from hoi.shadowhand import ShadowHand
    from stages.grasp_model.evaluate import Frame, energy_guides

    model, hand = tiny_model(), ShadowHand.load(n_surface_points=1000)
    scene = GraspScene(hand, np.zeros((1, 3)), np.zeros((1, 3)), np.zeros(1, int), None)
    pads = [(hand.surface.link[idx], hand.surface.points[idx]) for idx in scene.group_points]
    f = condition(model)
    gen = lambda: torch.Generator().manual_seed(3)                                       # noqa: E731
    plain = layer(model.sample(f, steps=5, guidance=0.0, generator=gen(), adjust=False))
    noise = torch.randn(3, 300, 3, generator=torch.Generator().manual_seed(0))
    blob = plain.points.mean(1, keepdim=True) + 0.02 * noise                            # around each palm
    frame = Frame(f, torch.zeros(3, 3), blob, region_of(blob))
    guides, calls = energy_guides(model, layer, frame, make_sampling(), pads, np.full(3, PRESS)), []
    counted = tuple(EnergyGuidance(lambda z0, g=g: calls.append(len(z0)) or g.energy(z0), g.step) for g in guides)
    guided = layer(model.sample(f, steps=5, guidance=0.0, generator=gen(), adjust=False, guides=counted))
    return plain, guided, calls, frame, pads


def test_penetration_guidance_lowers_the_penetration_of_the_hands_it_decodes(layer):
    from stages.grasp_model.evaluate import Sampling

    plain, guided, calls, frame, _ = guided_samples(layer, lambda: Sampling(0.0, penetration_step=0.5),
                                                    lambda blob: torch.ones(blob.shape[:2]))
    assert calls == [3] * 5                                                             # every DDIM step
    depth = [layer.penetration_depth(frame.points, hand).sum(1) for hand in (plain, guided)]
    assert (depth[0] > 0).all() and (depth[1] < depth[0]).all()


def test_contact_guidance_pulls_the_actions_fingers_towards_the_predicted_region(layer):
    from hoi.grasp.intent import group_mask
    from stages.grasp_model.evaluate import Sampling, finger_distance_cm, region_sample

    far_side = lambda blob: (blob[..., 0] > blob[..., 0].mean(1, keepdim=True) + 0.02).float()  # noqa: E731
    plain, guided, calls, frame, pads = guided_samples(layer, lambda: Sampling(0.0, contact_step=0.5), far_side)
    assert calls == [3] * 5
    targets = torch.stack([region_sample(p, m) for p, m in zip(frame.points, frame.maps.numpy())])
    needed = group_mask(np.full(3, PRESS)).float()
    distance = [finger_distance_cm(hand.link_poses, pads, needed, targets) for hand in (plain, guided)]
    assert (distance[1] < distance[0]).all()
    assert Sampling().penetration_step == Sampling().contact_step == 0.0
