"""Wall-clock scheduling and the interlock's rules, module by module (no timing thresholds:
these check what happens, not how fast)."""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field

import pytest

from twin.engine import Deadline, Scheduler
from twin.events import EventLog
from twin.interlock import Fault, FieldRefused, SafetyInterlock
from twin.watchdog import GuardedDevice, Watchdog


class Field:
    """A field generator that records what it was told."""

    def __init__(self) -> None:
        self.on = True  # left on by whoever used it before
        self.commands: list[str] = []

    def set_output(self, on: bool) -> None:
        self.commands.append("on" if on else "off")
        self.on = on

    def get_output(self) -> bool:
        return self.on

    def emergency_off(self) -> None:
        self.commands.append("emergency_off")
        self.on = False


def interlock(field: Field | None = None) -> SafetyInterlock:
    return SafetyInterlock(field or Field(), EventLog(), lambda: 0.0, record_wall=True)


def test_the_field_goes_on_only_when_armed_and_starts_off():
    f = Field()
    lock = interlock(f)
    with pytest.raises(FieldRefused):
        lock.switch_on("too early")
    assert f.commands == []
    lock.arm()
    assert f.on is False and f.commands == ["off"]  # known state: off
    lock.switch_on("start")
    assert f.on is True
    lock.shutdown()
    assert f.on is False


def test_a_trip_switches_off_latches_and_keeps_the_first_cause():
    f = Field()
    lock = interlock(f)
    lock.arm()
    lock.switch_on("start")
    first = lock.trip("frame_gap", "no frame", fault_wall_s=time.monotonic())
    second = lock.trip("module_exception", "later")
    assert f.on is False and f.commands[-1] == "emergency_off"
    assert second is first and lock.aborted()["cause"] == "frame_gap"
    with pytest.raises(FieldRefused):
        lock.switch_on("after the trip")
    with pytest.raises(FieldRefused):
        lock.arm()  # a new run arms a new interlock
    assert f.on is False
    row = lock._events.rows[-1]
    assert row["event"] == "interlock_trip" and row["fault_to_off_s"] >= 0


def test_a_trip_while_switching_on_wins():
    class SlowField(Field):
        def set_output(self, on: bool) -> None:
            if on:
                tripper.start()
                tripper.join()
            super().set_output(on)

    f = SlowField()
    lock = interlock(f)
    tripper = threading.Thread(target=lambda: lock.trip("signal_SIGINT", "during switch-on"))
    lock.arm()
    with pytest.raises(FieldRefused):
        lock.switch_on("start")
    assert f.on is False


@dataclass
class Heavy:
    """An offloadable module whose compute takes ``compute_s`` of wall time."""

    compute_s: float
    name: str = "heavy"
    threads: list = field(default_factory=list)
    applied_on: list = field(default_factory=list)
    spans: list = field(default_factory=list)  # (start, end) wall s of each compute

    def read(self, now_s):
        return now_s

    def compute(self, snapshot):
        self.threads.append(threading.get_ident())
        started = time.monotonic()
        time.sleep(self.compute_s)
        self.spans.append((started, time.monotonic()))
        return lambda: self.applied_on.append(threading.get_ident())

    def step(self, now_s):
        return self.compute(self.read(now_s))


@dataclass
class Light:
    name: str = "kinematics"
    times: list = field(default_factory=list)

    def step(self, now_s):
        self.times.append(time.monotonic())


def test_heavy_modules_compute_on_workers_and_apply_on_the_control_thread():
    scheduler = Scheduler(tick_hz=1000.0, realtime=True)
    heavy, light = Heavy(0.12), Light()
    scheduler.add(heavy, 10.0)
    scheduler.add(light, 500.0)
    scheduler.run(0.5)
    control = threading.get_ident()
    assert heavy.threads and all(t != control for t in heavy.threads)
    assert heavy.applied_on and set(heavy.applied_on) == {control}
    # The light module kept running while the heavy one computed (it never waits).
    start, end = heavy.spans[0]
    assert sum(start < t < end for t in light.times) > 10
    # 120 ms of compute at a 100 ms period: the start due meanwhile is missed, not queued.
    timing = scheduler.timings["heavy"]
    assert timing.missed_starts >= 1 and timing.calls + timing.missed_starts >= 4


def test_simulated_time_computes_inline_and_misses_nothing():
    scheduler = Scheduler(tick_hz=1000.0)
    heavy = Heavy(0.0)
    scheduler.add(heavy, 10.0)
    scheduler.run(1.0)
    assert set(heavy.threads) == {threading.get_ident()}
    assert scheduler.timings["heavy"].calls == 10 and scheduler.timings["heavy"].missed_starts == 0


def test_a_module_that_raises_ends_the_run_with_a_fault_naming_it():
    @dataclass
    class Broken:
        name: str = "perception"

        def step(self, now_s):
            if now_s >= 0.2:
                raise ValueError("bad frame")

    scheduler = Scheduler(tick_hz=1000.0)
    scheduler.add(Broken(), 10.0)
    with pytest.raises(Fault) as raised:
        scheduler.run(1.0)
    assert raised.value.cause == "module_exception" and "perception: ValueError" in raised.value.detail
    assert scheduler.now_s() == pytest.approx(0.2)


def test_the_watchdog_trips_on_a_passed_deadline_and_stops_the_run():
    f = Field()
    lock = interlock(f)
    lock.arm()
    lock.switch_on("start")
    scheduler = Scheduler(tick_hz=1000.0, realtime=True)
    watchdog = Watchdog(scheduler, lock, 200.0, kinematics_bound_s=0.01, frame_gap_s=None,
                        last_frame_wall_s=None)
    scheduler.deadlines[1] = Deadline("camera.snap", "device_timeout", 10.0, 11.0)
    assert watchdog.check(10.5) is False and f.on is True
    assert watchdog.check(11.001) is True
    assert f.on is False and lock.aborted()["cause"] == "device_timeout"
    assert scheduler.stop_request == ("device_timeout", "camera.snap took longer than 1.000 s")
    assert lock.trip_record.fault_to_off_s is not None


def test_the_watchdog_waits_for_kinematics_only_while_modules_run():
    lock = interlock()
    lock.arm()
    scheduler = Scheduler(tick_hz=1000.0, realtime=True)
    watchdog = Watchdog(scheduler, lock, 200.0, kinematics_bound_s=0.01, frame_gap_s=0.375,
                        last_frame_wall_s=lambda: 100.0)
    scheduler.resumed_wall_s = 100.0
    scheduler._kinematics_beat_wall_s = 100.0
    scheduler.paused = True
    assert watchdog.check(200.0) is False  # a stage move: nothing is due
    scheduler.paused = False  # resumes now: the bounds count from here
    assert watchdog.check(time.monotonic() + 0.005) is False
    assert watchdog.check(time.monotonic() + 0.02) is True
    assert lock.aborted()["cause"] == "kinematics_lag"


def test_guarded_device_calls_hold_a_deadline_while_they_last():
    scheduler = Scheduler(tick_hz=1000.0, realtime=True)
    seen: list = []

    class Stage:
        def get_position_um(self):
            seen.extend(scheduler.deadlines.values())
            return (1.0, 2.0)

    stage = GuardedDevice(Stage(), "stage", 0.5, scheduler)
    assert stage.get_position_um() == (1.0, 2.0)
    assert [d.what for d in seen] == ["stage.get_position_um"] and seen[0].cause == "device_timeout"
    assert scheduler.deadlines == {}
