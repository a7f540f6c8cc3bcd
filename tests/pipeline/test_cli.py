"""The side commands of the CLI (review-simulate, review-simulate-images, ablation, bench): they parse
their options, get the CLI's store, profile and engine, and a user's mistake is one line on stderr.
Real runs on a built tiny store are in tests/e2e (test_pseudo_label.py, test_image_branch.py)."""
import json
import subprocess
import sys
import types

import pytest

import bench
from pipeline.cli import _parser, main
from tests.helpers import REPO


def one_line_error(capsys) -> str:
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("graspline: "), err
    return err


def test_side_commands_keep_every_option():
    p = _parser()
    a = p.parse_args(["review-simulate", "--profile", "tiny", "--store", "s", "--round", "2", "--reviews", "r",
                      "--overwrite"])
    assert (a.profile, a.store, a.round, a.reviews, a.overwrite) == ("tiny", "s", 2, "r", True)
    a = p.parse_args(["review-simulate-images", "--annotators", "6", "--careless-share", "0.5", "--seed", "3",
                      "--out", "v.csv"])
    assert (a.annotators, a.careless_share, a.seed, a.out, a.profile) == (6, 0.5, 3, "v.csv", "default")
    a = p.parse_args(["ablation", "--param", "action_affordance.epochs=1", "--workers", "2"])
    assert (a.param, a.workers) == (["action_affordance.epochs=1"], 2)
    a = p.parse_args(["bench", "engine", "ingest", "--store", "s"])
    assert (a.names, a.store) == (["engine", "ingest"], "s")


@pytest.mark.parametrize("command, stage", [("review-simulate", "pseudo_label"),
                                            ("review-simulate-images", "action_segmentation")])
def test_review_simulation_without_the_stage_built_says_so_on_one_line(tmp_path, capsys, command, stage):
    assert main([command, "--profile", "tiny", "--store", str(tmp_path)]) == 1
    err = one_line_error(capsys)
    assert f"no {stage} artifact for profile 'tiny'; run `graspline run {stage} --profile tiny` first" in err
    assert list(tmp_path.iterdir()) == []


def test_ablation_builds_with_the_cli_engine_and_overrides(tmp_path, monkeypatch):
    from stages.action_affordance import ablation

    seen = {}

    def fake(make_engine, overrides):
        engine = make_engine({**overrides, "action_affordance": {"pathways": "2"}})
        seen.update(store=engine.store.root, profile=engine.profile, workers=engine.workers,
                    overrides=overrides, engine_overrides=engine.overrides)

    monkeypatch.setattr(ablation, "ablation", fake)
    assert main(["ablation", "--profile", "tiny", "--store", str(tmp_path), "--workers", "2",
                 "--param", "crowd_scores.seed=3"]) == 0
    assert seen == {"store": tmp_path, "profile": "tiny", "workers": 2, "overrides": {"crowd_scores": {"seed": "3"}},
                    "engine_overrides": {"crowd_scores": {"seed": "3"}, "action_affordance": {"pathways": "2"}}}


def test_ablation_with_a_malformed_param_says_so_on_one_line(tmp_path, capsys):
    assert main(["ablation", "--store", str(tmp_path), "--param", "pathways=2"]) == 1
    assert "--param 'pathways=2': expected STAGE.FIELD=VALUE" in one_line_error(capsys)


def test_bench_checks_every_name_before_running_any(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(bench, "RESULTS", tmp_path / "results")
    monkeypatch.setenv("GRASPLINE_STORE", str(tmp_path / "store"))  # the command sets it
    assert main(["bench", "engine", "nope"]) == 1
    assert "unknown benchmark(s) 'nope'; known: engine," in one_line_error(capsys)
    assert not (tmp_path / "results").exists()


def test_bench_runs_the_named_benchmark_with_the_cli_store(tmp_path, monkeypatch):
    seen = {}

    def run():
        import os

        seen["store"] = os.environ["GRASPLINE_STORE"]
        return {"rate": 1.5}

    monkeypatch.setitem(sys.modules, "bench.fake", types.SimpleNamespace(run=run))
    monkeypatch.setattr(bench, "BENCHMARKS", (*bench.BENCHMARKS, "fake"))
    monkeypatch.setattr(bench, "RESULTS", tmp_path / "results")
    monkeypatch.setenv("GRASPLINE_STORE", "elsewhere")
    assert main(["bench", "fake", "--store", str(tmp_path / "store")]) == 0
    assert seen["store"] == str((tmp_path / "store").resolve())
    result = json.loads((tmp_path / "results" / "fake.json").read_text())
    assert result["rate"] == 1.5 and "machine" in result and "date" in result


def test_bench_help_names_every_benchmark(capsys):
    with pytest.raises(SystemExit):
        main(["bench", "--help"])
    help_text = capsys.readouterr().out
    assert all(name in help_text for name in bench.BENCHMARKS)


def test_cli_start_imports_no_stage_or_benchmark_code():
    code = ("import sys, pipeline.cli; print(sorted(m for m in sys.modules "
            "if m.split('.')[0] in ('stages', 'bench', 'torch', 'numpy')))")
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_path_names_only_a_built_artifact_of_the_current_code(tmp_path, capsys):
    assert main(["path", "nope", "--profile", "tiny", "--store", str(tmp_path)]) == 1
    assert "unknown stage 'nope'; known: ingest," in one_line_error(capsys)
    assert main(["path", "report", "--profile", "tiny", "--store", str(tmp_path)]) == 1
    assert "report is not built for the current code and profile 'tiny'" in one_line_error(capsys)
