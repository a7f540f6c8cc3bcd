"""kill -9 inside the training stages (tiny pseudo_label and point_affordance) and rerun: every file of
the artifacts but manifest.json and logs is byte-identical to an uninterrupted run's. Run facts and
timings (seconds, the step a training resumed from, per-map times) live in the manifest's "timings".

A smaller /work/shared/checks/engine-resume-training: the session's tiny store is the clean run, and two
kill moments.
The check kills at fractions of the clean run's time; on the tiny profile the trainings' checkpointed
stretches are a few seconds of a ~40 s run (and move with the machine's load), so here each moment is
a checkpoint appearing, so that the rerun surely resumes a training from one."""
import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.e2e.dag import REPO, artifact, graspline, store_copy
from tests.helpers import kill_group, wait_for

STAGES = ("pseudo_label", "instructions", "point_affordance")
LAST_ROUND = "the last round"   # resolved from the uninterrupted run: last_training_round
# (training stage, checkpoint folder, how many of its checkpoints trigger the kill)
MOMENTS = {
    # the last round that trains checkpointed (LAST_ROUND); where that is round 2, round 1 is done (its
    # last checkpoint is the round's end): the rerun trains nothing of round 1 and must still report its
    # final loss
    "pseudo_label last round": ("pseudo_label", LAST_ROUND, 1),
    # point_affordance past its second checkpoint: the rerun's loss window starts from the checkpoint's
    "point_affordance step 20": ("point_affordance", "train", 2),
}


def start(*args, store: Path) -> subprocess.Popen:
    """The real DAG's CLI (tiny profile) in a process group of its own, so kill_group reaches its workers."""
    env = {k: v for k, v in os.environ.items() if k not in ("GRASPLINE_STAGES", "GRASPLINE_STORE")}
    return subprocess.Popen([sys.executable, "-m", "pipeline.cli", *args, "--profile", "tiny", "--store", str(store)],
                            env=env, cwd=REPO, start_new_session=True, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)


def hashes(store: Path) -> dict[str, str]:
    """{stage/relpath: sha256} over the training stages' current artifacts, without manifest.json and logs."""
    out = {}
    for stage in STAGES:
        folder = artifact(store, stage)
        for p in sorted(folder.rglob("*")):
            if p.is_file() and p.name != "manifest.json" and not p.name.endswith(".log"):
                out[f"{stage}/{p.relative_to(folder).as_posix()}"] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def trial_store(ingested: Path, folder: Path) -> Path:
    """A fresh store holding only the shared ingest (and the store's .cache)."""
    return store_copy(ingested, folder, ("ingest",))


@pytest.fixture(scope="module")
def ingested(store) -> Path:
    """The session's tiny store (conftest.py): its ingest is the trials' input."""
    return store


@pytest.fixture(scope="module")
def clean(store):
    """The uninterrupted run: the session's build of the training stages (no test changes that store)."""
    return store


def test_figures_are_in_metrics_and_run_facts_in_the_manifest_timings(clean):
    store = clean
    point = artifact(store, "point_affordance")
    metrics = json.loads((point / "metrics.json").read_text())
    timings = json.loads((point / "manifest.json").read_text())["timings"]
    facts = ("train_seconds", "train_steps_run", "train_steps_per_s", "train_resumed_from_step", "inference_ms_per_map")
    assert not set(facts) & set(metrics) and set(facts) <= set(timings)
    assert timings["train_resumed_from_step"] == 0 and timings["train_steps_run"] > 0
    assert "train_loss_final" in metrics
    label = artifact(store, "pseudo_label")
    rounds = json.loads((label / "rounds.json").read_text())["rounds"]
    timings = json.loads((label / "manifest.json").read_text())["timings"]
    assert all("seconds" not in r and r["final_loss"] is not None for r in rounds if r["epochs"])
    assert all(f"round{r['round']}_seconds" in timings for r in rounds)


def last_training_round(store: Path) -> int:
    """The uninterrupted run's last pseudo_label round that trained: 2 where round 1 left samples
    pending, 1 where its 3σ filter accepted them all (over the tiny world's handful of samples the
    thresholds move with the CPU's floating point)."""
    rounds = json.loads((artifact(store, "pseudo_label") / "rounds.json").read_text())["rounds"]
    return max(r["round"] for r in rounds if r["epochs"])


def checkpoints(store: Path, stage: str, name: str) -> list[Path]:
    return sorted(store.glob(f"{stage}/.partial/*/_checkpoints/{name}/step-*"))


@pytest.mark.parametrize("moment", MOMENTS)
def test_a_run_killed_inside_the_training_stages_resumes_to_the_same_bytes(ingested, clean, moment, tmp_path):
    reference = clean
    stage, name, count = MOMENTS[moment]
    last_round = last_training_round(reference)
    if name == LAST_ROUND:
        name = f"round-{last_round}"
    store = trial_store(ingested, tmp_path / "store")
    proc = start("run", *STAGES, store=store)
    try:
        wait_for(lambda: len(checkpoints(store, stage, name)) >= count or proc.poll() is not None, timeout_s=600)
    finally:
        ended = proc.poll() is not None
        if not ended:
            kill_group(proc)
    assert not ended, f"the run ended before {moment}'s checkpoint: nothing was interrupted"
    # one stage at a time, where the session's build ran them beside the image branch: same bytes
    graspline("run", *STAGES, "--jobs", "1", store=store)
    want, got = hashes(reference), hashes(store)
    assert sorted(got) == sorted(want)
    assert [f for f in want if want[f] != got[f]] == []
    # the rerun resumed the training from the checkpoints the kill left
    timings = json.loads((artifact(store, stage) / "manifest.json").read_text())["timings"]
    if stage == "pseudo_label":
        rounds = json.loads((artifact(store, stage) / "rounds.json").read_text())["rounds"]
        if last_round == 1:
            assert timings["round1_resumed_from_step"] > 0
        else:
            assert timings["round1_resumed_from_step"] == rounds[0]["steps"] > 0
            assert timings["round2_resumed_from_step"] > 0
    else:
        assert timings["train_resumed_from_step"] >= 20


def killed_and_resumed(store: Path, tmp_path: Path, stage: str, upstream: tuple, interrupted) -> tuple[Path, Path]:
    """`stage` built on a copy of the session's upstream, killed once `interrupted(trial store)` holds, and run
    again: its artifact and the session's."""
    trial = store_copy(store, tmp_path / "store", upstream)
    proc = start("run", stage, store=trial)
    try:
        wait_for(lambda: interrupted(trial) or proc.poll() is not None, timeout_s=600, poll_s=0.005)
    finally:
        ended = proc.poll() is not None
        if not ended:
            kill_group(proc)
    assert not ended, f"{stage} ended before it was killed: nothing was interrupted"
    graspline("run", stage, store=trial)
    return artifact(trial, stage), artifact(store, stage)


def digest(root: Path) -> dict[str, str]:
    return {p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file() and p.name != "manifest.json" and p.suffix != ".log"}


def test_a_grasp_model_killed_inside_its_diffusion_phase_resumes_to_the_same_bytes(store, tmp_path):
    """Its upstream copied from the session's build; killed once its diffusion phase has checkpointed."""
    folder, reference = killed_and_resumed(store, tmp_path, "grasp_model", ("ingest", *STAGES),
                                           lambda trial: len(checkpoints(trial, "grasp_model", "diffusion")) >= 2)
    assert folder.name == reference.name
    assert digest(folder) == digest(reference)
    timings = json.loads((folder / "manifest.json").read_text())["timings"]
    assert timings["autoencoder_resumed_from_step"] > 0 and timings["diffusion_resumed_from_step"] >= 20


def test_an_execute_killed_between_its_shards_resumes_to_the_same_bytes(store, tmp_path):
    """Its upstream copied from the session's build; killed once two objects' episodes are committed."""
    folder, reference = killed_and_resumed(
        store, tmp_path, "execute", ("ingest", "grasp_model"),
        lambda trial: len(list((trial / "execute").glob(".partial/*/_shards/*/*.safetensors"))) >= 2)
    assert folder.name == reference.name and "resuming" in (folder / "stage.log").read_text()
    assert digest(folder) == digest(reference)
