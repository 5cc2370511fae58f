"""OEMs in DEP light traps: overdamped rigid bodies in a pymunk space.

Units: um, s, pN (so a viscosity of 1e-3 Pa s is 1e-3 pN s/um^2). Frame: the
device map (um).

Every body is overdamped (inertia is negligible at this scale, III-H): at each
fixed step its velocity is the sum of the forces on it over its drag, plus the
local drift flow and a Brownian term, and pymunk resolves the contacts between
OEMs, free debris, cells and the device's static structures. The velocity is
imposed as the force that reaches it within one step (pymunk integrates
positions before it solves contacts, so a velocity written directly would
bypass the contact solver). Drag is Stokes'
drag of a sphere of the body's radius times a near-wall factor (the bodies sit
on the substrate), times each OEM's friction factor, times the drag factor of a
contaminated patch where the OEM is on one.

The DEP trap of a light pattern pulls every OEM within its capture radius
toward the pattern's centre with a force ``F_max * tanh(d / d_s)``, which fades
linearly to zero over the last ``capture_fade_um`` before the capture radius,
and turns it toward the pattern's orientation with a torque
``tau_max * sin(dtheta)``. The trap force scales with the square of the field
amplitude (DEP goes as E^2) and is zero with the field off. A pattern moving
faster than ``F_max / drag`` leaves its OEM behind; past the capture radius the
OEM is free and drifts.

The world integrates lazily: :meth:`DepWorld.advance_to` takes whole fixed
steps up to the clock's now; light patterns and the field are piecewise
constant between calls.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np
import pymunk
from pymunk import batch

from physics import dep_step
from physics.device_map import DeviceMap

BOLTZMANN_PN_UM_PER_K = 1.380649e-5  # k_B in pN um / K
_NOISE_BLOCK_STEPS = 256  # Brownian draws a call to the generator
_KIND_OEM, _KIND_DEBRIS, _KIND_CELL = 0, 1, 2


@dataclass(frozen=True)
class DepParameters:
    """Physical constants of one run (see the module docstring for the model)."""

    step_s: float = 0.004
    viscosity_pa_s: float = 1e-3
    wall_drag_factor: float = 3.0
    trap_max_force_pn: float = 400.0
    trap_saturation_um: float = 10.0
    trap_capture_radius_um: float = 110.0
    capture_fade_um: float = 20.0
    trap_max_torque_pn_um: float = 40000.0
    temperature_k: float = 295.0
    drift_speed_um_s: float = 2.0
    drift_length_um: float = 1500.0
    drift_period_s: float = 300.0
    patch_drag_factor: float = 3.0
    nominal_amplitude_vpp: float = 30.0


@dataclass(frozen=True)
class Patch:
    """A contaminated disc of the substrate where drag is higher (device frame, um)."""

    x_um: float
    y_um: float
    radius_um: float


@dataclass
class FreeBodies:
    """Debris and cells that float free (device frame)."""

    xy_um: np.ndarray  # (m, 2)
    radius_um: np.ndarray  # (m,)
    is_cell: np.ndarray  # (m,) bool

    @staticmethod
    def empty() -> FreeBodies:
        return FreeBodies(np.zeros((0, 2)), np.zeros(0), np.zeros(0, bool))


class DriftFlow:
    """A seeded, smooth, divergence-free flow field varying slowly in time (um/s).

    The sum of a few stream-function modes ``psi = a sin(k.x + w t + phi)``; the
    velocity is the curl of psi, so the flow neither piles bodies up nor empties
    regions. Its RMS speed is ``speed_um_s``.
    """

    def __init__(self, rng: np.random.Generator, speed_um_s: float, length_um: float,
                 period_s: float, modes: int = 4) -> None:
        angle = rng.uniform(0, 2 * np.pi, modes)
        wavenumber = 2 * np.pi / (length_um * rng.uniform(0.7, 1.4, modes))
        self._k = np.stack([np.cos(angle), np.sin(angle)], axis=1) * wavenumber[:, None]
        # views of _k that each step multiplies by, made once (the same strided views: the
        # products take the same BLAS paths)
        self._k_t, self._k_x, self._k_y = self._k.T, self._k[:, 0], self._k[:, 1]
        self._w = 2 * np.pi / (period_s * rng.uniform(0.7, 1.4, modes))
        self._phase = rng.uniform(0, 2 * np.pi, modes)
        # Each mode's speed amplitude is a*|k|; the RMS of a sine is 1/sqrt(2).
        per_mode = speed_um_s * np.sqrt(2.0 / modes) if speed_um_s > 0 else 0.0
        self._a = per_mode / wavenumber
        self._modes = np.empty((0, modes))  # each body's modes, kept between steps

    def velocity_um_s(self, xy_um: np.ndarray, t_s: float) -> np.ndarray:
        vx, minus_vy = self.velocity_parts(xy_um, t_s)
        return np.stack([vx, -minus_vy], axis=1)

    def velocity_parts(self, xy_um: np.ndarray, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """The flow's x velocity and its y velocity negated (um/s), each (n,)."""
        # The products stay numpy's (BLAS), the rest is compiled in numpy's order.
        modes = self._modes
        if modes.shape != (len(xy_um), len(self._w)):
            modes = self._modes = np.empty((len(xy_um), len(self._w)))
        dep_step.flow_modes(xy_um @ self._k_t, self._w, t_s, self._phase, self._a, modes)
        # v = (d psi/dy, -d psi/dx)
        return modes @ self._k_y, modes @ self._k_x


def _static_segments(device: DeviceMap) -> list[tuple[tuple[float, float], tuple[float, float]]]:
    """Outlines of the device's obstacles as segments (um), from OpenCV contours."""
    mask = np.ascontiguousarray(device.obstacles.astype(np.uint8))
    contours, _ = cv2.findContours(mask, cv2.RETR_LIST, cv2.CHAIN_APPROX_SIMPLE)
    res = device.resolution_um
    segments = []
    for contour in contours:
        pts = cv2.approxPolyDP(contour, 1.0, closed=True).reshape(-1, 2).astype(float)
        pts = (pts + 0.5) * res
        if len(pts) == 1:
            segments.append((tuple(pts[0]), tuple(pts[0])))
            continue
        for a, b in zip(pts, np.roll(pts, -1, axis=0)):
            segments.append(((float(a[0]), float(a[1])), (float(b[0]), float(b[1]))))
    return segments


@dataclass
class DepWorld:
    """The physical world of a ``physics = "dep"`` run."""

    device: DeviceMap
    oem_xy_um: np.ndarray  # (n, 2)
    oem_theta_rad: np.ndarray  # (n,)
    oem_diameter_um: float
    params: DepParameters
    rng: np.random.Generator
    oem_friction: np.ndarray  # (n,) drag multipliers
    patches: list[Patch] = field(default_factory=list)
    free: FreeBodies = field(default_factory=FreeBodies.empty)
    field_on: bool = True
    amplitude_vpp: float = 30.0
    t_s: float = 0.0
    patterns_xy_um: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    patterns_theta_rad: np.ndarray = field(default_factory=lambda: np.zeros(0))
    patterns_radius_um: float = 0.0
    steps: int = 0

    def __post_init__(self) -> None:
        p = self.params
        n, m = len(self.oem_xy_um), len(self.free.xy_um)
        self.oem_xy_um = np.asarray(self.oem_xy_um, float).copy()
        self.oem_theta_rad = np.asarray(self.oem_theta_rad, float).copy()
        self.travelled_um = np.zeros(n)
        self.flow = DriftFlow(self.rng, p.drift_speed_um_s, p.drift_length_um, p.drift_period_s)
        radius = np.concatenate([np.full(n, self.oem_diameter_um / 2), self.free.radius_um])
        self.kind = np.concatenate([np.full(n, _KIND_OEM),
                                    np.where(self.free.is_cell, _KIND_CELL, _KIND_DEBRIS)])
        eta = p.viscosity_pa_s  # pN s / um^2
        friction = np.concatenate([self.oem_friction, np.ones(m)])
        self._drag = 6 * np.pi * eta * radius * p.wall_drag_factor * friction  # pN s / um
        self._rot_drag = 8 * np.pi * eta * radius**3 * p.wall_drag_factor * friction
        kt = BOLTZMANN_PN_UM_PER_K * p.temperature_k
        self._brownian_um = np.sqrt(2 * kt / self._drag * p.step_s)
        self._brownian_rad = np.sqrt(2 * kt / self._rot_drag * p.step_s)
        self._patch_xy = np.array([[q.x_um, q.y_um] for q in self.patches]).reshape(-1, 2)
        self._patch_r = np.array([q.radius_um for q in self.patches])
        # Per-step constants, computed once (the same values, not a pass over arrays each step).
        self._brownian_um_s = self._brownian_um / p.step_s
        self._is_oem = self.kind == _KIND_OEM
        # Brownian draws come in blocks of steps: the generator fills a block in the order
        # that one draw a step takes, so the sequence is the same, for one call per block.
        self._noise = np.zeros((0, len(radius), 3))
        self._noise_next = 0

        self.space = pymunk.Space()
        self.space.iterations = 20
        for (a, b) in _static_segments(self.device):
            wall = pymunk.Segment(self.space.static_body, a, b, self.device.resolution_um / 2)
            wall.friction = 0.0
            self.space.add(wall)
        xy = np.vstack([self.oem_xy_um, self.free.xy_um])
        theta = np.concatenate([self.oem_theta_rad, np.zeros(m)])
        self._bodies = []
        # Mass and moment only shape the contact solver (motion is overdamped): in
        # proportion to area, so that an OEM shoves a cell aside rather than the reverse.
        self._mass = (radius / 100.0) ** 2
        for k in range(n + m):
            mass = float(self._mass[k])
            body = pymunk.Body(mass, pymunk.moment_for_circle(mass, 0, float(radius[k])))
            body.position = float(xy[k, 0]), float(xy[k, 1])
            body.angle = float(theta[k])
            shape = pymunk.Circle(body, float(radius[k]))
            shape.friction = 0.0
            shape.elasticity = 0.0
            self.space.add(body, shape)
            self._bodies.append(body)
        self._radius = radius
        self._n_oems = n
        self._state_fields = (batch.BodyFields.BODY_ID | batch.BodyFields.POSITION
                              | batch.BodyFields.ANGLE | batch.BodyFields.VELOCITY
                              | batch.BodyFields.ANGULAR_VELOCITY)
        self._force_fields = batch.BodyFields.FORCE | batch.BodyFields.TORQUE
        self._moment = np.array([body.moment for body in self._bodies])
        self._v = np.zeros((n + m, 2))
        self._omega = np.zeros(n + m)
        self._read = batch.Buffer()
        self._write = batch.Buffer()
        # The buffers' layouts, once: pymunk builds them anew (enum sets, a few us) on each call.
        state = batch.get_body_layout(self._state_fields)
        self._state_stride = state.float_stride
        # offsets in a state row of the angle, position, velocity and angular velocity
        self._state_at = tuple(state[getattr(batch.BodyFields, name)][0]
                               for name in ("ANGLE", "POSITION", "VELOCITY", "ANGULAR_VELOCITY"))
        force = batch.get_body_layout(self._force_fields)
        self._force_stride = force.float_stride
        self._force_at = (force[batch.BodyFields.FORCE][0], force[batch.BodyFields.TORQUE][0])
        self._order = self._native_order()
        self._xy = xy.copy()
        self._theta = theta.copy()
        self._force_rows = np.zeros((self._n_native, self._force_stride))  # the static body's stay 0
        self._write.set_float_buf(self._force_rows.reshape(-1).data)
        self._force = np.zeros((n + m, 2))  # free bodies feel no trap: their rows stay 0
        self._torque = np.zeros(n + m)
        # the trap's offsets, distances, distance ratios and their tanh for (OEMs, patterns),
        # kept while the pattern count stays
        self._trap_scratch = (np.empty((0, 0, 2)), np.empty((0, 0)), np.empty((0, 0)),
                              np.empty((0, 0)))

    # ---------------------------------------------------------------- bookkeeping
    def _native_order(self) -> np.ndarray:
        """Row of each of our bodies in pymunk's native iteration order."""
        self._read.clear()
        batch.get_space_bodies(self.space, self._state_fields, self._read)
        ids = np.frombuffer(self._read.int_buf(), dtype=np.uintp)
        row_of_id = {int(body_id): row for row, body_id in enumerate(ids)}
        self._n_native = len(ids)  # the static body is listed once it holds shapes
        return np.array([row_of_id[body.id] for body in self._bodies], dtype=np.int64)

    def _pull_state(self) -> None:
        """Read every body's state back from pymunk; add the OEMs' distances moved."""
        self._read.clear()
        batch.get_space_bodies(self.space, self._state_fields, self._read)
        rows = np.frombuffer(self._read.float_buf(), dtype=np.float64).reshape(-1, self._state_stride)
        angle_at, position_at, velocity_at, angular_velocity_at = self._state_at
        dep_step.pull_state(rows, self._order, angle_at, position_at, velocity_at,
                            angular_velocity_at, self._n_oems, self._xy, self._theta, self._v,
                            self._omega, self.travelled_um)

    # ---------------------------------------------------------------- devices
    def show_patterns(self, xy_um: np.ndarray, theta_rad: np.ndarray, radius_um: float) -> None:
        """Light patterns in the device frame, held until the next call."""
        self.patterns_xy_um = np.asarray(xy_um, float).reshape(-1, 2).copy()
        self.patterns_theta_rad = np.asarray(theta_rad, float).reshape(-1).copy()
        self.patterns_radius_um = float(radius_um)

    def show_pattern_sequence(self, times_s: np.ndarray, counts: np.ndarray, xy_um: np.ndarray,
                              theta_rad: np.ndarray, radius_um: float) -> None:
        """Pattern set k (``counts[k]`` consecutive rows) from ``times_s[k]`` on: the physics
        integrates up to each set's time under the one before."""
        xy = np.asarray(xy_um, float).reshape(-1, 2)
        theta = np.asarray(theta_rad, float).reshape(-1)
        self.patterns_radius_um = float(radius_um)
        start = 0
        for t_s, count in zip(np.asarray(times_s, float).tolist(), np.asarray(counts).tolist()):
            self.advance_to(t_s)
            self.patterns_xy_um = xy[start:start + count].copy()
            self.patterns_theta_rad = theta[start:start + count].copy()
            start += count

    def set_field(self, on: bool) -> None:
        self.field_on = bool(on)

    # ---------------------------------------------------------------- dynamics
    def trap_force_pn(self, xy_um: np.ndarray, theta_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """DEP force (n, 2) in pN and torque (n,) in pN um on OEMs at these poses."""
        n = len(xy_um)
        force = np.zeros((n, 2))
        torque = np.zeros(n)
        self._trap_force_into(np.ascontiguousarray(xy_um, float), np.ascontiguousarray(theta_rad, float),
                              force, torque)
        return force, torque

    def _trap_force_into(self, xy_um: np.ndarray, theta_rad: np.ndarray, force_out: np.ndarray,
                         torque_out: np.ndarray) -> None:
        """The DEP force (pN) and torque (pN um) on OEMs at these poses into the first
        ``len(xy_um)`` rows of ``force_out`` and ``torque_out`` (zero without a trap)."""
        p = self.params
        if not self.field_on or len(self.patterns_xy_um) == 0 or len(xy_um) == 0:
            force_out[:len(xy_um)] = 0.0
            torque_out[:len(xy_um)] = 0.0
            return
        scale = (self.amplitude_vpp / p.nominal_amplitude_vpp) ** 2
        shape = (len(xy_um), len(self.patterns_xy_um))
        if self._trap_scratch[1].shape != shape:
            self._trap_scratch = (np.empty((*shape, 2)), np.empty(shape), np.empty(shape),
                                  np.empty(shape))
        delta, d, ratio, tanh_ratio = self._trap_scratch
        dep_step.trap_geometry(xy_um, self.patterns_xy_um, p.trap_saturation_um, delta, d, ratio)
        np.tanh(ratio, out=tanh_ratio)
        dep_step.trap_sums(delta, d, tanh_ratio, theta_rad, self.patterns_theta_rad,
                           scale * p.trap_max_force_pn, scale * p.trap_max_torque_pn_um,
                           p.trap_capture_radius_um, p.capture_fade_um, force_out, torque_out)

    def step(self) -> None:
        """One fixed step of ``params.step_s``."""
        self._step()
        self._publish()

    def advance_to(self, t_s: float) -> None:
        """Integrate whole fixed steps up to ``t_s`` (s); never backwards."""
        target_steps = math.floor(t_s / self.params.step_s + 1e-9)
        if self.steps >= target_steps:
            return
        while self.steps < target_steps:
            self._step()
        self._publish()

    def _publish(self) -> None:
        n = self._n_oems
        self.oem_xy_um = self._xy[:n].copy()
        self.oem_theta_rad = self._theta[:n].copy()

    def _step(self) -> None:
        p = self.params
        n = self._n_oems
        force, torque = self._force, self._torque
        self._trap_force_into(self._xy[:n], self._theta[:n], force, torque)
        flow_x, flow_y_negated = self.flow.velocity_parts(self._xy, self.t_s)
        if self._noise_next == len(self._noise):
            self._noise = self.rng.standard_normal((_NOISE_BLOCK_STEPS, len(self._xy), 3))
            self._noise_next = 0
        noise = self._noise[self._noise_next]
        self._noise_next += 1
        fo, to = self._force_at
        dep_step.velocity_forces(force, torque, self._xy, self._patch_xy, self._patch_r,
                                 self._is_oem, p.patch_drag_factor, self._drag, self._rot_drag,
                                 flow_x, flow_y_negated, noise, self._brownian_um_s,
                                 self._brownian_rad, p.step_s, self._mass, self._moment, self._v,
                                 self._omega, self._order, fo, to, self._force_rows)
        # self._write exports self._force_rows (set once): the kernel wrote into it
        batch.set_space_bodies(self.space, self._force_fields, self._write)
        self.space.step(p.step_s)
        self._pull_state()
        self.steps += 1
        self.t_s = self.steps * p.step_s

    @property
    def free_xy_um(self) -> np.ndarray:
        return self._xy[self._n_oems:].copy()

    @property
    def free_theta_rad(self) -> np.ndarray:
        return self._theta[self._n_oems:].copy()

    def overlaps_um(self, oems_only: bool = False) -> float:
        """The deepest overlap (um) between any two bodies (or OEMs) now; 0 when none touch."""
        xy, r = self._xy, self._radius
        if oems_only:
            xy, r = xy[: self._n_oems], r[: self._n_oems]
        if len(xy) < 2:
            return 0.0
        d = np.linalg.norm(xy[:, None, :] - xy[None, :, :], axis=2)
        depth = r[:, None] + r[None, :] - d
        np.fill_diagonal(depth, -np.inf)
        return float(max(depth.max(), 0.0))
