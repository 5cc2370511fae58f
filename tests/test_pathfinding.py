"""PRM* path-finding (III-F1): valid plans, right ends, determinism."""

import itertools

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from twin.mapping import LabeledMap
from twin.planning.pathfinding import PRMStarPlanner
from twin.planning.planner import Discs, PlanningWorld, path_length_um

RES = 6.0
RADIUS = 60.0


def make_map(seed: int) -> LabeledMap:
    rng = np.random.default_rng(seed)
    canvas = np.zeros((300, 400), np.uint8)
    canvas[:3, :] = canvas[-3:, :] = canvas[:, :3] = canvas[:, -3:] = 1
    for _ in range(8):
        c = rng.integers(0, (400, 300))
        cv2.circle(canvas, (int(c[0]), int(c[1])), int(rng.integers(10, 35)), 1, -1)
    cv2.rectangle(canvas, (180, 0), (200, 200), 1, -1)  # a wall to go around
    return LabeledMap.from_obstacles(canvas.astype(bool), RES)


def prm(lm: LabeledMap, milestones: int, neighbours: int, seed: int) -> PRMStarPlanner:
    planner = PRMStarPlanner(milestones, neighbours)
    planner.prepare(PlanningWorld(lm.clearance_um, RES, RADIUS), np.random.default_rng(seed))
    return planner


@pytest.fixture(scope="module")
def planner_and_map():
    lm = make_map(7)
    return prm(lm, 800, 12, 1), lm


def is_valid(path, lm, discs, radius, step_um=1.0):
    """The validator: every point at a fine step keeps the clearance, and avoids every disc."""
    for a, b in itertools.pairwise(path):
        n = max(2, int(np.linalg.norm(b - a) / step_um) + 1)
        points = a + (b - a) * np.linspace(0, 1, n)[:, None]
        if np.any(lm.clearance_at(points) < radius - RES):
            return False
        if len(discs.xy_um):
            gaps = np.linalg.norm(points[:, None] - discs.xy_um[None], axis=2)
            if np.any(gaps < discs.radius_um[None] + radius - 1e-6):
                return False
    return True


def free_point(lm, rng):
    free = np.argwhere(lm.clearance_um > RADIUS + 3 * RES)
    return free[rng.integers(len(free))][::-1] * RES + RES / 2


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 100_000))
def test_plans_are_collision_free_and_start_and_end_right(planner_and_map, seed):
    planner, lm = planner_and_map
    rng = np.random.default_rng(seed)
    start, goal = free_point(lm, rng), free_point(lm, rng)
    discs = Discs(rng.uniform((0, 0), lm.size_um, (6, 2)), rng.uniform(10, 40, 6))
    keep = (np.linalg.norm(discs.xy_um - start, axis=1) > discs.radius_um + RADIUS + 5) & (
        np.linalg.norm(discs.xy_um - goal, axis=1) > discs.radius_um + RADIUS + 5)
    discs = Discs(discs.xy_um[keep], discs.radius_um[keep])
    path = planner.plan(start, goal, discs)
    if path is None:
        return
    assert np.allclose(path[0], start) and np.allclose(path[-1], goal)
    assert is_valid(path, lm, discs, RADIUS)


def test_the_wall_is_gone_around(planner_and_map):
    planner, lm = planner_and_map
    start, goal = np.array([900.0, 300.0]), np.array([1500.0, 300.0])
    path = planner.plan(start, goal, Discs.empty())
    assert path is not None and is_valid(path, lm, Discs.empty(), RADIUS)
    assert path[:, 1].max() > 200 * RES  # over the top of the wall
    assert path_length_um(path) > np.linalg.norm(goal - start)


def test_a_goal_inside_an_obstacle_fails():
    lm = make_map(7)
    planner = prm(lm, 300, 10, 0)
    assert planner.plan(np.array([300.0, 300.0]), np.array([190 * RES, 100 * RES]), Discs.empty()) is None


def test_roadmap_depends_only_on_map_and_seed():
    lm = make_map(3)
    first = prm(lm, 300, 10, 5)
    second = prm(lm, 300, 10, 5)
    other = prm(lm, 300, 10, 6)
    assert np.array_equal(first.node_xy, second.node_xy)
    assert np.array_equal(first.edges, second.edges)
    assert not np.array_equal(first.node_xy, other.node_xy)


def test_medial_milestones_lie_on_the_free_space_s_medial_axis():
    """``medial_fraction`` 1: every milestone is drawn in a pixel of the medial axis; 0.5: a
    share of them, the rest uniform."""
    from twin.planning.ompl_space import OmplSpace
    from twin.planning.pathfinding import medial_mask

    lm = make_map(3)
    with OmplSpace(lm.clearance_um, RES, RADIUS) as problem:
        medial = medial_mask(lm.clearance_um, problem.threshold_um)
    shares = []
    for fraction in (1.0, 0.5):
        planner = PRMStarPlanner(300, 10, medial_fraction=fraction)
        planner.prepare(PlanningWorld(lm.clearance_um, RES, RADIUS), np.random.default_rng(5))
        pixels = (planner.node_xy / RES).astype(int)
        shares.append(medial[pixels[:, 1], pixels[:, 0]].mean())
    assert shares[0] == 1.0
    assert 0.3 < shares[1] < 0.9
    assert medial.mean() < 0.1  # so that uniform milestones would rarely land on it


def closest_approach_um(path: np.ndarray, centre: np.ndarray, step_um: float = 1.0) -> float:
    gaps = []
    for a, b in itertools.pairwise(path):
        n = max(2, int(np.linalg.norm(b - a) / step_um) + 1)
        gaps.append(np.linalg.norm(a + (b - a) * np.linspace(0, 1, n)[:, None] - centre, axis=1))
    return float(np.concatenate(gaps).min())


def test_a_path_from_inside_another_oem_s_disc_leaves_it_with_no_closer():
    """An OEM 100 um from another (closer than the 50 um disc plus the 60 um clearance radius),
    its goal straight behind that one: the paper's rule plans as if the other were not there
    (its path may run at it, and the steering then stops the OEM); ``no_closer`` keeps every
    path at least as far from the other as the start is, less the start slack (12 um); a
    disc that is not an OEM (``Discs.oem``) it leaves freely, as the paper's rule does."""
    canvas = np.zeros((300, 400), np.uint8)
    canvas[:3, :] = canvas[-3:, :] = canvas[:, :3] = canvas[:, -3:] = 1
    lm = LabeledMap.from_obstacles(canvas.astype(bool), RES)
    planners = {}
    for rule in ("leave_freely", "no_closer"):
        planners[rule] = PRMStarPlanner(200, 12)  # sparse: the nearest milestones lie beyond
        planners[rule].prepare(PlanningWorld(lm.clearance_um, RES, RADIUS, start_near_oems=rule),
                               np.random.default_rng(3))
    slack_um = 2 * RES  # PlanningWorld's default start_slack_px
    approaches = {rule: [] for rule in planners}
    for angle in np.linspace(0, 2 * np.pi, 12, endpoint=False):
        direction = np.array([np.cos(angle), np.sin(angle)])
        start = np.array([1200.0, 900.0])
        other = start + 100.0 * direction
        goal = start + 500.0 * direction
        oem = Discs(other[None, :], np.array([50.0]), np.array([True]))
        for rule, planner in planners.items():
            path = planner.plan(start, goal, oem)
            assert path is not None, (rule, angle)
            assert np.allclose(path[0], start) and np.allclose(path[-1], goal)
            approaches[rule].append(closest_approach_um(path, other))
        # a wandering cell there instead moves on by itself: no_closer leaves it freely too
        cell = Discs(other[None, :], np.array([50.0]))
        assert np.array_equal(planners["no_closer"].plan(start, goal, cell),
                              planners["leave_freely"].plan(start, goal, cell))
    assert min(approaches["no_closer"]) >= 100.0 - slack_um - 1e-6
    assert min(approaches["leave_freely"]) < 100.0 - slack_um  # it runs at the other OEM


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 30), st.floats(1.0, 300.0))
def test_discs_block_exactly_the_edges_that_testing_every_edge_finds(planner_and_map, seed, count,
                                                                    largest_um):
    """The grid cells of the roadmap's edges and of the discs miss no edge that a disc blocks
    (discs anywhere, on the map's rim and off it too, small and wider than a cell)."""
    from twin.planning.free_space import segments_hit_discs

    planner, _ = planner_and_map
    rng = np.random.default_rng(seed)
    size_um = np.array([400.0, 300.0]) * RES
    discs = Discs(rng.uniform(-0.05, 1.05, (count, 2)) * size_um,
                  rng.uniform(0.0, largest_um, count))
    a, b = planner.node_xy[planner.edges[:, 0]], planner.node_xy[planner.edges[:, 1]]
    expected = segments_hit_discs(a, b, discs.xy_um, discs.radius_um + planner.radius_um)
    assert np.array_equal(planner.blocked_edges(discs), expected)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(0, 40))
def test_the_search_that_tests_edges_as_it_goes_is_a_shortest_path_over_the_open_edges(
        planner_and_map, seed, count):
    """A* tests an edge against the discs only when it would take it: its path uses open
    edges only and is as short as Dijkstra's over the roadmap without the blocked edges (the
    same virtual start and goal)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra

    planner, lm = planner_and_map
    rng = np.random.default_rng(seed)
    size_um = np.array([400.0, 300.0]) * RES
    discs = Discs(rng.uniform(0.0, 1.0, (count, 2)) * size_um, rng.uniform(5.0, 120.0, count))
    start, goal = free_point(lm, rng), free_point(lm, rng)
    start_nodes, start_costs = planner._links(start, discs, is_start=True)
    goal_nodes, goal_costs = planner._links(goal, discs, is_start=False)
    nodes = planner._search(discs, start_nodes, start_costs, goal_nodes, goal_costs, goal)
    # Dijkstra over the open edges, with the start and the goal as nodes n and n + 1
    n = len(planner.node_xy)
    open_ = ~planner.blocked_edges(discs)
    edges, length = planner.edges[open_], planner._edge_length[open_]
    rows = np.concatenate([edges[:, 0], np.full(len(start_nodes), n), goal_nodes])
    cols = np.concatenate([edges[:, 1], start_nodes, np.full(len(goal_nodes), n + 1)])
    graph = coo_matrix((np.concatenate([length, start_costs, goal_costs]), (rows, cols)),
                       shape=(n + 2, n + 2)).tocsr()
    shortest = dijkstra(graph, directed=False, indices=n)[n + 1]
    if len(nodes) == 0:
        assert shortest == np.inf
        return
    assert shortest < np.inf
    edge_of = {tuple(sorted(e)): k for k, e in enumerate(planner.edges.tolist())}
    taken = [edge_of[tuple(sorted(pair))] for pair in zip(nodes[:-1].tolist(), nodes[1:].tolist())]
    assert open_[taken].all()
    assert start_nodes.tolist().count(nodes[0]) and goal_nodes.tolist().count(nodes[-1])
    cost = (start_costs[start_nodes.tolist().index(nodes[0])] + planner._edge_length[taken].sum()
            + goal_costs[goal_nodes.tolist().index(nodes[-1])])
    assert cost == pytest.approx(shortest, rel=1e-12)
