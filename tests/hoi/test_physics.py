import numpy as np
import pybullet as p
import pytest
import trimesh

from hoi.physics import DIRECTIONS, TIME_STEP_S, GraspSimulator, HandShapes

HALF = np.array([0.02, 0.03, 0.04])
CENTRE = np.array([0.03, -0.01, 0.02])  # the object's centre of mass is off its frame's origin


def box_simulator(seconds: float = 1.0) -> GraspSimulator:
    box = trimesh.creation.box(extents=2 * HALF)
    box.apply_translation(CENTRE)
    return GraspSimulator([box], box.center_mass, seconds=seconds)


@pytest.fixture
def simulator():
    sim = box_simulator()
    yield sim
    sim.close()


def boxes(centres, halves) -> HandShapes:
    k = len(centres)
    return HandShapes(np.array(["box"] * k), np.asarray(halves, float), np.tile(np.eye(3), (k, 1, 1)),
                      np.asarray(centres, float))


def cage(gap: float) -> HandShapes:
    """Six slabs, one against each face of the object, `gap` away from it."""
    centres, halves = [], []
    for axis in range(3):
        for sign in (-1, 1):
            half = HALF + 0.005
            half[axis] = 0.005
            centre = CENTRE.copy()
            centre[axis] += sign * (HALF[axis] + gap + 0.005)
            centres.append(centre), halves.append(half)
    return boxes(centres, halves)


def test_the_object_starts_where_the_grasp_saw_it():
    one_step = box_simulator(seconds=TIME_STEP_S)
    far_away = boxes([[1.0, 1.0, 1.0]], [[0.01, 0.01, 0.01]])
    one_step.test(far_away, directions=np.array([[0.0, 0.0, -1.0]]))
    lo, hi = np.array(p.getAABB(one_step.object, physicsClientId=one_step.client))
    one_step.close()
    np.testing.assert_allclose((lo + hi) / 2, CENTRE, atol=5e-4)  # (before the fix: 3.7 cm off)


def test_a_caged_object_is_held_from_all_six_directions(simulator):
    result = simulator.test(cage(gap=0.0))
    assert result.contact_kept.all() and result.held(max_displacement_cm=0.5)
    assert (result.displacement_cm < 0.5).all()


def test_an_unheld_object_falls_freely_and_the_test_gives_up_on_the_first_direction(simulator):
    beside = boxes([CENTRE + [HALF[0] + 0.2, 0.0, 0.0]], [[0.01, 0.01, 0.01]])
    full = simulator.test(beside, directions=DIRECTIONS[:1])
    assert 400 < full.displacement_cm[0] < 490  # ½ g t² = 490 cm after 1 s, less Bullet's default damping
    assert not full.held(2.0)
    early = simulator.test(beside, give_up_cm=2.0)
    assert early.displacement_cm[0] < 10 and np.isnan(early.displacement_cm[1:]).all()
    assert not early.contact_kept.any()
