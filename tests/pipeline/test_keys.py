"""Keys are stable across processes and change exactly when what the result depends on changes."""
import json
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

from pipeline import Stage
from pipeline.fingerprint import SourceTree
from pipeline.keys import canonical_json
from pipeline.registry import Dag, load_dag
from pipeline.runner import Engine
from pipeline.store import Store
from tests.helpers import REPO, dag_env


def engine(tmp_path, monkeypatch, profile="tiny", overrides=None, dag=None):
    monkeypatch.setenv("GRASPLINE_STAGES", "tests.pipeline.dagstages")
    return Engine(dag or load_dag(), Store(tmp_path / "store"), profile, overrides or {})


def keys(e, names=None):
    return {n: e.plan(n).key for n in (names or e.dag.stages)}


def test_key_is_the_same_in_another_process_hash_seed_and_cwd(tmp_path):
    script = ("from pipeline.registry import load_dag; from pipeline.runner import Engine; "
              "from pipeline.store import Store;"
              "import json,sys; e = Engine(load_dag(), Store(sys.argv[1]), 'tiny', {'external': {'root': 'tests'}});"
              "print(json.dumps({n: e.plan(n).key for n in e.dag.stages}))")
    outs = []
    for seed, cwd, store in (("1", REPO, tmp_path / "a"), ("999", tmp_path, tmp_path / "b")):
        env = dag_env(PYTHONHASHSEED=seed)
        out = subprocess.run([sys.executable, "-c", script, str(store)], env=env, cwd=cwd,
                             capture_output=True, text=True, check=True).stdout
        outs.append(json.loads(out))
    assert outs[0] == outs[1]


def test_key_components_hold_no_absolute_path(tmp_path, monkeypatch):
    data = tmp_path / "data"
    data.mkdir()
    (data / "x.txt").write_text("x")
    e = engine(tmp_path, monkeypatch, overrides={"external": {"root": str(data)}})
    text = canonical_json([e.plan(n).components for n in e.dag.stages if n != "external"])
    assert str(REPO) not in text and str(tmp_path) not in text
    assert all(not Path(f).is_absolute() for f in e.plan("numbers").components["code"])


def test_param_change_changes_its_stage_and_downstream_only(tmp_path, monkeypatch):
    before = keys(engine(tmp_path, monkeypatch))
    after = keys(engine(tmp_path, monkeypatch, overrides={"numbers": {"n": "25"}}))
    changed = {n for n in before if before[n] != after[n]}
    assert changed == {"numbers", "total"}


def test_int_given_for_float_param_keys_like_the_float(tmp_path, monkeypatch):
    default = keys(engine(tmp_path, monkeypatch), ["total"])
    as_int = keys(engine(tmp_path, monkeypatch, overrides={"total": {"scale": "1"}}), ["total"])
    assert default == as_int


def test_canonical_json_ignores_dict_order_and_rejects_nan():
    assert canonical_json({"b": 1, "a": [1.5, (2, 3)]}) == canonical_json({"a": [1.5, [2, 3]], "b": 1})
    try:
        canonical_json({"x": float("nan")})
    except ValueError:
        return
    raise AssertionError("NaN must not be keyed")


def test_external_input_content_changes_key_but_touch_does_not(tmp_path, monkeypatch):
    data = tmp_path / "data"
    data.mkdir()
    (data / "a.txt").write_text("a")
    over = {"external": {"root": str(data)}}
    k1 = keys(engine(tmp_path, monkeypatch, overrides=over))
    (data / "a.txt").touch()
    k2 = keys(engine(tmp_path, monkeypatch, overrides=over))
    (data / "b.txt").write_text("b")
    k3 = keys(engine(tmp_path, monkeypatch, overrides=over))
    assert k1 == k2
    assert {n for n in k1 if k1[n] != k3[n]} == {"external"}


@dataclass(frozen=True)
class P:
    x: int = 0


def write(root: Path, rel: str, text: str) -> None:
    path = root / rel
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)


def two_stage_tree(root: Path) -> Dag:
    write(root, "pkg/__init__.py", "")
    write(root, "pkg/a.py", "from lib import shared\nfrom . import helper\ndef run(ctx): pass\n")
    write(root, "pkg/helper.py", "X = 1\n")
    write(root, "pkg/b.py", "def run(ctx):\n    import lib.only_b\n")
    write(root, "pkg/unused.py", "")
    write(root, "lib/__init__.py", "")
    write(root, "lib/shared.py", "")
    write(root, "lib/only_b.py", "")
    stages = {"a": Stage("a", P, "pkg.a:run"), "b": Stage("b", P, "pkg.b:run", upstream=("a",)),
              "c": Stage("c", P, "pkg.b:run")}
    return Dag(stages, root / "profiles.toml", root)


def test_code_change_changes_key_of_importers_and_downstream_only(tmp_path, monkeypatch):
    root = tmp_path / "src"
    dag = two_stage_tree(root)
    base = keys(engine(tmp_path, monkeypatch, dag=dag))
    write(root, "pkg/helper.py", "X = 2\n")           # imported by a (relative import)
    after_helper = keys(engine(tmp_path, monkeypatch, dag=dag))
    write(root, "lib/only_b.py", "Y = 1\n")          # imported inside b's function
    after_only_b = keys(engine(tmp_path, monkeypatch, dag=dag))
    write(root, "pkg/unused.py", "Z = 1\n")          # imported by nobody
    after_unused = keys(engine(tmp_path, monkeypatch, dag=dag))
    assert {n for n in base if base[n] != after_helper[n]} == {"a", "b"}
    assert {n for n in base if after_helper[n] != after_only_b[n]} == {"b", "c"}
    assert after_unused == after_only_b


def test_fingerprint_follows_parent_packages_and_skips_the_engine(tmp_path):
    write(tmp_path, "pkg/__init__.py", "import pipeline.cli\n")
    write(tmp_path, "pkg/sub/__init__.py", "")
    write(tmp_path, "pkg/sub/run.py", "from ..sib import thing\n")
    write(tmp_path, "pkg/sib.py", "")
    write(tmp_path, "pipeline/cli.py", "")
    files = set(SourceTree(tmp_path).fingerprint("pkg.sub.run"))
    assert files == {"pkg/__init__.py", "pkg/sub/__init__.py", "pkg/sub/run.py", "pkg/sib.py"}


def test_module_scans_are_cached_by_stat_and_redone_when_a_file_changes(tmp_path, monkeypatch):
    import ast

    write(tmp_path, "pkg/__init__.py", "")
    write(tmp_path, "pkg/run.py", "import numpy\nfrom pkg import helper\n")
    write(tmp_path, "pkg/helper.py", "X = 1\n")
    cache = tmp_path / "modules.json"
    first = SourceTree(tmp_path, cache)
    before = first.fingerprint("pkg.run"), first.libraries("pkg.run")
    first.save()
    parse = ast.parse
    monkeypatch.setattr(ast, "parse", lambda *a, **k: (_ for _ in ()).throw(AssertionError("re-parsed")))
    second = SourceTree(tmp_path, cache)
    assert (second.fingerprint("pkg.run"), second.libraries("pkg.run")) == before and not second.dirty
    monkeypatch.setattr(ast, "parse", parse)
    write(tmp_path, "pkg/helper.py", "X = 22\nimport scipy\n")
    third = SourceTree(tmp_path, cache)
    assert third.fingerprint("pkg.run")["pkg/helper.py"] != before[0]["pkg/helper.py"]
    assert set(third.libraries("pkg.run")) == {"numpy", "scipy"}


def test_installed_versions_of_the_imported_libraries_are_in_the_key(tmp_path, monkeypatch):
    from importlib.metadata import version

    from pipeline import fingerprint

    e = engine(tmp_path, monkeypatch)
    libraries = e.plan("train").components["libraries"]
    assert libraries["torch"] == version("torch") and libraries["numpy"] == version("numpy")
    key = e.plan("train").key
    monkeypatch.setattr(fingerprint._DistributionVersions, "_lookup", lambda self, top: [[top, "9.9"]])
    (tmp_path / "store" / ".cache").mkdir(parents=True, exist_ok=True)
    bumped = engine(tmp_path, monkeypatch)  # no saved cache: the versions are looked up again
    assert bumped.plan("train").key != key
    assert bumped.plan("train").components["libraries"] == dict.fromkeys(libraries, "9.9")
