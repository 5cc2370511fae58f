"""What every single-OEM path must satisfy, checked on its own (the planner-testing kit).

    problems = path_violations(path_um, start_um, goal_um, clearance_um, resolution_um, radius_um)

An empty list: the path starts and ends where asked, and every point of it, sampled at a
step of at most a quarter of the OEM radius, lies on the map with a clearance (the map's
value at that pixel) of at least the OEM radius -- or, for an OEM that starts closer to a
wall than that, of at least its clearance at the start (it may leave a wall, not approach
one).
"""

from __future__ import annotations

import itertools

import numpy as np

_END_TOLERANCE_UM = 1e-6


def path_violations(path_um: np.ndarray | None, start_um: np.ndarray, goal_um: np.ndarray,
                    clearance_um: np.ndarray, resolution_um: float, radius_um: float) -> list[str]:
    """Each broken promise of ``path_um`` (k, 2) in words; a None path breaks none."""
    if path_um is None:
        return []
    path = np.asarray(path_um, float)
    if path.ndim != 2 or path.shape[1] != 2 or len(path) < 2 or not np.isfinite(path).all():
        return [f"a path is a finite (k >= 2, 2) array, got shape {path.shape}"]
    problems = []
    start, goal = np.asarray(start_um, float), np.asarray(goal_um, float)
    if np.hypot(*(path[0] - start)) > _END_TOLERANCE_UM:
        problems.append(f"starts at {path[0].round(3).tolist()}, not at the start {start.tolist()}")
    if np.hypot(*(path[-1] - goal)) > _END_TOLERANCE_UM:
        problems.append(f"ends at {path[-1].round(3).tolist()}, not at the goal {goal.tolist()}")
    rows, cols = clearance_um.shape

    def clearance(points: np.ndarray) -> np.ndarray:
        c = np.floor(points[:, 0] / resolution_um).astype(int)
        r = np.floor(points[:, 1] / resolution_um).astype(int)
        inside = (0 <= r) & (r < rows) & (0 <= c) & (c < cols)
        out = np.full(len(points), -np.inf)
        out[inside] = clearance_um[r[inside], c[inside]]
        return out

    required = min(radius_um, float(clearance(start.reshape(1, 2))[0]))
    step = radius_um / 4.0
    for k, (a, b) in enumerate(itertools.pairwise(path)):
        n = max(1, int(np.ceil(np.hypot(*(b - a)) / step)))
        points = a + np.linspace(0.0, 1.0, n + 1)[:, None] * (b - a)
        here = clearance(points)
        bad = np.nonzero(here < required)[0]
        if len(bad):
            p = points[bad[0]]
            what = "off the map" if here[bad[0]] == -np.inf else f"clearance {here[bad[0]]:.1f} um"
            problems.append(f"segment {k} passes {p.round(2).tolist()} um: {what}, under the "
                            f"{required:.1f} um it needs")
            break
    return problems
