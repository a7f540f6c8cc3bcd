"""crowd_scores: the simulated crowd scatters around the latent scores, careless workers are dropped,
and bad rows of a real crowd's CSVs are named by file, line and field."""
import numpy as np
import pytest

from schemas import images as layout
from stages.crowd_scores import crowd
from stages.crowd_scores.params import CrowdScoresParams
from stages.crowd_scores.run import image_means


def fake_views(n):
    return [{"image_id": f"obj{i // 2}-v{i % 2}", "object_id": f"obj{i // 2}", "category": f"c{i % 5}"}
            for i in range(n)]


def test_simulated_means_track_the_latent_scores_and_careless_workers_fail_catch_questions():
    views = fake_views(400)
    rng = np.random.default_rng(0)
    latent = rng.uniform(10, 90, (len(views), 4))
    ratings, catch = crowd.simulate(views, latent, CrowdScoresParams(), np.random.default_rng(1))
    kept = {w for w, (failed, _) in catch.items() if failed <= layout.MAX_CATCH_FAILED}
    assert 0.5 < len(kept) / len(catch) < 0.95
    means = np.array([[s[a] for a in layout.HAND_ACTIONS]
                      for s in image_means(views, [r for r in ratings if r["worker_id"] in kept], "test")])
    for a in range(4):
        assert np.corrcoef(means[:, a], latent[:, a])[0, 1] > 0.6
    spread = {a: np.mean([np.std([r["score"] for r in ratings if r["image_id"] == v["image_id"] and r["action"] == a
                                  and r["worker_id"] in kept]) for v in views[:100]]) for a in layout.HAND_ACTIONS}
    assert spread["palm"] > max(spread["pinch"], spread["clench"], spread["poke"])  # palm the noisiest, as in §4


def test_latent_plausibility_rises_with_the_visible_share_of_an_affording_part():
    views = [{"image_id": "a-v0", "object_id": "a"}, {"image_id": "a-v1", "object_id": "a"}]
    parts = [{"object_id": "a", "part": 0, "pinch": 0.0, "clench": 1.0, "poke": 0.0, "palm": 0.0},
             {"object_id": "a", "part": 1, "pinch": 1.0, "clench": 0.0, "poke": 0.0, "palm": 0.0}]
    masks = np.full((2, 10, 10), -1, dtype=np.int16)
    masks[:, :5] = 0
    masks[0, 5:, :1] = 1        # a sliver of the pinchable part in view 0
    masks[1, 5:] = 1            # half the object in view 1
    latent = crowd.latent_plausibility(views, parts, masks, visible_share=0.05)
    assert latent[1, 0] > latent[0, 0] > 10
    assert latent[0, 2] == pytest.approx(10) and latent.max() <= 90


def write(path, text):
    path.write_text(text)
    return path


HEADER = "worker_id,image_id,action,score,familiarity\n"


def four(worker, image, scores=(10, 20, 30, 40), familiarity=50):
    return "".join(f"{worker},{image},{a},{s},{familiarity}\n" for a, s in zip(layout.HAND_ACTIONS, scores))


def test_real_crowd_drops_workers_failing_more_than_two_catch_questions(tmp_path):
    write(tmp_path / "ratings-1.csv", HEADER + four("good", "x-v0") + four("bad", "x-v0", (90, 90, 90, 90)))
    write(tmp_path / "catch.csv", "worker_id,question,answer,expected\n"
          + "".join(f"good,{q},a,a\n" for q in range(4)) + "".join(f"bad,{q},b,a\n" for q in range(3)) + "bad,3,a,a\n")
    ratings, catch = crowd.read_folder(tmp_path, {"x-v0"})
    assert catch == {"good": (0, 4), "bad": (3, 4)}
    kept = [r for r in ratings if catch[r["worker_id"]][0] <= layout.MAX_CATCH_FAILED]
    (means,) = image_means([{"image_id": "x-v0"}], kept, "test")
    assert [means[a] for a in layout.HAND_ACTIONS] == [10, 20, 30, 40] and means["n_ratings"] == 1


@pytest.mark.parametrize("rows, message", [
    (four("w", "x-v0", (10, 120, 30, 40)), r"ratings\.csv: line 3: field 'score' = 120.0 is outside 0-100"),
    (four("w", "nope-v0"), r"ratings\.csv: line 2: field 'image_id' = 'nope-v0' is not a rendered image"),
    (four("w", "x-v0").replace("poke", "grab"), r"ratings\.csv: line 4: field 'action' = 'grab'"),
    ("".join(four("w", "x-v0").splitlines(True)[:3]),
     r"ratings\.csv: line 2: field 'action': .* missing action\(s\) palm"),
    (four("w", "x-v0").replace(",50\n", ",lots\n", 1),
     r"ratings\.csv: line 2: field 'familiarity' = 'lots' is not a number"),
])
def test_bad_rows_are_named_by_file_line_and_field(tmp_path, rows, message):
    write(tmp_path / "ratings.csv", HEADER + rows)
    with pytest.raises(crowd.CrowdFileError, match=message):
        crowd.read_folder(tmp_path, {"x-v0"})


def test_a_missing_column_is_named(tmp_path):
    write(tmp_path / "ratings.csv", "worker_id,image_id,action,score\nw,x-v0,pinch,3\n")
    with pytest.raises(crowd.CrowdFileError, match=r"ratings\.csv: line 1: missing column\(s\) familiarity"):
        crowd.read_folder(tmp_path, {"x-v0"})
