"""schemas.outputs: what a declaration catches in a staged artifact, each problem naming its file and
column, on tiny tables and arrays written in tmp_path."""
import importlib

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from pipeline.registry import REPO_ROOT
from schemas.outputs import Array, File, Table, arrow_schema, check

COLUMNS = {"sample_id": "string", "row": "int32", "score": "float32"}


def write_table(path, columns: dict, schema=None):
    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.table(columns, schema=schema), path)


def good_table(path):
    write_table(path, {"sample_id": ["a", "b"], "row": [0, 1], "score": [0.5, 1.0]}, arrow_schema(COLUMNS))


def test_an_artifact_that_matches_its_declaration_has_no_problems(tmp_path):
    good_table(tmp_path / "t/table.parquet")
    np.save(tmp_path / "points.npy", np.zeros((2, 4, 3), np.float32))
    (tmp_path / "config.json").write_text("{}")
    outputs = (Table("t/table.parquet", COLUMNS), Array("points.npy", "float32", 3), File("config.json"))
    assert check(tmp_path, outputs) == []


def test_a_missing_file_is_named(tmp_path):
    outputs = (Table("t/table.parquet", COLUMNS), Array("points.npy", "float32", 3), File("model/weights.safetensors"))
    assert check(tmp_path, outputs) == ["t/table.parquet: missing", "points.npy: missing",
                                        "model/weights.safetensors: missing"]


def test_a_missing_optional_file_is_no_problem(tmp_path):
    outputs = (File("previews/sheet.png", optional=True), Table("sealed/latent.parquet", COLUMNS, optional=True))
    assert check(tmp_path, outputs) == []


def test_an_empty_file_is_named(tmp_path):
    (tmp_path / "config.json").write_text("")
    assert check(tmp_path, (File("config.json"),)) == ["config.json: empty"]


def test_a_missing_column_is_named_with_its_file(tmp_path):
    write_table(tmp_path / "table.parquet", {"sample_id": ["a"], "row": pa.array([0], pa.int32())})
    assert check(tmp_path, (Table("table.parquet", COLUMNS),)) == ["table.parquet: column 'score' missing"]


def test_a_mistyped_column_is_named_with_both_types(tmp_path):
    write_table(tmp_path / "table.parquet", {"sample_id": ["a"], "row": [0], "score": pa.array([0.5], pa.float32())})
    assert check(tmp_path, (Table("table.parquet", COLUMNS),)) == [
        "table.parquet: column 'row' has type int64, declared int32"]


def test_an_undeclared_extra_column_is_named(tmp_path):
    schema = arrow_schema({**COLUMNS, "debug": "string"})
    write_table(tmp_path / "table.parquet", {"sample_id": ["a"], "row": [0], "score": [0.5], "debug": ["x"]}, schema)
    assert check(tmp_path, (Table("table.parquet", COLUMNS),)) == ["table.parquet: column 'debug' is not declared"]


def test_columns_may_come_in_any_order(tmp_path):
    schema = arrow_schema({"score": "float32", "sample_id": "string", "row": "int32"})
    write_table(tmp_path / "table.parquet", {"score": [0.5], "sample_id": ["a"], "row": [0]}, schema)
    assert check(tmp_path, (Table("table.parquet", COLUMNS),)) == []


def test_nan_in_a_float_column_is_refused_unless_the_column_allows_it(tmp_path):
    write_table(tmp_path / "table.parquet", {"sample_id": ["a", "b", "c"], "row": [0, 1, 2],
                                             "score": [0.5, float("nan"), float("nan")]}, arrow_schema(COLUMNS))
    assert check(tmp_path, (Table("table.parquet", COLUMNS),)) == [
        "table.parquet: column 'score' holds 2 NaN (not allowed)"]
    assert check(tmp_path, (Table("table.parquet", COLUMNS, nan_allowed=("score",)),)) == []


def test_a_null_is_not_counted_as_nan(tmp_path):
    write_table(tmp_path / "table.parquet", {"sample_id": ["a"], "row": [0], "score": [None]}, arrow_schema(COLUMNS))
    assert check(tmp_path, (Table("table.parquet", COLUMNS),)) == []


def test_an_unreadable_table_is_named(tmp_path):
    (tmp_path / "table.parquet").write_bytes(b"not parquet at all")
    [problem] = check(tmp_path, (Table("table.parquet", COLUMNS),))
    assert problem.startswith("table.parquet: not a readable Parquet file")


def test_an_array_with_the_wrong_dtype_and_rank_is_named_with_both(tmp_path):
    np.save(tmp_path / "points.npy", np.zeros((2, 4), np.float64))
    assert check(tmp_path, (Array("points.npy", "float32", 3),)) == [
        "points.npy: dtype float64, declared float32", "points.npy: rank 2 (shape (2, 4)), declared 3"]


def test_nan_in_an_array_is_refused_unless_allowed(tmp_path):
    np.save(tmp_path / "keypoints.npy", np.array([[0.0, np.nan]], np.float32))
    assert check(tmp_path, (Array("keypoints.npy", "float32", 2),)) == ["keypoints.npy: holds 1 NaN (not allowed)"]
    assert check(tmp_path, (Array("keypoints.npy", "float32", 2, nan_allowed=True),)) == []


def test_an_unreadable_array_is_named(tmp_path):
    (tmp_path / "points.npy").write_bytes(b"\x93NUMPY broken")
    [problem] = check(tmp_path, (Array("points.npy", "float32", 3),))
    assert problem.startswith("points.npy: not a readable .npy array")


def test_a_pattern_that_matches_nothing_is_missing_unless_optional(tmp_path):
    (tmp_path / "samples").mkdir()
    np.save(tmp_path / "samples/keypoints-00000.npy", np.zeros((1, 21, 3), np.float32))
    assert check(tmp_path, (Array("samples/hand_points-*.npy", "float32", 3),)) == [
        "samples/hand_points-*.npy: missing"]
    assert check(tmp_path, (Array("samples/hand_points-*.npy", "float32", 3, optional=True),)) == []


def test_every_file_a_pattern_matches_is_checked_and_named(tmp_path):
    (tmp_path / "samples").mkdir()
    np.save(tmp_path / "samples/hand_points-00000.npy", np.zeros((1, 8, 3), np.float32))
    np.save(tmp_path / "samples/hand_points-00001.npy", np.zeros((1, 8, 3), np.float16))
    assert check(tmp_path, (Array("samples/hand_points-*.npy", "float32", 3),)) == [
        "samples/hand_points-00001.npy: dtype float16, declared float32"]


def test_arrow_schema_keeps_the_column_order_and_refuses_unknown_types():
    schema = arrow_schema({"b": "int16", "a": "string", "c": "bool"})
    assert schema.names == ["b", "a", "c"]
    assert [str(t) for t in schema.types] == ["int16", "string", "bool"]
    with pytest.raises(ValueError, match="unknown column type.*'float'"):
        arrow_schema({"x": "float"})


def test_every_stage_of_the_pipeline_declares_its_outputs():
    for init in sorted((REPO_ROOT / "stages").glob("*/__init__.py")):
        stage = importlib.import_module(f"stages.{init.parent.name}").STAGE
        assert stage.outputs, f"stage {stage.name!r} declares no outputs"
        for entry in stage.outputs:
            if isinstance(entry, Table):
                arrow_schema(entry.columns)   # every column type is one the writers can write
                assert set(entry.nan_allowed) <= set(entry.columns), (stage.name, entry.path)
