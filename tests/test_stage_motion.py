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


def test_an_oem_that_waited_too_long_is_served_however_far_the_stage_must_go():
    # Nine OEMs travel inside the field at full speed; a tenth waits 20 mm away with a short
    # path. Moving costs the nine's travel (L1 = L - 2 S0 dt < 0), so the paper's planner stays;
    # with serve_first (stage.max_wait_s exceeded) the stage goes to the tenth all the same.
    space = OperatingSpace(1500.0, 850.0)
    busy = [np.array([[x, 0.0], [x, 600.0]]) for x in np.linspace(-1200.0, 1200.0, 9)]
    far = np.array([[20000.0, 0.0], [20000.0, 300.0]])
    paths, speeds = [*busy, far], np.full(10, 400.0)
    args = (np.array([0.0, 0.0]), space, 5000.0, (-1e6, -1e6, 1e6, 1e6), 24, 0.05, 3600.0)
    assert plan_stage(paths, speeds, *args) is None
    target = plan_stage(paths, speeds, *args, serve_first=9)
    assert target is not None and navigable_length_um(far, space.box(target)) > 0


def test_a_served_oem_is_held_in_the_field_until_released():
    # The stage serves a lone OEM (its short path inside the field); nine OEMs wait at 20 mm.
    # Free to choose, the planner leaves for the nine; holding the lone one, it stays or moves
    # only to a field that still serves it.
    space = OperatingSpace(1500.0, 850.0)
    lone = np.array([[0.0, 0.0], [0.0, 300.0]])
    crowd = [np.array([[20000.0 + x, 0.0], [20000.0 + x, 600.0]])
             for x in np.linspace(-1200.0, 1200.0, 9)]
    paths, speeds = [lone, *crowd], np.full(10, 400.0)
    args = (np.array([0.0, 0.0]), space, 5000.0, (-1e6, -1e6, 1e6, 1e6), 24, 0.05, 0.0)
    left = plan_stage(paths, speeds, *args)
    assert left is not None and navigable_length_um(lone, space.box(left)) == 0
    assert plan_stage(paths, speeds, *args, serve_first=0) is not None  # served: released
    held = plan_stage(paths, speeds, *args, serve_first=0, hold=True)
    assert held is None or navigable_length_um(lone, space.box(held)) > 0
