"""ingest: the world plan, one instance built end to end, and the sealed truth's isolation."""
import json
import re
from pathlib import Path

import numpy as np
import pytest

from pipeline.shards import Shard
from schemas.ingest import SPLITS
from schemas.taxonomy import CATEGORIES, HOLDING_ACTIONS, NO_GRASP, NULL
from stages.ingest.params import IngestParams
from stages.ingest.world import build_instance, plan_instances, split_pattern

REPO = Path(__file__).resolve().parents[2]


def test_plan_has_every_category_in_both_pools_and_every_split_with_one_instance_each():
    plan = plan_instances(IngestParams(labelled_instances=1, unlabelled_instances=1))
    assert len(plan) == 2 * len(CATEGORIES)
    assert {(p["category"], p["pool"]) for p in plan} == {(c, pool) for c in CATEGORIES
                                                          for pool in ("labelled", "unlabelled")}
    assert {p["split"] for p in plan if p["pool"] == "labelled"} == set(SPLITS)
    assert len({p["object_id"] for p in plan}) == len(plan)


def test_default_plan_gives_every_category_unseen_test_and_val_objects_in_both_pools():
    plan = plan_instances(IngestParams())
    for category in CATEGORIES:
        for pool in ("labelled", "unlabelled"):
            splits = [p["split"] for p in plan if p["category"] == category and p["pool"] == pool]
            assert {"test", "val"} <= set(splits), (category, pool, splits)
            assert splits.count("train") >= 3


def test_split_pattern_spreads_each_split_evenly():
    assert split_pattern((0.6, 0.2, 0.2)) == ["train", "train", "val", "test", "train",
                                              "train", "train", "val", "test", "train"]
    assert sorted(split_pattern((0.5, 0.3, 0.2))) == sorted(["train"] * 5 + ["val"] * 3 + ["test"] * 2)


def test_split_fractions_must_sum_to_one():
    with pytest.raises(ValueError, match="split_fractions"):
        IngestParams(split_fractions=(0.5, 0.2, 0.2))


@pytest.fixture(scope="module")
def dispenser():
    params = IngestParams(candidates_per_action=6, optimisation_steps=20, object_points=1024, hand_points=1024)
    spec = {"object_id": "dispenser-l000", "category": "dispenser", "pool": "labelled", "split": "train"}
    return build_instance(Shard("ingest", "instances", 0, [spec], seed=0, params=params)), params


def test_built_instance_labels_only_what_its_parts_afford(dispenser):
    result, _ = dispenser
    afforded = {a for part in json.loads(result["object"]["part_affordances_json"]) for a in part}
    labels = {s["label"] for s in result["samples"]}
    assert labels <= afforded | {NULL, NO_GRASP}
    assert NO_GRASP in labels


def test_built_instance_keeps_only_grasps_that_passed_the_checks(dispenser):
    result, params = dispenser
    for s in result["samples"]:
        if s["label"] == NO_GRASP:
            assert not s["contact"]
            continue
        assert s["contact"] and s["penetration_volume_cm3"] <= params.max_penetration_cm3
        if s["label"] in HOLDING_ACTIONS:
            assert s["held_6dir"] and s["sim_displacement_cm"] < params.max_displacement_cm


def test_built_instance_arrays_line_up_with_its_samples(dispenser):
    result, params = dispenser
    n = len(result["samples"])
    assert result["hand_points"].shape == (n, params.hand_points, 3)
    assert result["keypoints"].shape == (n, 21, 3)
    assert result["points"].shape == (params.object_points, 3)
    assert result["point_label"].shape == (params.object_points,)
    for s, kp in zip(result["samples"], result["keypoints"]):
        assert np.allclose(json.loads(s["hand_pose_json"])["root_trans"], kp[0], atol=1e-6)  # keypoint 0 is the wrist


def test_no_code_but_the_writer_and_the_accessor_touches_the_sealed_truth():
    allowed = {"schemas/ingest.py", "stages/ingest/run.py"}
    pattern = re.compile(r"sealed_truth|SEALED_TRUTH|sealed/truth")
    readers = {p.relative_to(REPO).as_posix() for top in ("pipeline", "schemas", "hoi", "stages")
               for p in (REPO / top).rglob("*.py") if pattern.search(p.read_text())}
    evaluation = {r for r in readers if Path(r).name.startswith("evaluate")}
    assert readers - evaluation <= allowed, (f"training code reads the sealed truth: "
                                             f"{sorted(readers - evaluation - allowed)}")


def test_synthesis_rounds_retry_what_is_short_of_its_quota_and_rescue_rounds_what_has_almost_nothing():
    from collections import Counter

    from stages.ingest.world import _request, still_wanted

    p = IngestParams(synthesis_rounds=2, grasps_per_action=3, null_per_instance=1)
    requests = [(0, 1, 8), (2, 1, 8), (3, 2, 8), (4, 3, 8), (NULL, np.array([4, 5]), 8)]
    accepted = Counter({_request(0, 1): 3, _request(2, 1): 1, _request(4, 3): 2, _request(NULL, np.array([4, 5])): 1})
    assert still_wanted(requests, accepted, 1, p) == requests[1:4]                # below quota
    assert still_wanted(requests, accepted, 2, p) == requests[1:3]                # below the rescue quota of 2
