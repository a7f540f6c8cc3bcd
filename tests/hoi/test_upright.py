"""A user's mesh stood upright: a given up axis is an exact turn, `auto` finds the base of a shape that
clearly rests on it, whatever pose it comes in."""
import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from hoi.objects.upright import TO_Z_UP, upright


def test_a_given_up_axis_turns_that_axis_to_z_and_undoes_an_export_in_that_convention():
    for axis, unit in (("x", [1.0, 0, 0]), ("y", [0, 1.0, 0]), ("z", [0, 0, 1.0])):
        rotation = TO_Z_UP[axis]
        assert np.allclose(rotation @ unit, [0, 0, 1]) and np.isclose(np.linalg.det(rotation), 1)
    box = trimesh.creation.box((0.02, 0.05, 0.12))           # tall along z, as the world stands objects
    y_up = box.vertices @ TO_Z_UP["y"]                        # the same box as a y-up tool would write it
    assert np.ptp(y_up, axis=0).argmax() == 1
    found = upright(y_up, box.faces, "y")
    assert np.allclose(y_up @ found.rotation.T, box.vertices) and np.allclose(found.up, [0, 1, 0])
    assert found.how == "given" and found.probability == 1


def test_auto_stands_a_cone_on_its_base_from_any_pose():
    cone = trimesh.creation.cone(radius=0.05, height=0.04, sections=32)   # its base is by far the likeliest rest
    rng = np.random.default_rng(0)
    for _ in range(5):
        turn = Rotation.random(random_state=rng).as_matrix()
        found = upright(cone.vertices @ turn.T, cone.faces, "auto")
        assert np.degrees(np.arccos(np.clip(found.up @ (turn @ [0, 0, 1.0]), -1, 1))) < 5
        stood = cone.vertices @ turn.T @ found.rotation.T
        assert np.ptp(stood[:, 2]) == pytest.approx(0.04, abs=1e-6)     # height along z again
        assert found.how == "stable pose" and 0.3 < found.probability <= 1   # 32 side facets share the rest


def test_an_unknown_up_axis_is_refused():
    box = trimesh.creation.box((1, 1, 1))
    with pytest.raises(ValueError, match="up must be one of z, y, x, auto, got 'w'"):
        upright(box.vertices, box.faces, "w")
