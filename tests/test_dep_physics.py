"""Properties of the DEP light-trap physics (physics/dep.py)."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from physics.dep import DepParameters, DepWorld, FreeBodies
from physics.device_map import DeviceMap

RES_UM = 6.48
OEM_D_UM = 200.0


def open_device(cols: int = 400, rows: int = 200) -> DeviceMap:
    obstacles = np.zeros((rows, cols), bool)
    obstacles[:4, :] = obstacles[-4:, :] = True
    obstacles[:, :4] = obstacles[:, -4:] = True
    return DeviceMap(obstacles, RES_UM)


def world(xy, params=None, seed=0, friction=None, free=None, device=None) -> DepWorld:
    xy = np.asarray(xy, float).reshape(-1, 2)
    return DepWorld(device or open_device(), xy, np.zeros(len(xy)), OEM_D_UM,
                    params or DepParameters(drift_speed_um_s=0.0), np.random.default_rng(seed),
                    np.ones(len(xy)) if friction is None else friction,
                    free=free or FreeBodies.empty())


def top_speed_um_s(p: DepParameters) -> float:
    drag = 6 * np.pi * p.viscosity_pa_s * OEM_D_UM / 2 * p.wall_drag_factor
    return p.trap_max_force_pn / drag


def drag_pattern(w: DepWorld, start, speed_um_s: float, seconds: float) -> np.ndarray:
    """Move one pattern along +x at constant speed; returns the lag (um) at each step."""
    lag = []
    steps = int(seconds / w.params.step_s)
    for k in range(1, steps + 1):
        t = k * w.params.step_s
        pattern = np.array([[start[0] + speed_um_s * t, start[1]]])
        w.show_patterns(pattern, np.zeros(1), 125.0)
        w.advance_to(t)
        lag.append(float(np.linalg.norm(pattern[0] - w.oem_xy_um[0])))
    return np.array(lag)


@settings(max_examples=10, deadline=None)
@given(dx=st.floats(-60, 60), dy=st.floats(-60, 60), angle=st.floats(-2.5, 2.5))
def test_an_oem_under_a_stationary_pattern_converges_to_it(dx, dy, angle):
    w = world([[1000 + dx, 600 + dy]])
    w.show_patterns(np.array([[1000.0, 600.0]]), np.array([angle]), 125.0)
    w.advance_to(20.0)
    assert np.linalg.norm(w.oem_xy_um[0] - [1000.0, 600.0]) < 0.5
    assert abs(np.angle(np.exp(1j * (w.oem_theta_rad[0] - angle)))) < 0.02


@settings(max_examples=8, deadline=None)
@given(share=st.floats(0.1, 0.8))
def test_a_pattern_slower_than_the_trap_drags_its_oem_with_bounded_lag(share):
    p = DepParameters(drift_speed_um_s=0.0)
    speed = share * top_speed_um_s(p)
    w = world([[400.0, 600.0]], p)
    lag = drag_pattern(w, (400.0, 600.0), speed, 12.0)
    # Steady state: the trap force balances drag, F_max tanh(lag/d_s) = drag * speed.
    expected = p.trap_saturation_um * np.arctanh(share)
    assert lag.max() < p.trap_capture_radius_um - p.capture_fade_um
    assert abs(lag[-1] - expected) < 0.05 * expected + 0.2
    assert w.oem_xy_um[0, 0] > 400.0 + 0.9 * speed * 12.0


@settings(max_examples=5, deadline=None)
@given(share=st.floats(1.2, 3.0))
def test_a_pattern_faster_than_the_trap_leaves_its_oem_behind(share):
    p = DepParameters(drift_speed_um_s=0.0)
    w = world([[400.0, 600.0]], p)
    lag = drag_pattern(w, (400.0, 600.0), share * top_speed_um_s(p), 10.0)
    assert lag[-1] > p.trap_capture_radius_um
    escaped_at = int(np.argmax(lag > p.trap_capture_radius_um))
    # Once free, the OEM stays put (no flow here): it no longer follows.
    assert np.all(np.diff(lag[escaped_at:]) > 0)


def test_with_the_field_off_an_oem_only_drifts_with_the_flow():
    p = DepParameters(drift_speed_um_s=3.0, temperature_k=1e-9)  # no Brownian term
    w = world([[1200.0, 600.0]], p)
    w.show_patterns(np.array([[1300.0, 600.0]]), np.zeros(1), 125.0)  # within reach
    w.set_field(False)
    expected = w.oem_xy_um[0].copy()
    for k in range(1, 2501):  # 10 s
        expected = expected + w.flow.velocity_um_s(expected[None, :], (k - 1) * p.step_s)[0] * p.step_s
        w.advance_to(k * p.step_s)
    moved = np.linalg.norm(w.oem_xy_um[0] - [1200.0, 600.0])
    assert moved > 5.0  # it did drift
    assert np.linalg.norm(w.oem_xy_um[0] - expected) < 0.05


def test_the_drift_flow_has_the_configured_rms_speed_and_no_divergence():
    p = DepParameters(drift_speed_um_s=2.0)
    w = world([[500.0, 500.0]], p)
    rng = np.random.default_rng(3)
    xy = rng.uniform(0, 20000, (20000, 2))
    v = w.flow.velocity_um_s(xy, 37.0)
    assert abs(np.sqrt((v**2).sum(axis=1).mean()) - 2.0) < 0.4
    h = 1e-3
    div = ((w.flow.velocity_um_s(xy + [h, 0], 37.0)[:, 0] - w.flow.velocity_um_s(xy - [h, 0], 37.0)[:, 0])
           + (w.flow.velocity_um_s(xy + [0, h], 37.0)[:, 1] - w.flow.velocity_um_s(xy - [0, h], 37.0)[:, 1])
           ) / (2 * h)
    assert np.abs(div).max() < 1e-6


@settings(max_examples=5, deadline=None)
@given(seed=st.integers(0, 2**16))
def test_oems_pulled_together_never_overlap(seed):
    rng = np.random.default_rng(seed)
    centres = np.array([[800.0 + 230 * k, 600.0 + rng.uniform(-30, 30)] for k in range(4)])
    free = FreeBodies(np.array([[1150.0, 760.0], [900.0, 420.0]]), np.array([10.0, 15.0]),
                      np.array([False, True]))
    w = world(centres, seed=seed, free=free)
    assert w.overlaps_um() == 0.0
    # Every pattern pulls toward one point: the OEMs pile up against each other.
    target = np.tile([1150.0, 600.0], (4, 1)) + rng.uniform(-40, 40, (4, 2))
    worst_oems = worst_any = 0.0
    for k in range(1, 1001):
        w.show_patterns(target, np.zeros(4), 125.0)
        w.advance_to(k * w.params.step_s)
        worst_oems = max(worst_oems, w.overlaps_um(oems_only=True))
        worst_any = max(worst_any, w.overlaps_um())
    # pymunk's contact slop (0.1) and solver tolerance, not interpenetration
    assert worst_oems < 1.0
    assert worst_any < 1.0


def test_a_pattern_cannot_pull_an_oem_through_a_wall():
    device = open_device()
    device.obstacles[:, 150:155] = True  # a wall at x = 972..1004 um
    w = world([[850.0, 600.0]], device=device)
    for k in range(1, 2001):
        w.show_patterns(np.array([[min(850.0 + 40 * k * 0.004, 960.0), 600.0]]), np.zeros(1), 125.0)
        w.advance_to(k * w.params.step_s)
    wall_x = 150 * RES_UM
    assert w.oem_xy_um[0, 0] + OEM_D_UM / 2 <= wall_x + 1.0


def test_contamination_slows_an_oem_and_friction_varies_per_oem():
    p = DepParameters(drift_speed_um_s=0.0)
    w = world([[400.0, 500.0], [400.0, 900.0]], p, friction=np.array([1.0, 2.0]))
    for k in range(1, 751):
        t = k * p.step_s
        w.show_patterns(np.array([[400 + 50 * t, 500.0], [400 + 50 * t, 900.0]]), np.zeros(2), 125.0)
        w.advance_to(t)
    lag_clean, lag_sticky = 400 + 50 * 3.0 - w.oem_xy_um[:, 0]
    assert lag_sticky > 2 * lag_clean


def _trajectory(seed: int) -> np.ndarray:
    free = FreeBodies(np.array([[900.0, 300.0], [1500.0, 900.0]]), np.array([8.0, 12.0]),
                      np.array([False, True]))
    w = world([[700.0, 600.0], [1400.0, 600.0]], DepParameters(), seed=seed, free=free)
    rows = []
    for k in range(1, 501):
        t = k * w.params.step_s
        w.show_patterns(np.array([[700 + 30 * t, 600.0]]), np.zeros(1), 125.0)
        w.advance_to(t)
        rows.append(np.concatenate([w.oem_xy_um.ravel(), w.free_xy_um.ravel()]))
    return np.array(rows)


def test_the_same_seed_gives_identical_trajectories():
    a, b, c = _trajectory(5), _trajectory(5), _trajectory(6)
    assert a.tobytes() == b.tobytes()
    assert a.tobytes() != c.tobytes()


def test_advance_integrates_whole_steps_up_to_now_and_never_back():
    w = world([[500.0, 500.0]])
    w.advance_to(0.0099)
    assert w.steps == 2
    w.advance_to(0.005)
    assert w.steps == 2
    w.advance_to(1.0)
    assert w.steps == 250


def _numpy_trap_force(w: DepWorld, xy: np.ndarray, theta: np.ndarray):
    """The trap model written as numpy expressions (the arithmetic the kernels must match)."""
    p = w.params
    scale = (w.amplitude_vpp / p.nominal_amplitude_vpp) ** 2
    delta = w.patterns_xy_um[None, :, :] - xy[:, None, :]
    d = np.sqrt((delta**2).sum(axis=2))
    fade = np.clip((p.trap_capture_radius_um - d) / p.capture_fade_um, 0.0, 1.0)
    magnitude = scale * p.trap_max_force_pn * np.tanh(d / p.trap_saturation_um) * fade
    unit = delta / np.maximum(d, 1e-9)[:, :, None]
    force = (magnitude[:, :, None] * unit).sum(axis=1)
    dtheta = w.patterns_theta_rad[None, :] - theta[:, None]
    torque = (scale * p.trap_max_torque_pn_um * np.sin(dtheta) * fade).sum(axis=1)
    return force, torque


@settings(max_examples=40, deadline=None)
@given(oems=st.integers(1, 12), patterns=st.integers(1, 140), seed=st.integers(0, 2**16))
def test_compiled_trap_force_is_numpy_s_arithmetic_bit_for_bit(oems, patterns, seed):
    # The compiled step promises numpy's bits (runs stay byte-identical); 8 and 128 patterns
    # are where numpy's pairwise summation changes its order.
    rng = np.random.default_rng(seed)
    w = world(rng.uniform(300, 2000, (oems, 2)))
    w.amplitude_vpp = float(rng.uniform(5, 40))
    # then fewer patterns, then as many again: the world keeps its work arrays between shows
    for count in (patterns, patterns // 2 + 1, patterns):
        near = w.oem_xy_um[rng.integers(0, oems, count)]  # patterns within and past capture
        w.show_patterns(near + rng.normal(0, 60, (count, 2)), rng.uniform(-4, 4, count), 125.0)
        theta = rng.uniform(-4, 4, oems)
        force, torque = w.trap_force_pn(w.oem_xy_um, theta)
        expected_force, expected_torque = _numpy_trap_force(w, w.oem_xy_um, theta)
        assert np.array_equal(force, expected_force)
        assert np.array_equal(torque, expected_torque)
