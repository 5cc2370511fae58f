"""The grid oracle and the MovingAI formats, on maps that the tests write themselves."""

from __future__ import annotations

import heapq
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from twin.planning.grid_paths import GridGraph
from twin.testing.movingai import (
    BenchmarkFileError,
    Query,
    read_map,
    read_scen,
    write_map,
    write_scen,
)


def _reference_length(free: np.ndarray, start: tuple[int, int], goal: tuple[int, int]) -> float:
    """Textbook Dijkstra, 8-connected, no corner cutting: what the oracle must agree with."""
    rows, cols = free.shape
    best = {start: 0.0}
    queue = [(0.0, start)]
    while queue:
        d, (r, c) = heapq.heappop(queue)
        if (r, c) == goal:
            return d
        if d > best[(r, c)]:
            continue
        for dr in (-1, 0, 1):
            for dc in (-1, 0, 1):
                nr, nc = r + dr, c + dc
                if (dr, dc) == (0, 0) or not (0 <= nr < rows and 0 <= nc < cols) or not free[nr, nc]:
                    continue
                if dr and dc and not (free[r + dr, c] and free[r, c + dc]):
                    continue
                nd = d + (math.sqrt(2.0) if dr and dc else 1.0)
                if nd < best.get((nr, nc), math.inf):
                    best[(nr, nc)] = nd
                    heapq.heappush(queue, (nd, (nr, nc)))
    return math.inf


@st.composite
def grids(draw: st.DrawFn) -> tuple[np.ndarray, tuple[int, int], tuple[int, int]]:
    rows, cols = draw(st.integers(2, 14)), draw(st.integers(2, 14))
    density = draw(st.floats(0.0, 0.45))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    free = rng.uniform(size=(rows, cols)) >= density
    cells = [(int(r), int(c)) for r, c in np.argwhere(free)]
    if not cells:
        free[0, 0] = True
        cells = [(0, 0)]
    start = draw(st.sampled_from(cells))
    goal = draw(st.sampled_from(cells))
    return free, start, goal


@settings(max_examples=200, deadline=None)
@given(grids())
def test_the_oracle_finds_the_octile_shortest_path_without_cutting_corners(case) -> None:
    free, start, goal = case
    path = GridGraph(free).shortest(start, goal)
    expected = _reference_length(free, start, goal)
    if not math.isfinite(expected):
        assert path is None
        return
    assert path is not None and abs(path.length - expected) < 1e-9
    cells = path.cells
    assert tuple(cells[0]) == start and tuple(cells[-1]) == goal
    assert free[cells[:, 0], cells[:, 1]].all()
    steps = np.diff(cells, axis=0)
    assert (np.abs(steps).max(axis=1) == 1).all() if len(steps) else True
    for (r, c), (dr, dc) in zip(cells[:-1], steps):
        if dr and dc:
            assert free[r + dr, c] and free[r, c + dc]  # no corner cut
    assert abs(sum(math.sqrt(2.0) if dr and dc else 1.0 for dr, dc in steps) - path.length) < 1e-9


def test_a_blocked_end_has_no_path_and_a_cell_off_the_grid_is_an_error() -> None:
    free = np.ones((4, 4), bool)
    free[2, 2] = False
    graph = GridGraph(free)
    assert graph.shortest((0, 0), (2, 2)) is None
    with pytest.raises(ValueError, match="outside the 4 x 4 grid"):
        graph.shortest((0, 0), (4, 0))


def test_maps_and_scenarios_round_trip_and_their_optima_are_the_oracles(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    free = rng.uniform(size=(40, 60)) >= 0.25
    write_map(tmp_path / "bench.map", free)
    assert (read_map(tmp_path / "bench.map") == free).all()
    graph = GridGraph(free)
    cells = np.argwhere(free)
    queries = []
    for k in range(30):
        (r0, c0), (r1, c1) = cells[rng.integers(len(cells), size=2)]
        path = graph.shortest((r0, c0), (r1, c1))
        if path is not None:
            queries.append(Query(k // 10, "bench.map", 60, 40, (int(c0), int(r0)), (int(c1), int(r1)),
                                 path.length))
    write_scen(tmp_path / "bench.scen", queries)
    again = read_scen(tmp_path / "bench.scen")
    assert len(again) == len(queries) > 20
    for q in again:
        assert abs(graph.shortest(q.start_rc, q.goal_rc).length - q.optimal_length) < 1e-6


@pytest.mark.parametrize(("text", "says"), [
    ("type octile\nheight 2\nwidth 2\nmap\n..\n.\n", "line 6: 1 columns, the header says 2"),
    ("type octile\nheight 3\nwidth 2\nmap\n..\n..\n", "2 rows, the header says 3"),
    ("type octile\nheight 1\nwidth 2\nmap\n.x\n", "unknown terrain 'x'"),
    ("type hex\nheight 1\nwidth 1\nmap\n.\n", "not a MovingAI map"),
])
def test_a_bad_map_is_one_line_naming_what_is_wrong(tmp_path: Path, text: str, says: str) -> None:
    (tmp_path / "bad.map").write_text(text)
    with pytest.raises(BenchmarkFileError, match=says):
        read_map(tmp_path / "bad.map")


def test_water_and_trees_block_swamps_do_not(tmp_path: Path) -> None:
    (tmp_path / "terrain.map").write_text("type octile\nheight 1\nwidth 6\nmap\n.GSWT@\n")
    assert read_map(tmp_path / "terrain.map").tolist() == [[True, True, True, False, False, False]]
