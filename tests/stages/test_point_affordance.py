"""point_affordance: the metrics against their definitions, the loss against eqs. 13–17, the network's
shapes and shared geometry, a toy task it must learn from the text alone, resumable training, and the
ground truth taken from the parts' affordances."""

import numpy as np
import pyarrow.parquet as pq
import pytest
import torch

from hoi.models.point_affordance import (
    PointAffordanceNet,
    dice_loss,
    focal_loss,
    normalise,
    patches,
    turned,
    voted_probabilities,
    yaw_turns,
)
from hoi.objects.upright import random_rotations
from hoi.text import encode
from pipeline.context import Context
from pipeline.progress import Logger
from schemas import point_affordance as layout
from schemas.taxonomy import HANDLE_GRASP, LIFT, PRESS, SUPPORT, WRAP_GRASP
from stages.point_affordance import data, scores
from stages.point_affordance.params import PointAffordanceParams
from stages.point_affordance.train import predict, train


def test_auc_matches_the_pairwise_definition_with_ties():
    rng = np.random.default_rng(0)
    p = rng.integers(0, 5, 200) / 4.0            # many ties
    g = (rng.random(200) < 0.3).astype(float)
    pos, neg = p[g == 1], p[g == 0]
    pairwise = ((pos[:, None] > neg[None]).sum() + 0.5 * (pos[:, None] == neg[None]).sum()) / (len(pos) * len(neg))
    assert scores.auc(p, g) == pytest.approx(pairwise)
    assert scores.auc(g, g) == 1.0 and scores.auc(1 - g, g) == 0.0


def test_a_perfect_binary_map_scores_the_known_values():
    g = np.zeros(100)
    g[:25] = 1
    s = scores.score(g.copy(), g)
    assert s["aiou"] == pytest.approx((19 + 0.25) / 20)   # threshold 0 selects every point: IoU = 0.25
    assert s["auc"] == 1.0 and s["sim"] == pytest.approx(1.0) and s["mae"] == 0.0


def test_shapes_without_positive_points_have_no_auc_iou_or_sim():
    s = scores.score(np.full(10, 0.2), np.zeros(10))
    assert np.isnan(s["aiou"]) and np.isnan(s["auc"]) and np.isnan(s["sim"]) and s["mae"] == pytest.approx(0.2)
    summary = scores.summarise([s, scores.score(np.ones(10), np.ones(10))], "x")
    assert summary["x_items"] == 2 and summary["x_aiou"] == 1.0 and summary["x_mae"] == pytest.approx(0.1)


def test_focal_loss_is_eq_13():
    logits = torch.tensor([[2.0, -1.0, 0.5], [0.0, 3.0, -2.0]])
    g = torch.tensor([[1.0, 0.0, 1.0], [0.0, 1.0, 0.0]])
    p, a, y = torch.sigmoid(logits), 0.25, 2.0
    expected = -(a * (1 - p) ** y * g * torch.log(p) + (1 - a) * p ** y * (1 - g) * torch.log(1 - p)).sum() / 6
    assert focal_loss(logits, g, a, y).item() == pytest.approx(expected.item(), rel=1e-5)


def test_symmetric_dice_is_zero_for_the_truth_and_two_for_its_complement():
    g = torch.tensor([[1.0, 0.0, 0.0, 1.0]])
    assert dice_loss(g, g).item() == pytest.approx(0.0, abs=1e-5)
    assert dice_loss(1 - g, g).item() == pytest.approx(2.0, abs=1e-5)
    half = dice_loss(torch.full_like(g, 0.5), g).item()
    assert 0.0 < half < 2.0


def cloud(n=256, seed=0):
    """A unit sphere of points and normals."""
    x = np.random.default_rng(seed).standard_normal((n, 3))
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    return x.astype(np.float32)


def toy_objects(n_objects=4, n=256, groups=16, k=24):
    """Spheres whose top half affords Press and bottom half Support (per-point affords table)."""
    xyz = np.stack([cloud(n, s) * (1 + 0.1 * s) for s in range(n_objects)])
    parts = [patches(c, groups, k) for c in xyz]
    affords = np.zeros((n_objects, n, 10), bool)
    affords[..., PRESS] = xyz[..., 2] > 0
    affords[..., SUPPORT] = xyz[..., 2] <= 0
    return data.Objects([f"ball-{i}" for i in range(n_objects)], ["ball"] * n_objects, ["train"] * n_objects,
                        xyz, xyz.copy(), *(np.stack([p[j] for p in parts]) for j in range(4)), affords)


def test_network_shapes_and_shared_geometry_equal_repeated_geometry():
    objects = toy_objects(2)
    emb = encode(["Press the top.", "Support the bottom."], "hashing", 8, 2, Logger("t"))
    rows = [{"object_row": o, "text_row": t} for o in (0, 1) for t in (0, 1)]
    torch.manual_seed(0)
    net = PointAffordanceNet(dim=32, geo_depth=1, depth=1, heads=4).eval()
    with torch.no_grad():
        full = net(**data.batch(objects, emb, rows))
        shared = net(**data.batch(objects, emb, rows, repeats=2), repeats=2)
        query = torch.tensor([[0, 5, 7]] * 4)
        some = net(**data.batch(objects, emb, rows), query=query)
    assert full.shape == (4, 256) and some.shape == (4, 3)
    assert torch.allclose(full, shared, atol=1e-5)
    assert torch.allclose(full[:, [0, 5, 7]], some, atol=1e-5)


def toy_params(**kw):
    base = dict(dim=32, groups=16, group_size=24, geo_depth=1, depth=1, heads=4, steps=120, batch_size=8,
                per_object=2, train_points=128, lr=3e-3, checkpoint_every=1000, eval_batch_size=8)
    return PointAffordanceParams(**{**base, **kw})


def toy_train(tmp_path, **kw):
    torch.set_num_threads(1)   # as the stage runs (params.threads): 2 threads on 2 busy cores is slower
    objects = toy_objects()
    texts = ["Press the top of the ball.", "Support the ball from below."]
    emb = encode(texts, "hashing", 8, 2, Logger("t"))
    rows = [{"object_row": o, "text_row": t, "label": (PRESS, SUPPORT)[t]} for o in range(4) for t in (0, 1)]
    ctx = Context("point_affordance", "k", toy_params(**kw), 0, tmp_path, {}, {}, None, Logger("point_affordance"))
    model, stats = train(ctx, objects, emb, rows, data.ground_truth(objects, rows))
    assert not set(stats) & set(ctx.timings)
    return model, {**stats, "timings": ctx.timings}, objects, emb, rows


def test_the_network_learns_which_half_the_text_asks_for(tmp_path):
    model, _, objects, emb, rows = toy_train(tmp_path)
    maps = predict(model, objects, emb, rows, 8, 1)
    truth = data.ground_truth(objects, rows)
    ious = [scores.aiou(m, g) for m, g in zip(maps, truth)]
    assert min(ious) > 0.7, ious   # the same cloud, opposite halves: only the text tells them apart


def test_training_killed_after_a_checkpoint_resumes_to_the_same_weights(tmp_path):
    straight, first, *_ = toy_train(tmp_path / "a", steps=6, checkpoint_every=3)
    # run b stops after its step-3 checkpoint (as if killed); its rerun resumes from it
    toy_train(tmp_path / "b", steps=6, checkpoint_every=3)
    assert not (tmp_path / "b" / "_checkpoints" / "train" / "step-6").exists()
    resumed, stats, *_ = toy_train(tmp_path / "b", steps=6, checkpoint_every=3)
    # the run's facts are timings (the manifest), not figures
    assert first["timings"]["train_resumed_from_step"] == 0 and first["timings"]["train_steps_run"] == 6
    assert stats["timings"]["train_resumed_from_step"] == 3 and stats["timings"]["train_steps_run"] == 3
    for (k, a), b in zip(straight.state_dict().items(), resumed.state_dict().values()):
        assert torch.equal(a, b), k


def test_a_resumed_training_reports_the_same_final_losses(tmp_path):
    # the window of the last steps' losses (longer than the 3 steps run after the resume) is in the checkpoint
    _, straight, *_ = toy_train(tmp_path / "a", steps=8, checkpoint_every=5)
    toy_train(tmp_path / "b", steps=8, checkpoint_every=5)
    _, resumed, *_ = toy_train(tmp_path / "b", steps=8, checkpoint_every=5)
    assert resumed["timings"]["train_resumed_from_step"] == 5
    def figures(stats):
        return {k: v for k, v in stats.items() if k != "timings"}

    assert set(figures(straight)) == {"train_loss_final", "train_focal_final", "train_dice_final"}
    assert figures(resumed) == figures(straight)
    assert not {"train_seconds", "train_steps_per_s", "train_resumed_from_step"} & set(figures(straight))


def test_ground_truth_is_the_named_part_affording_the_instructed_action_or_all_that_do(tmp_path):
    import pyarrow as pa
    import pyarrow.parquet as pq

    from schemas import ingest as layout

    (tmp_path / "objects").mkdir()
    mug = {"object_id": "mug-0", "category": "mug", "split": "test", "row": 0,
           "part_names_json": '["body", "handle", "bottom"]', "part_affordances_json": "[[5, 4], [1, 4], []]"}
    pq.write_table(pa.Table.from_pylist([mug]), tmp_path / layout.OBJECTS_TABLE)
    xyz = cloud(64)[None]
    np.save(tmp_path / layout.OBJECT_POINTS, xyz)
    np.save(tmp_path / layout.OBJECT_NORMALS, xyz)
    part = (np.arange(64) % 3).astype(np.int16)[None]
    np.save(tmp_path / layout.OBJECT_PART_INDEX, part)
    objects = data.load_objects(tmp_path, 8, 8, Logger("t"))
    asked = [(HANDLE_GRASP, "handle"), (WRAP_GRASP, "body"), (0, "bottom"), (SUPPORT, "body"), (LIFT, "handle"),
             (LIFT, ""), (LIFT, "bottom")]
    rows = data.action_rows([{"instruction_id": f"s/{k}", "object_id": "mug-0", "label": label, "part": name,
                              "text_row": 0} for k, (label, name) in enumerate(asked)], objects, "test")
    # Null instructs no region
    assert [r["label"] for r in rows] == [HANDLE_GRASP, WRAP_GRASP, SUPPORT, LIFT, LIFT, LIFT]
    gt = data.ground_truth(objects, rows).astype(bool)
    assert np.array_equal(gt[0], part[0] == 1)
    assert np.array_equal(gt[1], part[0] == 0)
    assert not gt[2].any()                         # no part of this mug affords Support
    assert np.array_equal(gt[3], part[0] == 1)     # Lift by the handle, as the instruction says
    assert np.array_equal(gt[4], part[0] <= 1)     # no part named: every part that affords Lift
    assert np.array_equal(gt[5], part[0] <= 1)     # the named part does not afford Lift: the same
    with pytest.raises(ValueError, match=r"instruction x/0: field 'object_id' = 'cup-9' is not an ingest object"):
        data.action_rows([{"instruction_id": "x/0", "object_id": "cup-9", "label": 1}], objects, "test")


def test_a_rotated_copy_turns_points_and_normals_alike_and_keeps_the_patches():
    objects = toy_objects(2)
    objects.normals = objects.normals * np.array([1, 0.5, 2], np.float32)   # not the positions
    objects.normals /= np.linalg.norm(objects.normals, axis=-1, keepdims=True)
    rows = [{"object_row": 1, "text_row": 0}, {"object_row": 0, "text_row": 1}]
    rotations = random_rotations(2, "so3", torch.Generator().manual_seed(0))
    turned, turned_rows = data.rotated(objects, rows, rotations)
    assert [r["object_row"] for r in turned_rows] == [0, 1] and turned.ids == ["ball-1", "ball-0"]
    for i, o in enumerate((1, 0)):
        expected = normalise((objects.xyz[o] @ rotations[i].numpy().T)[None])[0]
        assert np.allclose(turned.xyz[i], expected, atol=1e-5)
        assert np.allclose(turned.normals[i], objects.normals[o] @ rotations[i].numpy().T, atol=1e-5)
        assert np.array_equal(turned.groups[i], objects.groups[o])
        assert np.array_equal(turned.nearest[i], objects.nearest[o])
    assert np.allclose(np.abs(turned.xyz).max((1, 2)), 1, atol=1e-5)   # re-normalised to its own box


def test_yaw_votes_make_a_map_blind_to_the_same_turns_of_its_input_and_one_vote_is_the_plain_map():
    objects = toy_objects(1)
    objects.xyz = objects.xyz * np.array([1.0, 0.6, 0.8], np.float32)   # not round: a turn changes its box
    emb = encode(["Press the top."], "hashing", 8, 2, Logger("t"))
    rows = [{"object_row": 0, "text_row": 0}]
    torch.manual_seed(0)
    net = PointAffordanceNet(dim=32, geo_depth=1, depth=1, heads=4).eval()
    inputs = data.batch(objects, emb, rows)
    with torch.no_grad():
        plain = torch.sigmoid(net(**inputs))
    assert torch.equal(voted_probabilities(net, inputs, 1), plain)
    quarter = yaw_turns(4)[1]
    assert torch.allclose(quarter @ torch.tensor([1.0, 0, 0]), torch.tensor([0.0, 1, 0]), atol=1e-6)
    xyz, normals = turned(inputs["xyz"], inputs["normals"], quarter[None])
    moved = {**inputs, "xyz": xyz, "normals": normals}
    assert not torch.allclose(voted_probabilities(net, moved, 1), plain, atol=1e-3)
    assert torch.allclose(voted_probabilities(net, moved, 4), voted_probabilities(net, inputs, 4), atol=1e-5)


def test_yaw_keeps_the_vertical_and_so3_turns_it():
    gen = torch.Generator().manual_seed(0)
    yaw, so3 = random_rotations(500, "yaw", gen), random_rotations(500, "so3", gen)
    up = torch.tensor([0.0, 0.0, 1.0])
    assert torch.allclose(yaw @ up, up.expand(500, 3), atol=1e-6)
    assert (yaw[:, 0, 0] < 0).any() and (yaw[:, 0, 0] > 0).any()
    assert abs(float((so3 @ up)[:, 2].mean())) < 0.1           # a uniform rotation sends +z anywhere
    for rotations in (yaw, so3):
        assert torch.allclose(rotations @ rotations.transpose(1, 2), torch.eye(3).expand(500, 3, 3), atol=1e-5)
        assert torch.allclose(torch.linalg.det(rotations), torch.ones(500), atol=1e-5)


def test_token_dropout_drops_words_from_tokens_and_sentence_but_never_a_whole_instruction():
    from stages.point_affordance.train import drop_tokens

    texts = ["Grip the handle of the mug.", "Twist the cap of the bottle to open it."]
    sentence, tokens, mask = encode(texts * 32, "hashing", 12, 64, Logger("t"))
    inputs = {"tokens": torch.from_numpy(tokens.astype(np.float32)), "token_mask": torch.from_numpy(mask),
              "sentence": torch.from_numpy(sentence)}
    gen = torch.Generator().manual_seed(0)
    assert drop_tokens(inputs, 0.0, gen) is inputs
    nothing_dropped = drop_tokens(inputs, 1e-9, gen)
    assert torch.equal(nothing_dropped["token_mask"], inputs["token_mask"])
    assert torch.allclose(nothing_dropped["sentence"], inputs["sentence"], atol=1e-3)   # MiniLM's own pooling
    dropped = drop_tokens(inputs, 0.9, gen)
    kept = dropped["token_mask"]
    assert not (kept & ~inputs["token_mask"]).any() and kept.any(1).all()
    assert kept.sum() < inputs["token_mask"].sum() / 2
    changed = (kept != inputs["token_mask"]).any(1)
    assert (torch.linalg.norm(dropped["sentence"] - inputs["sentence"], dim=1)[changed] > 1e-3).all()
    assert torch.allclose(torch.linalg.norm(dropped["sentence"], dim=1), torch.ones(64), atol=1e-5)


def test_sentence_noise_moves_the_sentence_by_about_its_norm_on_the_unit_sphere_and_leaves_tokens():
    from stages.point_affordance.train import perturb_sentence

    sentence, tokens, mask = encode(["Grip the handle of the mug."] * 256, "hashing", 12, 256, Logger("t"))
    inputs = {"tokens": torch.from_numpy(tokens.astype(np.float32)), "token_mask": torch.from_numpy(mask),
              "sentence": torch.from_numpy(sentence)}
    gen = torch.Generator().manual_seed(0)
    assert perturb_sentence(inputs, 0.0, gen) is inputs
    moved = perturb_sentence(inputs, 0.3, gen)
    assert torch.allclose(torch.linalg.norm(moved["sentence"], dim=1), torch.ones(256), atol=1e-5)
    cosine = (moved["sentence"] * inputs["sentence"]).sum(1)
    assert 0.93 < float(cosine.mean()) < 0.98 and float(cosine.std()) > 0     # each row its own noise
    assert moved["tokens"] is inputs["tokens"] and moved["token_mask"] is inputs["token_mask"]


def test_without_text_tokens_the_map_depends_on_the_sentence_embedding_alone():
    objects = toy_objects(1)
    emb = encode(["Press the top.", "Press the top of it."], "hashing", 8, 2, Logger("t"))
    sentence, tokens, mask = emb
    same_sentence = (np.stack([sentence[0], sentence[0]]), tokens, mask)    # two token sets, one sentence
    rows = [{"object_row": 0, "text_row": t} for t in (0, 1)]
    torch.manual_seed(0)
    for text_tokens in (True, False):
        net = PointAffordanceNet(dim=32, geo_depth=1, depth=1, heads=4, text_tokens=text_tokens).eval()
        with torch.no_grad():
            maps = net(**data.batch(objects, same_sentence, rows))
        assert torch.allclose(maps[0], maps[1], atol=1e-6) == (not text_tokens)


def test_the_test_sets_carry_the_truth_with_the_points_and_a_model_without_rotations_fails_so3(tmp_path):
    from stages.point_affordance.evaluation import evaluate

    model, _, objects, emb, trained = toy_train(tmp_path / "train", rotation="none")
    pairs = [(r, phrasing) for phrasing in ("seen", "held_out") for r in trained]
    rows = [{**r, "split": "test", "phrasing": phrasing, "category": "ball", "instruction_id": f"{k}"}
            for k, (r, phrasing) in enumerate(pairs)]
    out = tmp_path / "out"
    out.mkdir()
    ctx = Context("point_affordance", "k", toy_params(rotation="none"), 0, out, {}, {}, None, Logger("t"))
    maps = predict(model, objects, emb, rows, 8, 1)
    evaluate(ctx, model, objects, emb, rows, maps, data.ground_truth(objects, rows))
    m = ctx.metrics
    assert m["test_items"] == m["test_unseen_phrasing_items"] == m["test_yaw_items"] == m["test_so3_items"] == 8
    assert "test_handwritten_items" not in m and "val_items" not in m
    # the halves are top and bottom: a turn about the vertical keeps them where they were, any turn does not
    assert m["test_yaw_aiou"] > 0.7 and m["test_aiou"] - m["test_yaw_aiou"] < 0.1
    assert m["test_so3_aiou"] < m["test_aiou"] - 0.2, m
    items = pq.read_table(out / layout.EVAL_TABLE).to_pylist()
    assert [i["test_set"] for i in items] == ["seen"] * 8 + ["unseen_phrasing"] * 8 + ["yaw"] * 8 + ["so3"] * 8


def test_snapping_retrieves_the_nearest_training_sentences_and_is_off_at_k_0():
    from hoi.models.point_affordance import snap_to_bank

    rng = np.random.default_rng(0)
    bank = rng.normal(size=(6, 384)).astype(np.float32)
    bank /= np.linalg.norm(bank, axis=1, keepdims=True)
    near_first = bank[0] + 0.3 * bank[1]                     # nearest bank[0], then bank[1]
    query = np.stack([bank[2], near_first / np.linalg.norm(near_first)]).astype(np.float32)
    assert snap_to_bank(query, bank, 0, 0.05) is query
    np.testing.assert_allclose(snap_to_bank(query, bank, 1, 0.05), bank[[2, 0]], atol=1e-6)
    soft = snap_to_bank(query, bank, 2, 10.0)                # a hot softmax: about the mean of the two nearest
    both = bank[0] + bank[1]
    assert float(soft[1] @ both / np.linalg.norm(both)) > 0.99
    np.testing.assert_allclose(np.linalg.norm(soft, axis=1), 1, atol=1e-6)
    cold = snap_to_bank(query, bank, 6, 1e-3)                # a cold one: the nearest alone
    np.testing.assert_allclose(cold, bank[[2, 0]], atol=1e-5)


def test_a_snapped_phrasing_maps_like_the_training_sentence_it_is_nearest():
    from hoi.models.point_affordance import affordance_map

    objects = toy_objects(1)
    sentence, tokens, mask = encode(["Press the top of the ball.", "Support the ball from below.",
                                     "Could you press on the ball's top?"], "hashing", 8, 2, Logger("t"))
    torch.manual_seed(0)
    net = PointAffordanceNet(dim=32, geo_depth=1, depth=1, heads=4).eval()
    config = {"groups": 16, "group_size": 24, "text_snap": 1, "text_snap_temperature": 0.05}
    bank = sentence[:2]
    nearest = int(np.argmax(bank @ sentence[2]))

    def mapped(row, cfg):
        return affordance_map(net, cfg, bank, objects.xyz[0], objects.normals[0], sentence[row], tokens[row],
                              mask[row])

    np.testing.assert_allclose(mapped(2, config), mapped(nearest, config), atol=1e-6)
    unsnapped = mapped(2, {**config, "text_snap": 0})
    assert not np.allclose(unsnapped, mapped(nearest, config), atol=1e-4)
