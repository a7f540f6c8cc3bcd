"""The tiny DAG built a second time, one stage at a time, gives the bytes of the session's build (which ran
stages side by side): every stage is bit-reproducible on one machine, and the scheduler changes nothing.

The training stages (pseudo_label, instructions, point_affordance) are rebuilt in test_resume_training.py,
killed and resumed with --jobs 1, and compared with the session's build there; this test rebuilds the rest."""
import hashlib
import json

from tests.e2e.dag import artifact, graspline
from tests.e2e.test_report import REBUILT as REPORT_REBUILT
from tests.e2e.test_resume_training import STAGES as REBUILT_THERE

RESUMED = ("grasp_model", "execute")   # rebuilt after a kill in test_resume_training.py, on the session's upstream

REBUILT = ("ingest", "render_views", "crowd_scores", "action_affordance", "action_segmentation")


def file_hashes(folder):
    return {p.relative_to(folder).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file() and p.name not in ("manifest.json", "stage.log")}


def test_the_tiny_dag_built_again_one_stage_at_a_time_is_byte_identical(store, tmp_path):
    again = tmp_path / "again"
    # ingest runs alone in either build (every stage reads it), with all its shard workers; what follows it, one
    # stage at a time where the session's build ran the branches side by side
    graspline("run", "ingest", store=again)
    graspline("run", *REBUILT, "--jobs", "1", store=again)
    for stage in REBUILT:
        first, second = artifact(store, stage), artifact(again, stage)
        assert first.name == second.name, f"{stage}: keys differ"
        assert file_hashes(first) == file_hashes(second), f"{stage}: bytes differ"
    side_by_side = [json.loads(line) for line in (store / "pseudo_label" / "log.jsonl").read_text().splitlines()]
    assert any(r.get("alongside") for r in side_by_side if r["event"] == "ran")


def test_every_stage_of_the_dag_is_rebuilt_by_one_of_the_two_tests(store):
    built = {p.name for p in store.iterdir() if (p / "current.json").exists()}
    assert built == set(REBUILT) | set(REBUILT_THERE) | set(RESUMED) | set(REPORT_REBUILT)
