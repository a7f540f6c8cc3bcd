"""Source strings, and ingest's key for datasets: content and role, never location; a no-op run
re-reads nothing; the MANO model is found through --mano-model or $GRASPLINE_MANO_MODEL."""
import json
import os
import shutil
import subprocess
import sys

import pyarrow.parquet as pq
import pytest

import pipeline.hashing
from schemas import ingest as layout
from stages.ingest.sources import SourceSpec, describe, parse
from tests.helpers import REPO
from tests.importers import fixtures


def test_source_syntax_with_roles_and_defaults():
    assert parse("synthetic") == []
    specs = parse("affordpose:/data/AP+oakink:/data/Oak Ink@unlabelled+ho3d:/x+y/HO3D")
    assert specs == [SourceSpec("affordpose", "/data/AP", "labelled"),
                     SourceSpec("oakink", "/data/Oak Ink", "unlabelled"),
                     SourceSpec("ho3d", "/x+y/HO3D", "unlabelled")]
    assert parse("affordpose:/a@b@unlabelled") == [SourceSpec("affordpose", "/a@b", "unlabelled")]
    assert describe(specs) == "affordpose@labelled+oakink@unlabelled+ho3d@unlabelled"


@pytest.mark.parametrize("source, problem", [
    ("mano:/x", "not <format>:<root>"), ("oakink", "not <format>:<root>"), ("oakink:", "names no dataset root"),
    ("oakink:/x@labelled", "only be unlabelled"), ("grab:/x+grab:/x", "named twice")])
def test_bad_source_strings_say_what_is_wrong(source, problem):
    with pytest.raises(ValueError, match=problem):
        parse(source)


def key(store, source, **params):
    return fixtures.engine(store, source, **params).plan("ingest")


def test_same_dataset_at_two_paths_has_the_same_key_and_content_changes_it(tmp_path):
    a = fixtures.write_oakink(tmp_path / "a" / "OakInk")
    b = tmp_path / "elsewhere" / "copy"
    shutil.copytree(a, b)
    plan_a, plan_b = key(tmp_path / "s", f"oakink:{a}"), key(tmp_path / "s", f"oakink:{b}")
    assert plan_a.key == plan_b.key
    assert str(tmp_path) not in json.dumps(plan_a.components)
    fixtures.dump_pickle(b / "shape/oakink_shape_v2/mug/C90001/0000000001/hand_param.pkl", fixtures.oakink_params(7))
    assert key(tmp_path / "s", f"oakink:{b}").key != plan_a.key
    assert key(tmp_path / "s", f"oakink:{a}@unlabelled").key == plan_a.key    # the default role, spelt out


def test_role_and_mano_model_content_are_in_the_key(tmp_path, monkeypatch):
    root = fixtures.write_affordpose(tmp_path / "AffordPose")
    assert key(tmp_path / "s", f"affordpose:{root}").key != key(tmp_path / "s", f"affordpose:{root}@unlabelled").key
    oak = fixtures.write_oakink(tmp_path / "OakInk")
    before = key(tmp_path / "s", f"oakink:{oak}").key
    monkeypatch.setenv("GRASPLINE_MANO_MODEL", str(fixtures.write_mano(tmp_path / "other" / "MANO_RIGHT.pkl", seed=3)))
    assert key(tmp_path / "s", f"oakink:{oak}").key != before


def test_no_op_run_reads_no_dataset_file(tmp_path, monkeypatch):
    root = fixtures.write_oakink(tmp_path / "OakInk")
    art = fixtures.run_ingest(tmp_path / "store", f"oakink:{root}")
    read = []
    original = pipeline.hashing.sha256_file
    monkeypatch.setattr(pipeline.hashing, "sha256_file", lambda path: read.append(path) or original(path))
    e = fixtures.engine(tmp_path / "store", f"oakink:{root}")
    (outcome,) = e.run(["ingest"], report=lambda line: None)
    assert outcome.event == "up to date" and outcome.key == art.name
    assert read == []
    (root / "shape/oakink_shape_v2/mug/C90001/0000000001/source.txt").touch()   # new mtime, same bytes
    (outcome,) = fixtures.engine(tmp_path / "store", f"oakink:{root}").run(["ingest"], report=lambda line: None)
    assert outcome.event == "up to date" and [p.name for p in read] == ["source.txt"]


def test_two_datasets_in_their_roles_make_one_artifact(tmp_path):
    ap, oak = fixtures.write_affordpose(tmp_path / "AffordPose"), fixtures.write_oakink(tmp_path / "OakInk")
    art = fixtures.run_ingest(tmp_path / "store", f"affordpose:{ap}+oakink:{oak}")
    samples = pq.read_table(art / layout.SAMPLES_TABLE).to_pylist()
    pools = {(s["hand_model"], s["pool"]) for s in samples}
    assert pools == {("graspit16", "labelled"), ("mano", "unlabelled")} and len(samples) == 9
    assert json.loads((art / "metrics.json").read_text())["samples_oakink"] == 4


def cli(*args, env):
    return subprocess.run([sys.executable, "-m", "pipeline.cli", *args], cwd=REPO, env=env, capture_output=True,
                          text=True)


def test_cli_says_plainly_that_the_mano_model_is_missing_and_takes_the_flag(tmp_path, mano_file):
    root = fixtures.write_oakink(tmp_path / "OakInk")
    env = {k: v for k, v in os.environ.items() if k not in ("GRASPLINE_MANO_MODEL", "GRASPLINE_STAGES")}
    args = ("status", "--profile", "tiny", "--store", str(tmp_path / "store"),
            "--param", f"ingest.source=oakink:{root}")
    missing = cli(*args, env=env)
    assert missing.returncode == 1 and "--mano-model" in missing.stderr and "GRASPLINE_MANO_MODEL" in missing.stderr
    assert "Traceback" not in missing.stderr
    given = cli(*args, "--mano-model", str(mano_file), env=env)
    assert given.returncode == 0 and "ingest: missing" in given.stdout, given.stderr
