"""The object registry: OEM light patterns and virtual moving obstacles as movable objects.

Rows ``0 .. n_oems-1`` are the OEMs' light patterns (in the paper's
simulation an OEM is where its pattern is); the rest are virtual moving
obstacles (cells and debris). Arrays are what the kinematics kernel reads.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from numerics.compiled import cached_njit
from numerics.pairwise import pairwise_sum
from twin.steering import KIND_OEM, KIND_WANDERER

MAX_PATH_NODES = 128
WANDER_BLOCK_TICKS = 2048


@dataclass
class Movers:
    pos: np.ndarray
    theta: np.ndarray
    vel: np.ndarray
    omega: np.ndarray
    acc: np.ndarray
    a_max: np.ndarray
    s_max: np.ndarray
    alpha_max: np.ndarray
    omega_max: np.ndarray
    radius: np.ndarray  # avoidance footprint: half the object's largest dimension
    kind: np.ndarray
    enabled: np.ndarray
    bounded: np.ndarray
    allow_reverse: np.ndarray
    paths: np.ndarray  # (n, MAX_PATH_NODES, 2), OEM rows only used
    path_len: np.ndarray
    path_node: np.ndarray
    path_radius: np.ndarray
    semi_axes_um: np.ndarray  # (n, 2) drawn shape (ellipse semi-axes)
    n_oems: int

    @staticmethod
    def build(oem_xy: np.ndarray, oem_theta: np.ndarray, oem_limits: tuple[float, float, float, float],
              oem_radius_um: float, oem_path_radius_um: float, oem_reverse: bool,
              obstacle_xy: np.ndarray, obstacle_theta: np.ndarray,
              obstacle_semi_axes_um: np.ndarray,
              obstacle_limits: tuple[float, float, float, float]) -> Movers:
        """Limits are (a+ um/s^2, s+ um/s, a_theta+ rad/s^2, s_theta+ rad/s)."""
        n_oems, n_obstacles = len(oem_xy), len(obstacle_xy)
        n = n_oems + n_obstacles

        def per_row(oem_value: float, obstacle_value: float) -> np.ndarray:
            return np.concatenate([np.full(n_oems, oem_value, float),
                                   np.full(n_obstacles, obstacle_value, float)])

        semi_axes = np.concatenate([np.full((n_oems, 2), oem_radius_um),
                                    np.asarray(obstacle_semi_axes_um, float).reshape(-1, 2)])
        return Movers(
            pos=np.concatenate([oem_xy, obstacle_xy]).astype(float).reshape(n, 2),
            theta=np.concatenate([oem_theta, obstacle_theta]).astype(float),
            vel=np.zeros((n, 2)), omega=np.zeros(n), acc=np.zeros((n, 2)),
            a_max=per_row(oem_limits[0], obstacle_limits[0]),
            s_max=per_row(oem_limits[1], obstacle_limits[1]),
            alpha_max=per_row(oem_limits[2], obstacle_limits[2]),
            omega_max=per_row(oem_limits[3], obstacle_limits[3]),
            radius=semi_axes.max(axis=1),
            kind=np.concatenate([np.full(n_oems, KIND_OEM), np.full(n_obstacles, KIND_WANDERER)]
                                ).astype(np.int64),
            enabled=np.ones(n, bool),
            bounded=np.concatenate([np.ones(n_oems, bool), np.zeros(n_obstacles, bool)]),
            allow_reverse=np.concatenate([np.full(n_oems, oem_reverse), np.ones(n_obstacles, bool)]),
            paths=np.zeros((n, MAX_PATH_NODES, 2)),
            path_len=np.zeros(n, np.int64), path_node=np.zeros(n, np.int64),
            path_radius=per_row(oem_path_radius_um, 0.0),
            semi_axes_um=semi_axes, n_oems=n_oems,
        )

    def set_path(self, oem: int, path: np.ndarray | None) -> None:
        if path is None or len(path) == 0:
            self.path_len[oem] = 0
        else:
            nodes = path[:MAX_PATH_NODES]
            self.paths[oem, : len(nodes)] = nodes
            self.path_len[oem] = len(nodes)
        self.path_node[oem] = 0

    def path_of(self, oem: int) -> np.ndarray | None:
        m = int(self.path_len[oem])
        if m == 0:
            return None
        # The part still ahead: from the pattern through the current node onward.
        ahead = self.paths[oem, int(self.path_node[oem]):m]
        return np.vstack([self.pos[oem], ahead])

    def remaining_um(self, oem: int) -> float:
        """The length (um) of :meth:`path_of`, bit for bit what ``path_length_um`` gives for
        it (inf without a path), without building the polyline: the task module asks for each
        OEM at 8 Hz."""
        m = int(self.path_len[oem])
        if m == 0:
            return math.inf
        return _polyline_length_um(self.pos[oem], self.paths[oem], int(self.path_node[oem]), m)


@cached_njit(nogil=True)
def _polyline_length_um(start: np.ndarray, nodes: np.ndarray, first: int, end: int) -> float:
    """Length of start, nodes[first], ..., nodes[end - 1], rounded as numpy's
    ``sum(norm(diff(points), axis=1))`` rounds it (each segment sqrt(dx^2 + dy^2), the
    segments summed pairwise)."""
    segments = np.empty(end - first)
    ax, ay = start[0], start[1]
    for q in range(end - first):
        bx, by = nodes[first + q, 0], nodes[first + q, 1]
        dx, dy = bx - ax, by - ay
        segments[q] = math.sqrt(dx * dx + dy * dy)
        ax, ay = bx, by
    return pairwise_sum(segments)


class WanderDraws:
    """Uniform(-1, 1) triples per moving obstacle and tick, from one generator per obstacle."""

    def __init__(self, generators: list[np.random.Generator], n_rows: int, first_row: int) -> None:
        self._generators = generators
        self._first = first_row
        self.block = np.zeros((n_rows, WANDER_BLOCK_TICKS, 3))
        self.index = WANDER_BLOCK_TICKS

    def take(self, count: int) -> tuple[int, int]:
        """(index in ``block`` of the next tick's draws, how many consecutive ticks from there,
        at most ``count``, the block still holds); refills a spent block first."""
        if self.index >= WANDER_BLOCK_TICKS:
            rows = self.block[self._first:self._first + len(self._generators)]
            for k, generator in enumerate(self._generators):
                generator.random(out=rows[k])
            # uniform(-1.0, 1.0) computes -1 + 2 d for each double d that random() draws, one
            # C call a double: the same bits from a filled block and two passes over it
            np.multiply(rows, 2.0, out=rows)
            np.subtract(rows, 1.0, out=rows)
            self.index = 0
        first = self.index
        taken = min(count, WANDER_BLOCK_TICKS - first)
        self.index += taken
        return first, taken
