"""Kinematics (eqs. 1-2) and steering behaviours (III-H) against their definitions."""

import cv2
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.conftest import Sim, oem_movers, wanderer_movers
from twin.mapping import LabeledMap

RES = 5.0


def open_map(size_px=400):
    obstacles = np.zeros((size_px, size_px), bool)
    obstacles[:2, :] = obstacles[-2:, :] = obstacles[:, :2] = obstacles[:, -2:] = True
    return LabeledMap.from_obstacles(obstacles, RES)


def test_arrival_stops_at_its_destination(strict_numpy):
    lm = open_map()
    m = oem_movers([[300.0, 300.0]], theta=[np.arctan2(1, 2)])
    m.set_path(0, np.array([[300.0, 300.0], [1100.0, 700.0]]))
    sim = Sim(m, lm.clearance_um, RES)
    for _ in range(6000):
        sim.step()
    assert np.linalg.norm(m.pos[0] - [1100.0, 700.0]) < 0.5
    assert np.linalg.norm(m.vel[0]) < 1.0


def test_speed_and_acceleration_never_exceed_their_maxima(strict_numpy):
    lm = open_map()
    a_max, s_max, alpha_max, omega_max = 400.0, 400.0, 4.0, 4.0
    m = oem_movers([[200.0, 200.0]], limits=(a_max, s_max, alpha_max, omega_max))
    m.set_path(0, np.array([[200.0, 200.0], [1800.0, 300.0], [300.0, 1800.0], [1800.0, 1800.0]]))
    sim = Sim(m, lm.clearance_um, RES)
    prev_v, prev_w = m.vel[0].copy(), m.omega[0]
    for _ in range(8000):
        sim.step()
        assert np.linalg.norm(m.vel[0]) <= s_max + 1e-9
        assert np.linalg.norm(m.vel[0] - prev_v) / sim.dt <= a_max * (1 + 1e-9) + 1e-6
        assert abs(m.omega[0]) <= omega_max + 1e-12
        assert abs(m.omega[0] - prev_w) / sim.dt <= alpha_max * (1 + 1e-9) + 1e-9
        prev_v, prev_w = m.vel[0].copy(), m.omega[0]
    assert sim.travelled_um[0] > 3000  # it really went somewhere


def test_rotates_before_moving_from_rest():
    lm = open_map()
    m = oem_movers([[500.0, 500.0]], theta=[0.0], limits=(400.0, 400.0, 4.0, 4.0))
    m.allow_reverse[0] = False
    m.set_path(0, np.array([[500.0, 500.0], [500.0, 1500.0]]))  # straight up: 90 degrees away
    sim = Sim(m, lm.clearance_um, RES)
    sim.step()
    assert np.allclose(m.pos[0], [500.0, 500.0])  # turning first, not moving
    for _ in range(2000):
        sim.step()
    assert abs(m.theta[0] - np.pi / 2) < 0.1
    assert m.pos[0][1] > 600.0


def test_stop_brakes_at_maximum_deceleration_without_reversing():
    lm = open_map()
    m = oem_movers([[1000.0, 1000.0]])
    m.vel[0] = [400.0, 0.0]
    sim = Sim(m, lm.clearance_um, RES)  # no path: Stop
    speeds = []
    for _ in range(600):
        sim.step()
        speeds.append(m.vel[0][0])
    assert speeds[0] == 400.0 - 400.0 * sim.dt
    assert min(speeds) == 0.0 and all(s >= 0 for s in speeds)
    # 400 um/s at 400 um/s^2 stops after one second: the 500th step of 2 ms.
    assert np.argmax(np.asarray(speeds) == 0.0) == 499


def test_wander_keeps_speed_within_limits_and_moves():
    lm = open_map()
    m = wanderer_movers([[1000.0, 1000.0]], [[20.0, 10.0]])
    sim = Sim(m, lm.clearance_um, RES, seed=3)
    for _ in range(5000):
        sim.step()
        assert np.linalg.norm(m.vel[0]) <= 100.0 + 1e-9
    assert sim.travelled_um[0] > 100.0


def random_map(seed, size_px=160):
    rng = np.random.default_rng(seed)
    canvas = np.zeros((size_px, size_px), np.uint8)
    canvas[:2, :] = canvas[-2:, :] = canvas[:, :2] = canvas[:, -2:] = 1
    for _ in range(rng.integers(3, 12)):
        c = rng.integers(0, size_px, 2)
        cv2.circle(canvas, (int(c[0]), int(c[1])), int(rng.integers(4, 20)), 1, -1)
    return LabeledMap.from_obstacles(canvas.astype(bool), RES)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), goal_seed=st.integers(0, 10_000))
def test_obstacle_avoidance_never_enters_an_obstacle(seed, goal_seed):
    lm = random_map(seed)
    rng = np.random.default_rng(goal_seed)
    free = np.argwhere(lm.clearance_um > 40.0)
    if len(free) < 2:
        return
    start = free[rng.integers(len(free))][::-1] * RES + RES / 2
    goal = free[rng.integers(len(free))][::-1] * RES + RES / 2
    radius = 25.0
    m = oem_movers([start], radius=radius, limits=(400.0, 400.0, 4.0, 4.0))
    # A straight path through whatever lies between: only avoidance keeps it out.
    m.set_path(0, np.array([start, goal]))
    sim = Sim(m, lm.clearance_um, RES)
    for _ in range(1500):
        sim.step()
        clearance = float(lm.clearance_at(m.pos[0])[0])
        assert clearance >= radius - 1e-6 or clearance >= float(lm.clearance_at(start)[0]) - RES


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 10_000))
def test_wanderers_never_overlap_each_other(seed):
    lm = open_map(200)
    rng = np.random.default_rng(seed)
    xy = np.array([[300.0 + 120 * (k % 6), 300.0 + 120 * (k // 6)] for k in range(12)])
    semi = rng.uniform(10, 30, (12, 2))
    m = wanderer_movers(xy, semi)
    sim = Sim(m, lm.clearance_um, RES, seed=seed)
    for _ in range(1500):
        sim.step()
    gaps = np.linalg.norm(m.pos[:, None] - m.pos[None], axis=2) + np.eye(12) * 1e9
    assert np.all(gaps >= (m.radius[:, None] + m.radius[None]) - 1e-6)


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 40), st.integers(0, 2**32 - 1), st.floats(50.0, 20000.0),
       st.floats(0.002, 0.5), st.booleans(), st.integers(1, 40))
def test_the_neighbour_grid_finds_exactly_the_neighbours_of_all_pairs(n, seed, spread_um, dt,
                                                                      alike, ticks):
    """The grid's 3 x 3 cells around an object hold every object that its look-ahead can reach,
    also after every object moved for up to the ``ticks`` ticks that the grid serves, at up to
    its top speed, and braked or sped up meanwhile (the stopping distances changed)."""
    from twin.steering import _gather_neighbours, _neighbour_grid

    rng = np.random.default_rng(seed)  # dt up to 0.5 s: a tick's travel as wide as a cell
    pos = rng.uniform(0.0, spread_um, (n, 2))
    size = 1 if alike else n  # alike: one kind at full speed, each reach at the grid's bound
    radius = np.resize(rng.uniform(5.0, 150.0, size), n)
    a_max = np.resize(rng.uniform(50.0, 500.0, size), n)
    s_max = np.resize(rng.uniform(50.0, 500.0, size), n)
    speed = s_max if alike else rng.uniform(0.0, 1.0, n) * s_max
    x0, y0, cell_um, columns, starts, order = _neighbour_grid(dt, pos, radius, a_max, s_max, speed,
                                                              ticks)
    heading = rng.uniform(-np.pi, np.pi, n)
    travel = (s_max if alike else rng.uniform(0.0, 1.0, n) * s_max) * dt * ticks
    now = pos + travel[:, None] * np.c_[np.cos(heading), np.sin(heading)]
    speed_now = s_max if alike else rng.uniform(0.0, 1.0, n) * s_max
    stop_um = speed_now * speed_now / (2.0 * a_max) + speed_now * dt
    neighbours = np.empty(n, np.int64)
    for i in range(n):
        reach_max = s_max[i] ** 2 / (2.0 * a_max[i]) + s_max[i] * dt + 2.0 * radius[i]
        count = _gather_neighbours(i, now[i, 0], now[i, 1], reach_max, now, radius, stop_um, x0,
                                   y0, cell_um, columns, starts, order, neighbours)
        lim = reach_max + radius + stop_um
        offset = np.abs(now - now[i])
        expected = {j for j in range(n) if j != i and offset[j, 0] < lim[j] and offset[j, 1] < lim[j]}
        assert sorted(neighbours[:count].tolist()) == sorted(expected)


def test_the_neighbour_grid_keeps_an_object_that_came_closer_within_the_tick():
    """An object at the far edge of its cell, and another two cells on that came within reach
    during the ticks that the grid serves, at full speed: the grid's cells leave room for
    that travel."""
    from twin.steering import _gather_neighbours, _neighbour_grid

    dt, radius_um, a_max, s_max, ticks = 0.25, 20.0, 100.0, 200.0, 4
    stop_um = s_max**2 / (2 * a_max) + s_max * dt
    reach_um = s_max**2 / (2 * a_max) + s_max * dt + 2 * radius_um
    lim_um = reach_um + radius_um + stop_um  # what the look-ahead test accepts
    travel_um = s_max * dt * ticks
    n = 3
    limits = [np.full(n, v) for v in (radius_um, a_max, s_max, s_max)]  # speeds: s_max
    _, _, cell_um, *_ = _neighbour_grid(dt, np.zeros((n, 2)), *limits, ticks)
    # the grid starts two cells before the leftmost object (index 2, at x = 0)
    x_late = cell_um * (1 - 1e-6)  # object 1: the last micrometre of its cell
    x_early = x_late + lim_um + travel_um / 2  # object 0, which moves toward 1
    pos = np.array([[x_early, 0.0], [x_late, 0.0], [0.0, 0.0]])
    x0, y0, cell_um, columns, starts, order = _neighbour_grid(dt, pos, *limits, ticks)
    now = pos.copy()
    now[0, 0] -= travel_um
    neighbours = np.empty(n, np.int64)
    count = _gather_neighbours(1, now[1, 0], now[1, 1], reach_um, now, limits[0],
                               np.full(n, stop_um), x0, y0, cell_um, columns, starts, order,
                               neighbours)
    assert 0 in neighbours[:count].tolist()


def test_the_neighbour_grid_stays_small_for_objects_spread_far_apart():
    """Small reaches over a wide spread: the table keeps to its budget of cells and still
    finds exactly the neighbours of all pairs."""
    rng = np.random.default_rng(3)
    n, dt = 30, 0.002
    radius, a_max, s_max = np.full(n, 2.0), np.full(n, 100.0), np.full(n, 1.0)
    speed = np.zeros(n)
    square = np.concatenate([rng.uniform(0.0, 1e7, (n - 10, 2)), rng.uniform(0.0, 50.0, (10, 2))])
    line = square * [1.0, 0.0]  # all on one row
    for pos in (square, line):
        _check_all_pairs(pos, radius, a_max, s_max, speed, dt, max_cells=64 * n + 4096)


def _check_all_pairs(pos, radius, a_max, s_max, speed, dt, max_cells):
    from twin.steering import _gather_neighbours, _neighbour_grid

    n = len(pos)
    stop_um = speed * speed / (2.0 * a_max) + speed * dt
    x0, y0, cell_um, columns, starts, order = _neighbour_grid(dt, pos, radius, a_max, s_max, speed, 1)
    assert len(starts) <= max_cells + 1
    neighbours = np.empty(n, np.int64)
    for i in range(n):
        reach_max = s_max[i] ** 2 / (2.0 * a_max[i]) + s_max[i] * dt + 2.0 * radius[i]
        count = _gather_neighbours(i, pos[i, 0], pos[i, 1], reach_max, pos, radius, stop_um, x0,
                                   y0, cell_um, columns, starts, order, neighbours)
        offset = np.abs(pos - pos[i])
        lim = reach_max + radius + stop_um
        expected = {j for j in range(n) if j != i and offset[j, 0] < lim[j] and offset[j, 1] < lim[j]}
        assert sorted(neighbours[:count].tolist()) == sorted(expected)


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 10_000), st.integers(0, 2**32 - 1), st.floats(0.5, 9.0))
def test_an_exact_map_keeps_its_lipschitz_promise(seed, pairs_seed, resolution_um):
    """The clearance that the look-ahead reads at two points on the map differs by at most
    their distance (and a millionth of it) plus the map's slack: pairs within a pixel, across
    a few and across the map, wherever the map lies."""
    from twin.steering import _clearance

    canvas = random_map(seed, size_px=120).obstacles
    lm = LabeledMap.from_obstacles(canvas, resolution_um)
    rng = np.random.default_rng(pairs_seed)
    size_um = np.array(lm.size_um)
    a = rng.uniform(0.0, 1.0, (600, 2)) * size_um
    spans = np.repeat([0.3, 3.0, 200.0], 200)[:, None] * resolution_um
    b = np.clip(a + rng.uniform(-1.0, 1.0, (600, 2)) * spans, 0.0, size_um - 1e-9)
    for p, q in zip(a, b, strict=True):
        gap = abs(_clearance(lm.clearance_um, resolution_um, *p)
                  - _clearance(lm.clearance_um, resolution_um, *q))
        assert gap <= np.hypot(*(p - q)) * (1 + 1e-6) + lm.lipschitz_slack_um


@settings(max_examples=12, deadline=None)
@given(st.integers(0, 10_000), st.integers(0, 2**32 - 1))
def test_the_look_ahead_that_trusts_an_exact_map_answers_as_the_one_that_does_not(seed, placement):
    """OEMs crossing a cluttered map among wanderers: with the map's Lipschitz slack, which
    lets a trace skip its last lookup, every tick leaves every array exactly as without."""
    from twin.registry import Movers

    lm = random_map(seed, size_px=300)
    rng = np.random.default_rng(placement)
    free = np.argwhere(lm.clearance_um > 35.0)[:, ::-1] * RES + RES / 2
    picks = free[rng.choice(len(free), 16, replace=False)]
    semi_axes_um = rng.uniform(5.0, 25.0, (12, 2))
    runs = []
    for slack_um in (lm.lipschitz_slack_um, np.inf):
        m = Movers.build(picks[:4], np.zeros(4), (400.0, 400.0, 4.0, 4.0), 30.0, 60.0, True,
                         picks[4:], np.zeros(12), semi_axes_um, (100.0, 100.0, 0.5, 0.5))
        for k in range(4):  # straight through whatever lies between: avoidance at work
            m.set_path(k, np.array([picks[k], picks[(k + 2) % 4]]))
        runs.append((m, Sim(m, lm.clearance_um, RES, seed=placement % 1000, slack_um=slack_um)))
    (trusting, sim_a), (doubting, sim_b) = runs
    for _ in range(1500):
        sim_a.step()
        sim_b.step()
        for name in ("pos", "theta", "vel", "omega", "acc", "path_node"):
            assert np.array_equal(getattr(trusting, name), getattr(doubting, name)), name
