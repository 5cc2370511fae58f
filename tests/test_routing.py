"""Multi-target routing as a capacitated vehicle-routing problem (OR-Tools), targets.routing."""

import numpy as np

from twin.planning.routing import plan_routes


def _line(oems_x, targets_x, dropoff_x):
    oems, targets = np.asarray(oems_x, float), np.asarray(targets_x, float)
    return (np.abs(oems[:, None] - targets[None, :]), np.abs(targets[:, None] - targets[None, :]),
            np.abs(targets - dropoff_x))


def test_each_oem_collects_the_cluster_beside_it_and_the_nearer_target_first():
    # OEMs at 0 and 100, the drop-off between them: each takes its own two, outer one first
    routes = plan_routes(*_line([0, 100], [10, 20, 80, 90], 50), capacity=2)
    assert routes == [[0, 1], [3, 2]]
    assert routes == plan_routes(*_line([0, 100], [10, 20, 80, 90], 50), capacity=2)


def test_a_route_holds_no_more_targets_than_seats_and_the_costly_one_waits():
    routes = plan_routes(*_line([0], [10, 20, 500], 30), capacity=2)
    assert routes == [[0, 1]]  # the target at 500 is left for later trips


def test_a_target_without_a_path_is_in_no_route():
    start, between, to_dropoff = _line([0, 100], [10, 90, 40], 50)
    start[:, 2] = np.inf
    between[:, 2] = between[2, :] = np.inf
    between[2, 2] = 0
    routes = plan_routes(start, between, to_dropoff, capacity=3)
    assert all(2 not in route for route in routes)
    assert sorted(t for route in routes for t in route) == [0, 1]



def _harvest(targets_xy, capacity=2):
    from twin.events import EventLog
    from twin.task import Box, Harvest

    dropoff, parking = Box(900.0, 900.0, 1000.0, 1000.0), Box(0.0, 900.0, 100.0, 1000.0)
    return Harvest(2, np.asarray(targets_xy, float), dropoff, parking,
                   np.array([[50.0, 950.0], [80.0, 950.0]]), capacity, 10.0, EventLog())


def test_an_oem_follows_its_route_and_its_planned_targets_are_held_for_it():
    from twin.task import TARGET_ASSIGNED, TARGET_FREE, Phase

    harvest = _harvest([[100.0, 0.0], [900.0, 0.0], [110.0, 0.0]])
    harvest.send_to_target(0, 0, 0.0)
    harvest.tasks[0].route = [1]  # as initialisation plans it
    harvest.target_state[1] = TARGET_ASSIGNED
    # the other OEM with room looks for the nearest free target: not OEM 0's next one
    assert harvest.closest_free_target(np.array([900.0, 0.0])) == 2
    harvest.pick_up(0, 1.0)
    harvest.next_after_cargo_change(0, np.array([100.0, 0.0]), 1.0)
    task = harvest.tasks[0]
    assert task.phase is Phase.TO_TARGET and task.target == 1  # its route, not the nearer 2
    # a failure frees what was planned for it
    harvest.tasks[0].route = [2]
    harvest.target_state[2] = TARGET_ASSIGNED
    harvest.fail(0, "unreachable_destination", 2.0)
    assert harvest.target_state[1] == harvest.target_state[2] == TARGET_FREE
