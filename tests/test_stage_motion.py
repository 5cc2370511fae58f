"""Stage motion planning (III-G): navigable lengths and the choice of stage position."""

import numpy as np

from twin.planning.stage_motion import OperatingSpace, navigable_length_um, plan_stage


def test_navigable_length_is_the_prefix_inside_the_box():
    box = np.array([0.0, 0.0, 100.0, 100.0])
    path = np.array([[10.0, 50.0], [90.0, 50.0], [90.0, 150.0], [10.0, 150.0]])
    assert np.isclose(navigable_length_um(path, box), 80.0 + 50.0)
    assert navigable_length_um(path + [200.0, 0.0], box) == 0.0


def test_stage_moves_ahead_of_an_oem_at_the_field_edge():
    space = OperatingSpace(500.0, 300.0)
    path = np.array([[490.0, 0.0], [3000.0, 0.0]])
    target = plan_stage([path], np.array([400.0]), np.array([0.0, 0.0]), space, 5000.0,
                        (-1e6, -1e6, 1e6, 1e6), 24, 0.05, 400.0)
    assert target is not None
    assert navigable_length_um(path, space.box(target)) > 400.0


def test_stage_stays_when_nothing_is_better():
    space = OperatingSpace(500.0, 300.0)
    path = np.array([[0.0, 0.0], [100.0, 0.0]])
    assert plan_stage([path], np.array([400.0]), np.array([0.0, 0.0]), space, 5000.0,
                      (-1e6, -1e6, 1e6, 1e6), 24, 0.05, 400.0) is None


def test_a_stopped_oem_just_outside_the_field_is_served():
    # Its remaining path is short: with nobody moving, a move costs nothing (L1 = L).
    space = OperatingSpace(500.0, 300.0)
    path = np.array([[0.0, 299.0], [0.0, 330.0]])
    target = plan_stage([path], np.array([400.0]), np.array([0.0, 0.0]), space, 5000.0,
                        (-1e6, -1e6, 1e6, 1e6), 24, 0.05, 0.0)
    assert target is not None
    assert np.isclose(navigable_length_um(path, space.box(target)), 31.0)
