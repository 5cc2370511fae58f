"""The arithmetic of one DEP step (``physics.dep``), compiled, in numpy's order.

The step was numpy on arrays of a few dozen bodies: some sixty calls of one or two us
each, for a few us of arithmetic. These kernels do the same operations in the same order,
so that every result is bit for bit the numpy expression it replaced (the run hashes of
``tests/test_determinism.py`` hold it): a sum over an array's innermost axis follows numpy's
pairwise summation, a sum over an outer axis runs in index order, elementwise arithmetic is
IEEE's either way. What numpy computes with code of its own stays with numpy: ``np.tanh``
(its SIMD tanh differs from the C library's in the last bit) and the drift flow's matrix
products (BLAS, with fused multiply-adds in an order of its own).
"""

from __future__ import annotations

import math

import numpy as np

from numerics.compiled import cached_njit
from numerics.pairwise import pairwise_sum


@cached_njit()
def trap_geometry(oem_xy: np.ndarray, pattern_xy: np.ndarray, saturation_um: float,
                  delta: np.ndarray, d: np.ndarray, ratio: np.ndarray) -> None:
    """Into ``delta`` (n, k, 2) the offsets from each OEM to each pattern, into ``d`` (n, k) their
    lengths and into ``ratio`` (n, k) d / saturation (arrays that the caller keeps: an array
    returned from compiled code costs more to hand back than these loops take)."""
    n, k = oem_xy.shape[0], pattern_xy.shape[0]
    for i in range(n):
        for j in range(k):
            dx = pattern_xy[j, 0] - oem_xy[i, 0]
            dy = pattern_xy[j, 1] - oem_xy[i, 1]
            delta[i, j, 0] = dx
            delta[i, j, 1] = dy
            d[i, j] = math.sqrt(dx * dx + dy * dy)
            ratio[i, j] = d[i, j] / saturation_um


@cached_njit()
def trap_sums(delta: np.ndarray, d: np.ndarray, tanh_ratio: np.ndarray, oem_theta: np.ndarray,
              pattern_theta: np.ndarray, force_scale_pn: float, torque_scale_pn_um: float,
              capture_radius_um: float, fade_um: float, force_out: np.ndarray,
              torque_out: np.ndarray) -> None:
    """Each OEM's DEP force and torque summed over the patterns, written over ``force_out[:n]`` and
    ``torque_out[:n]`` (``physics.dep`` gives the model)."""
    n, k = d.shape
    torque_terms = np.empty(k)
    for i in range(n):
        fx = 0.0
        fy = 0.0
        for j in range(k):
            fade = min(max((capture_radius_um - d[i, j]) / fade_um, 0.0), 1.0)
            magnitude = force_scale_pn * tanh_ratio[i, j] * fade
            norm = max(d[i, j], 1e-9)
            fx += magnitude * (delta[i, j, 0] / norm)
            fy += magnitude * (delta[i, j, 1] / norm)
            torque_terms[j] = torque_scale_pn_um * math.sin(pattern_theta[j] - oem_theta[i]) * fade
        force_out[i, 0] = fx
        force_out[i, 1] = fy
        torque_out[i] = pairwise_sum(torque_terms)


@cached_njit()
def flow_modes(projected: np.ndarray, angular_rate: np.ndarray, t_s: float, phase: np.ndarray,
               amplitude: np.ndarray, out: np.ndarray) -> None:
    """``cos(k.x + w t + phase) * a`` (n, modes) into ``out`` from ``projected`` = k.x (n, modes)."""
    for i in range(projected.shape[0]):
        for j in range(projected.shape[1]):
            out[i, j] = math.cos(projected[i, j] + angular_rate[j] * t_s + phase[j]) * amplitude[j]


@cached_njit()
def velocity_forces(force: np.ndarray, torque: np.ndarray, xy: np.ndarray,
                    patch_xy: np.ndarray, patch_radius_um: np.ndarray, is_oem: np.ndarray,
                    patch_drag_factor: float, drag: np.ndarray, rot_drag: np.ndarray, flow_x: np.ndarray,
                    flow_y_negated: np.ndarray, noise: np.ndarray, brownian_um_s: np.ndarray,
                    brownian_rad: np.ndarray, step_s: float, mass: np.ndarray,
                    moment: np.ndarray, velocity_now: np.ndarray, omega_now: np.ndarray,
                    row_of_body: np.ndarray, force_col: int, torque_col: int,
                    rows_out: np.ndarray) -> None:
    """The overdamped velocity of every body (forces over drag, an OEM's drag times
    ``patch_drag_factor`` on a patch, plus drift and Brownian terms), written as the force and
    torque rows that reach it within one step."""
    for i in range(force.shape[0]):
        factor = 1.0
        if is_oem[i]:
            for q in range(patch_xy.shape[0]):
                gx = xy[i, 0] - patch_xy[q, 0]
                gy = xy[i, 1] - patch_xy[q, 1]
                if math.sqrt(gx * gx + gy * gy) < patch_radius_um[q]:
                    factor = patch_drag_factor
                    break
        drag_here = drag[i] * factor
        vx = force[i, 0] / drag_here + flow_x[i]
        vy = force[i, 1] / drag_here + -flow_y_negated[i]
        omega = torque[i] / (rot_drag[i] * factor)
        vx += noise[i, 0] * brownian_um_s[i]
        vy += noise[i, 1] * brownian_um_s[i]
        omega += noise[i, 2] * brownian_rad[i] / step_s
        row = row_of_body[i]
        rows_out[row, force_col] = mass[i] * (vx - velocity_now[i, 0]) / step_s
        rows_out[row, force_col + 1] = mass[i] * (vy - velocity_now[i, 1]) / step_s
        rows_out[row, torque_col] = moment[i] * (omega - omega_now[i]) / step_s


@cached_njit()
def pull_state(rows: np.ndarray, row_of_body: np.ndarray, angle_col: int, position_col: int,
               velocity_col: int, omega_col: int, n_oems: int, xy: np.ndarray, theta: np.ndarray,
               velocity: np.ndarray, omega: np.ndarray, travelled_um: np.ndarray) -> None:
    """Bodies' state from pymunk's rows into our arrays (in place), adding each OEM's
    distance moved this step to ``travelled_um``."""
    for i in range(xy.shape[0]):
        row = row_of_body[i]
        x, y = rows[row, position_col], rows[row, position_col + 1]
        if i < n_oems:
            dx = x - xy[i, 0]
            dy = y - xy[i, 1]
            travelled_um[i] += math.sqrt(dx * dx + dy * dy)
        xy[i, 0] = x
        xy[i, 1] = y
        theta[i] = rows[row, angle_col]
        velocity[i, 0] = rows[row, velocity_col]
        velocity[i, 1] = rows[row, velocity_col + 1]
        omega[i] = rows[row, omega_col]
