"""Kinematics and steering behaviours of movable objects (paper III-H).

A movable object holds the paper's ten elements: position p_o, orientation
theta_o, acceleration a_t,o and velocity s_t,o, angular acceleration and
velocity, their four maxima, and its last update time (the tick). Units: um,
s, rad.

Reading of eqs. (1) and (2): their ``max(|x|, x+)`` clamps a magnitude to its
maximum, and the halves are a trapezoidal (mean-velocity) Euler step:

    a   = clamp(a_d, a+)                s_1 = clamp(s_0 + a dt, s+)
    p_1 = p_0 + (s_0 + s_1) / 2 * dt      (eq. 1; eq. 2 likewise for theta)

The steering "desired minus current" gain (Seek, Arrival, Stop) is taken as
1/dt: the acceleration that would reach the desired velocity in one step,
clamped to a+. The paper's gain a+ saturates the same way on every step but
the last, where it chatters; 1/dt lands exactly.

Obstacle-avoidance (III-H2) checks the minimal navigable space ahead (a
rectangle as wide as the object, as long as its stopping distance r_o-a) as a
swept disc (capsule) on the clearance map of the labeled map M plus the
moving objects; when blocked it scans at one-degree steps, nearest direction
first, and combines Seek toward the free direction with Stop, or stops.
Since the look-ahead always covers the stopping distance, an object that
starts in free space never enters a static obstacle.

All loops over objects run in one numba kernel per tick: this is the 500 Hz
hot loop of the simulation. It compiles with numpy's error model: a float
division by zero gives inf rather than raising, and every divisor here is
positive by the scenario's schema or guarded, so the zero test that Python's
model adds to each division was dead weight (a tenth of the tick).
"""

from __future__ import annotations

import math

import numpy as np

from numerics.compiled import cached_njit

KIND_OEM = 0
KIND_WANDERER = 1
ROTATE_FIRST_TOLERANCE_RAD = 0.05
# Ticks that one neighbour grid serves: its cells widen by as many ticks' travel (a few um at
# most at the scenarios' speeds, against cells of a hundred or more)
GRID_TICKS = 32


@cached_njit(nogil=True, error_model="numpy")
def _wrap(angle: float) -> float:
    shifted = angle + math.pi
    if 0.0 <= shifted < 2.0 * math.pi:  # the usual case; exactly what % gives, without fmod
        return shifted - math.pi
    return shifted % (2.0 * math.pi) - math.pi


@cached_njit(nogil=True, error_model="numpy")
def _clearance(clear_map: np.ndarray, res: float, x: float, y: float) -> float:
    col = int(math.floor(x / res))
    row = int(math.floor(y / res))
    if row < 0 or col < 0 or row >= clear_map.shape[0] or col >= clear_map.shape[1]:
        return 0.0
    # Nearest-pixel lookup is off by at most half a pixel diagonal: subtract a pixel.
    return clear_map[row, col] - res


@cached_njit(nogil=True, error_model="numpy")
def _surely_on_map(clear_map: np.ndarray, res: float, x: float, y: float) -> bool:
    """True only if :func:`_clearance` reads (x, y) from the map (a pixel's margin inside, so
    that no rounding of x / res can take it off)."""
    return (0.0 <= x <= (clear_map.shape[1] - 1) * res
            and 0.0 <= y <= (clear_map.shape[0] - 1) * res)


@cached_njit(nogil=True, error_model="numpy")
def static_capsule_clear(clear_map: np.ndarray, res: float, slack_um: float, px: float, py: float,
                         dx: float, dy: float, length: float, radius: float) -> bool:
    """True if a disc of ``radius`` swept from p along unit d for ``length`` stays in free space.

    Sphere tracing on the clearance map: clearance is 1-Lipschitz, so a step of
    (clearance - radius) cannot skip an obstacle. An object already closer than
    ``radius`` may move as long as it gets no closer. ``slack_um``: the map's promise that
    the clearance that it gives at two points differs by at most their distance (and a
    millionth of it) plus this (:attr:`twin.mapping.LabeledMap.lipschitz_slack_um`; inf:
    none). With a promise, a trace whose clearance already covers the rest of the way and
    the slack stops there: the last lookup, which it skips, could only have found the way
    clear (the same answer, sooner).
    """
    c = _clearance(clear_map, res, px, py)
    r = min(radius, c)
    t = 0.0
    step_min = 0.5 * res
    while True:  # c: the clearance at p + t d (at t = 0, p itself: one lookup for both)
        if c < r:
            return False
        if t >= length:
            return True
        if (c - r >= (length - t) * (1.0 + 1e-6) + slack_um
                and _surely_on_map(clear_map, res, px + length * dx, py + length * dy)):
            return True
        t = min(length, t + max(c - r, step_min))
        c = _clearance(clear_map, res, px + t * dx, py + t * dy)


@cached_njit(nogil=True, error_model="numpy")
def _dynamic_capsule_clear(i: int, pos: np.ndarray, radius: np.ndarray, stop_um: np.ndarray,
                           neighbours: np.ndarray, n_neighbours: int, dx: float, dy: float,
                           length: float) -> bool:
    px, py = pos[i, 0], pos[i, 1]
    for k in range(n_neighbours):
        j = neighbours[k]
        ox, oy = pos[j, 0] - px, pos[j, 1] - py
        # The other may keep coming for its own stopping distance: if both brake, they
        # stop apart.
        reach = radius[i] + radius[j] + stop_um[j]
        along = ox * dx + oy * dy
        if ox * ox + oy * oy < reach * reach:
            if along > 0.0:  # already within reach: only moving away is allowed
                return False
            continue
        t = min(max(along, 0.0), length)
        ex, ey = ox - t * dx, oy - t * dy
        if ex * ex + ey * ey < reach * reach:
            return False
    return True


@cached_njit(nogil=True, error_model="numpy")
def _inside_box(box: np.ndarray, x: float, y: float) -> bool:
    return box[0] <= x <= box[2] and box[1] <= y <= box[3]


@cached_njit(nogil=True, error_model="numpy")
def _clamp2(x: float, y: float, limit: float) -> tuple[float, float]:
    norm = math.hypot(x, y)
    if norm > limit and norm > 0.0:
        return x * limit / norm, y * limit / norm
    return x, y


@cached_njit(nogil=True, error_model="numpy")
def _clamp2_norm(x: float, y: float, limit: float) -> tuple[float, float, float]:
    """:func:`_clamp2` and the hypot of what it returns (computed once when it is unchanged)."""
    norm = math.hypot(x, y)
    if norm > limit and norm > 0.0:
        x, y = x * limit / norm, y * limit / norm
        return x, y, math.hypot(x, y)
    return x, y, norm


@cached_njit(nogil=True, error_model="numpy")
def _path_clear(i, pos, radius, stop_um, neighbours, n_neighbours, clear_map, res, slack_um,
                bounded, box, dx, dy, length) -> bool:
    px, py = pos[i, 0], pos[i, 1]
    if bounded[i] and not _inside_box(box, px + length * dx, py + length * dy):
        return False
    if not static_capsule_clear(clear_map, res, slack_um, px, py, dx, dy, length, radius[i]):
        return False
    return _dynamic_capsule_clear(i, pos, radius, stop_um, neighbours, n_neighbours, dx, dy, length)


@cached_njit(nogil=True, error_model="numpy")
def _neighbour_grid(dt, pos, radius, a_max, s_max, speed_um_s, ticks):
    """A uniform grid over the objects for the neighbour search, as a table of cell starts,
    good for the next ``ticks`` ticks.

    A cell is as wide as the farthest that one object's look-ahead test can reach to another
    (reach + radius + the stopping distance of the fastest that it can go over these ticks),
    plus ``ticks`` ticks' travel (every object, the tested one too, moves while the grid
    stands): every object that the test can accept lies in one of the 3 x 3 cells around i's
    position then, so searching them finds exactly the neighbours that testing all pairs
    finds, in O(n + cells) instead of O(n^2). (The test's outcome does not depend on the
    order in which it meets them: one grid serves many ticks with the same bits.)
    ``speed_um_s``: each object's speed now; none goes faster than it or its s_max later.
    Returns (x0, y0, cell um, columns, starts (cells + 1,), order (n,)): the objects of cells
    a .. b - 1 (row-major keys) are ``order[starts[a]:starts[b]]``, each cell's by index.
    """
    n = pos.shape[0]
    reach, extent, travel = 0.0, 0.0, 0.0
    x0, y0, x1, y1 = math.inf, math.inf, -math.inf, -math.inf
    for j in range(n):
        fastest = max(s_max[j], speed_um_s[j])
        reach = max(reach, s_max[j] * s_max[j] / (2.0 * a_max[j]) + s_max[j] * dt + 2.0 * radius[j])
        extent = max(extent, radius[j] + fastest * fastest / (2.0 * a_max[j]) + fastest * dt)
        travel = max(travel, fastest * dt)
        x0, y0 = min(x0, pos[j, 0]), min(y0, pos[j, 1])
        x1, y1 = max(x1, pos[j, 0]), max(y1, pos[j, 1])
    cell = max(reach + extent + ticks * travel, 1e-6) * (1.0 + 1e-9) + 1e-9
    # The table has a slot a cell: objects spread far apart with small reaches would make
    # it huge. Wider cells hold more candidates but find the same neighbours (each is tested
    # against its exact bound), so past a budget of cells the cell widens to fit it.
    budget = 64 * n + 4096
    while (int((x1 - x0) / cell) + 7) * (int((y1 - y0) / cell) + 7) > budget:
        cell *= 2.0
    # Margins of two cells, so that keys of neighbouring cells never wrap into another row.
    x0, y0 = x0 - 2.0 * cell, y0 - 2.0 * cell
    columns = int((x1 - x0) / cell) + 4
    cells = (int((y1 - y0) / cell) + 4) * columns
    keys = np.empty(n, np.int64)
    for j in range(n):
        keys[j] = (int(math.floor((pos[j, 1] - y0) / cell)) * columns
                   + int(math.floor((pos[j, 0] - x0) / cell)))
    # A counting sort: stable, so each cell lists its objects by index (as a stable sort of
    # the keys does)
    starts = np.zeros(cells + 1, np.int64)
    for j in range(n):
        starts[keys[j] + 1] += 1
    for c in range(cells):
        starts[c + 1] += starts[c]
    fill = starts[:-1].copy()
    order = np.empty(n, np.int64)
    for j in range(n):
        order[fill[keys[j]]] = j
        fill[keys[j]] += 1
    return x0, y0, cell, columns, starts, order


@cached_njit(nogil=True, error_model="numpy", inline="always")
def _gather_neighbours(i, px, py, reach_max, pos, radius, stop_um, grid_x0, grid_y0, cell_um,
                       columns, starts, order, neighbours) -> int:
    """Every object j != i within ``reach_max + radius[j] + stop_um[j]`` of (px, py) on both
    axes, into ``neighbours``; returns how many. (px, py): i's position now; i and the others
    may have moved since the grid was built by up to the travel that the grid allows."""
    count = 0
    col = int(math.floor((px - grid_x0) / cell_um))
    row = int(math.floor((py - grid_y0) / cell_um))
    for r in range(row - 1, row + 2):
        # the objects of cells (r, col - 1 .. col + 1): one run of the table
        for q in range(starts[r * columns + col - 1], starts[r * columns + col + 2]):
            j = order[q]
            if j != i:
                lim = reach_max + radius[j] + stop_um[j]
                ox, oy = pos[j, 0] - px, pos[j, 1] - py
                if abs(ox) < lim and abs(oy) < lim:
                    neighbours[count] = j
                    count += 1
    return count


@cached_njit(nogil=True, error_model="numpy")
def _speeds(vel):
    speed_um_s = np.empty(vel.shape[0])
    for j in range(vel.shape[0]):
        speed_um_s[j] = math.hypot(vel[j, 0], vel[j, 1])
    return speed_um_s


@cached_njit(nogil=True, error_model="numpy")
def _tick(dt, pos, theta, vel, omega, acc, a_max, s_max, alpha_max, omega_max, radius, kind,
          enabled, bounded, box, allow_reverse, paths, path_len, path_node, path_radius, clear_map,
          res, slack_um, wander_draws, draw_index, wander_rate_rad, wander_rate_um_s2,
          wander_strength_um_s2, speed_um_s, grid):
    """One tick of :func:`kinematics_ticks`, given ``speed_um_s`` = |vel| of every object,
    which it updates to the new velocities' (a run of ticks computes each speed once: the hypot
    it had anyway), and a :func:`_neighbour_grid` good for this tick."""
    n = pos.shape[0]
    neighbours = np.empty(n, np.int64)
    stop_um = np.empty(n)
    for j in range(n):
        speed = speed_um_s[j]
        stop_um[j] = speed * speed / (2.0 * a_max[j]) + speed * dt
    grid_x0, grid_y0, cell_um, columns, starts, order = grid
    for i in range(n):
        if not enabled[i] or (bounded[i] and not _inside_box(box, pos[i, 0], pos[i, 1])):
            vel[i, 0] = vel[i, 1] = 0.0
            speed_um_s[i] = 0.0
            acc[i, 0] = acc[i, 1] = 0.0
            omega[i] = 0.0
            continue
        px, py = pos[i, 0], pos[i, 1]
        v0x, v0y = vel[i, 0], vel[i, 1]
        speed0 = speed_um_s[i]  # vel[i] is unchanged until i's own update below
        amax = a_max[i]
        # ---- desired acceleration ----
        goal_distance = math.inf
        if kind[i] == KIND_OEM:
            m = path_len[i]
            if m == 0:
                adx, ady = -v0x / dt, -v0y / dt  # Stop
            else:
                # Path-following (III-H4): first remaining node beyond r_t from the expected position.
                ex, ey = px + v0x * dt, py + v0y * dt
                k = path_node[i]
                while k < m - 1:
                    if math.hypot(paths[i, k, 0] - ex, paths[i, k, 1] - ey) > path_radius[i]:
                        break
                    k += 1
                path_node[i] = k
                tx, ty = paths[i, k, 0] - px, paths[i, k, 1] - py
                goal_distance = math.hypot(paths[i, m - 1, 0] - px, paths[i, m - 1, 1] - py)
                d = math.hypot(tx, ty)
                if d > 1e-9:
                    # Arrival (III-H1): desired speed sqrt(2 a+ d), capped at s+ and at the
                    # speed that lands on the destination in one step (no overshoot).
                    want = min(math.sqrt(2.0 * amax * d), s_max[i], d / dt)
                    adx, ady = (tx / d * want - v0x) / dt, (ty / d * want - v0y) / dt
                else:
                    adx, ady = -v0x / dt, -v0y / dt
        else:
            # Wander (III-H3): jitter the current acceleration, or start anew from w_s.
            u0 = wander_draws[i, draw_index, 0]
            u1 = wander_draws[i, draw_index, 1]
            u2 = wander_draws[i, draw_index, 2]
            a0 = math.hypot(acc[i, 0], acc[i, 1])
            if a0 > 0.0:
                heading = math.atan2(acc[i, 1], acc[i, 0]) + u0 * wander_rate_rad
                magnitude = a0 + u1 * wander_rate_um_s2
            else:
                heading = theta[i] + u2 * 0.5 * math.pi
                magnitude = wander_strength_um_s2 + u1 * wander_rate_um_s2
            magnitude = min(max(magnitude, 0.0), amax)
            adx, ady = magnitude * math.cos(heading), magnitude * math.sin(heading)
        adx, ady = _clamp2(adx, ady, amax)
        # ---- neighbours that the look-ahead could reach ----
        reach_max = s_max[i] * s_max[i] / (2.0 * amax) + s_max[i] * dt + 2.0 * radius[i]
        # np.int64: numba would also compile the look-ahead for a Literal[int](0) count
        count = np.int64(_gather_neighbours(i, px, py, reach_max, pos, radius, stop_um, grid_x0,
                                            grid_y0, cell_um, columns, starts, order, neighbours))
        # ---- rotate before moving when at rest (III-H) ----
        ax, ay = adx, ady
        desired_theta = theta[i]
        rotate_only = False
        if speed0 > 0.0:
            desired_theta = math.atan2(v0y, v0x)
        elif math.hypot(adx, ady) > 1e-6:
            desired_theta = math.atan2(ady, adx)
            if goal_distance > radius[i]:
                rotate_only = True
        if allow_reverse[i] and abs(_wrap(desired_theta - theta[i])) > 0.5 * math.pi:
            desired_theta = _wrap(desired_theta + math.pi)
        held = False
        if rotate_only and abs(_wrap(desired_theta - theta[i])) > ROTATE_FIRST_TOLERANCE_RAD:
            ax, ay = 0.0, 0.0
            held = True
        # ---- obstacle-avoidance on the candidate velocity ----
        v1x, v1y, speed1 = _clamp2_norm(v0x + ax * dt, v0y + ay * dt, s_max[i])
        speed_next = speed1  # |(v1x, v1y)|, kept with v1 below
        if speed1 > 0.0:
            look = speed1 * speed1 / (2.0 * amax) + speed1 * dt + 0.05 * radius[i]
            dx, dy = v1x / speed1, v1y / speed1
            if not _path_clear(i, pos, radius, stop_um, neighbours, count, clear_map, res, slack_um,
                               bounded, box, dx, dy, look):
                # Blocked: Stop, joined with Seek toward the nearest free direction if any.
                sx, sy = _clamp2(-v0x / dt, -v0y / dt, amax)
                base = math.atan2(ady, adx)
                scan = max(look, radius[i])
                found = False
                free_x, free_y = 0.0, 0.0
                for step in range(1, 181):
                    for sign in (1.0, -1.0):
                        phi = base + sign * step * math.pi / 180.0
                        cx, cy = math.cos(phi), math.sin(phi)
                        if _path_clear(i, pos, radius, stop_um, neighbours, count, clear_map, res,
                                       slack_um, bounded, box, cx, cy, scan):
                            free_x, free_y = cx, cy
                            found = True
                            break
                    if found:
                        break
                if found:
                    seek_x, seek_y = _clamp2((free_x * scan - v0x) / dt, (free_y * scan - v0y) / dt,
                                             amax)
                    tx, ty = _clamp2(seek_x + sx, seek_y + sy, amax)
                    wx, wy = _clamp2(v0x + tx * dt, v0y + ty * dt, s_max[i])
                    w = math.hypot(wx, wy)
                    found = False
                    if w > 0.0:
                        wlook = w * w / (2.0 * amax) + w * dt + 0.05 * radius[i]
                        if _path_clear(i, pos, radius, stop_um, neighbours, count, clear_map, res,
                                       slack_um, bounded, box, wx / w, wy / w, wlook):
                            ax, ay = tx, ty
                            v1x, v1y, speed_next = wx, wy, w
                            found = True
                if not found:
                    ax, ay = sx, sy
                    v1x, v1y = v0x + sx * dt, v0y + sy * dt
                    # Braking never reverses the velocity.
                    if v1x * v0x + v1y * v0y <= 0.0:
                        v1x, v1y = 0.0, 0.0
                    speed_next = math.hypot(v1x, v1y)
        # ---- integrate, eq. (1) ----
        nx = px + 0.5 * (v0x + v1x) * dt
        ny = py + 0.5 * (v0y + v1y) * dt
        if bounded[i] and not _inside_box(box, nx, ny):
            nx, ny, v1x, v1y, ax, ay = px, py, 0.0, 0.0, 0.0, 0.0
            speed_next = 0.0
        pos[i, 0], pos[i, 1] = nx, ny
        vel[i, 0], vel[i, 1] = v1x, v1y
        speed_um_s[i] = speed_next
        if held:  # turning on the spot: keep the wish, so that Wander jitters it
            acc[i, 0], acc[i, 1] = adx, ady
        else:
            acc[i, 0], acc[i, 1] = ax, ay
        # ---- eq. (2): angular motion toward the desired orientation ----
        delta = _wrap(desired_theta - theta[i])
        want_omega = math.copysign(math.sqrt(2.0 * alpha_max[i] * abs(delta)), delta)
        want_omega = min(max(want_omega, -omega_max[i]), omega_max[i])
        alpha = min(max((want_omega - omega[i]) / dt, -alpha_max[i]), alpha_max[i])
        w1 = min(max(omega[i] + alpha * dt, -omega_max[i]), omega_max[i])
        theta[i] = _wrap(theta[i] + 0.5 * (omega[i] + w1) * dt)
        omega[i] = w1


@cached_njit(nogil=True, error_model="numpy")
def kinematics_ticks(count, dt, pos, theta, vel, omega, acc, a_max, s_max, alpha_max, omega_max,
                     radius, kind, enabled, bounded, box, allow_reverse, paths, path_len,
                     path_node, path_radius, clear_map, res, slack_um, wander_draws, first_draw,
                     wander_rate_rad, wander_rate_um_s2, wander_strength_um_s2, pos_out, theta_out):
    """Advance every enabled object by ``count`` ticks of ``dt`` seconds each, in place; after
    tick t the first ``len(pos_out[t])`` objects' poses go to ``pos_out[t]`` and
    ``theta_out[t]``. One call for a run of ticks saves the 500 Hz loop's per-call overhead.

    OEM light patterns (kind 0) use obstacle-avoidance(path-following); moving
    obstacles (kind 1) use obstacle-avoidance(wander). ``bounded`` objects stay
    inside ``box`` (the projector operating space); a bounded object outside it
    cannot be moved and waits. ``wander_draws[i, first_draw + t]`` holds three
    uniform(-1, 1) draws for object i at tick t; w_r applies to angles (rad) and to
    magnitudes (um/s^2), as in the paper. ``clear_map`` (um, float32, pixels of ``res`` um) is
    the static clearance, ``slack_um`` its :attr:`~twin.mapping.LabeledMap.lipschitz_slack_um`
    (inf: no promise). Returns nothing.
    """
    n_out = pos_out.shape[1]
    speed_um_s = _speeds(vel)
    grid = _neighbour_grid(dt, pos, radius, a_max, s_max, speed_um_s, min(GRID_TICKS, count))
    for t in range(count):
        if t > 0 and t % GRID_TICKS == 0:
            grid = _neighbour_grid(dt, pos, radius, a_max, s_max, speed_um_s,
                                   min(GRID_TICKS, count - t))
        _tick(dt, pos, theta, vel, omega, acc, a_max, s_max, alpha_max, omega_max, radius, kind,
              enabled, bounded, box, allow_reverse, paths, path_len, path_node, path_radius,
              clear_map, res, slack_um, wander_draws, first_draw + t, wander_rate_rad,
              wander_rate_um_s2, wander_strength_um_s2, speed_um_s, grid)
        for i in range(n_out):
            pos_out[t, i, 0] = pos[i, 0]
            pos_out[t, i, 1] = pos[i, 1]
            theta_out[t, i] = theta[i]
