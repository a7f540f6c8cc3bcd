"""`graspline grasp`'s input checks: each bad input is refused with the file and the reason, and nothing
is written; a mesh that is not watertight is still read, and says how it was handled."""
import numpy as np
import pytest
import trimesh

from pipeline.store import Store
from schemas.errors import UsageError
from stages.grasp_model.user import grasp, read_mesh


def can(path, scale: float = 1.0):
    mesh = trimesh.creation.cylinder(0.04, 0.12)
    mesh.apply_scale(scale)
    mesh.export(path)
    return path


def refused(tmp_path, match: str, mesh=None, instruction="Hold the can.", **kwargs):
    out = tmp_path / "out"
    with pytest.raises(UsageError, match=match):
        grasp(Store(tmp_path / "store"), "tiny", mesh or can(tmp_path / "can.obj"), instruction, 4, out, **kwargs)
    assert not out.exists() and not list(tmp_path.glob(".out-*"))


def test_a_missing_file_is_refused_by_name(tmp_path):
    with pytest.raises(UsageError, match="no such file"):
        read_mesh(tmp_path / "nowhere.obj", "z", 1.0, 256)


def test_an_unreadable_file_is_refused_with_the_reason(tmp_path):
    bad = tmp_path / "bad.ply"
    bad.write_bytes(b"ply\nformat nonsense\n\x00\x01\x02")
    with pytest.raises(UsageError, match=r"bad\.ply: cannot read it as a mesh"):
        read_mesh(bad, "z", 1.0, 256)


def test_an_empty_mesh_is_refused(tmp_path):
    empty = tmp_path / "empty.obj"
    empty.write_text("# nothing here\n")
    with pytest.raises(UsageError, match=r"empty\.obj: .*empty"):
        read_mesh(empty, "z", 1.0, 256)


def test_a_mesh_in_millimetres_is_refused_and_scale_is_offered(tmp_path):
    path = can(tmp_path / "can_mm.stl", scale=1000)
    with pytest.raises(UsageError, match=r"can_mm\.stl: .*--scale 0\.001"):
        read_mesh(path, "z", 1.0, 256)
    scaled = read_mesh(path, "z", 0.001, 256)
    assert np.ptp(scaled.points, axis=0).max() == pytest.approx(0.12, abs=0.005)


def test_nan_vertices_are_refused(tmp_path):
    path = tmp_path / "nan.obj"
    path.write_text("v 0 0 0\nv 1 0 0\nv nan 1 0\nf 1 2 3\n")
    with pytest.raises(UsageError, match=r"nan\.obj: 1 vertices are NaN"):
        read_mesh(path, "z", 1.0, 256)


def test_an_empty_instruction_is_refused_before_anything_is_read(tmp_path):
    refused(tmp_path, "instruction is empty", instruction="   ")


def test_missing_models_name_the_make_target(tmp_path):
    refused(tmp_path, r"make grasp-model PROFILE=tiny")


def test_a_mesh_that_is_not_watertight_is_read_and_says_how(tmp_path):
    mesh = trimesh.creation.cylinder(0.04, 0.12)
    mesh.update_faces(np.arange(len(mesh.faces)) != 0)        # a hole
    path = tmp_path / "open.obj"
    mesh.export(path)
    user = read_mesh(path, "z", 1.0, 256)
    assert "watertight" in user.how and user.points.shape == (256, 3)
    assert np.allclose((user.points.min(0) + user.points.max(0)) / 2, 0, atol=0.01)   # centred as ingest centres


def test_up_turns_a_y_up_mesh_upright(tmp_path):
    mesh = trimesh.creation.cylinder(0.02, 0.2)                    # tall along z
    mesh.apply_transform(trimesh.transformations.rotation_matrix(-np.pi / 2, [1, 0, 0]))   # now tall along y
    path = tmp_path / "yup.obj"
    mesh.export(path)
    user = read_mesh(path, "y", 1.0, 256)
    extent = np.ptp(user.points, axis=0)
    assert extent[2] > 0.19 and extent[1] < 0.05
