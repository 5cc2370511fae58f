"""The clock and the scheduler: every module is a simpy process at its own rate.

Time runs in integer ticks (``tick_hz`` per second) so that periodic modules
never drift (a float clock after 850,000 steps of 1/500 s is off by 3e-8 s).
Simulated time uses :class:`simpy.Environment`; wall-clock time uses
:class:`simpy.rt.RealtimeEnvironment` with one tick = 1/tick_hz s: the same
processes, the same order. Modules due at the same tick run in the order
they were added (their simpy event priority), never in an order that depends
on scheduling history.

In wall-clock time a module that can compute off the control thread (an
:class:`OffloadableModule`) reads its snapshot on the control thread, computes
on a worker thread and has its update applied on the control thread once it
is ready; every other module, kinematics first, runs on the control thread and
never waits for a worker. A module still computing at its next due tick misses
that start (counted, never queued). In simulated time the same module computes
inline and its update applies after its configured latency: the simulated
clock's model of the worker; and a :class:`BatchedModule` (kinematics) runs
all its steps up to the next other event in one call, which gives the same
state as one call a tick (the 500 Hz loop's Python overhead is most of a
simulated run's cost otherwise).
"""

from __future__ import annotations

import gc
import math
import os
import time
from array import array
from collections.abc import Callable, Generator
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from types import TracebackType
from typing import TYPE_CHECKING, Any, Literal, Protocol, cast, runtime_checkable

import numpy as np
import simpy
import simpy.rt
from simpy.core import StopSimulation
from simpy.events import Event

from hardware.interfaces import DeviceError, DeviceTimeout
from twin.interlock import Fault

if TYPE_CHECKING:
    from simpy.events import EventPriority

Update = Callable[[], None]


class Module(Protocol):
    """A periodic module of the control framework.

    ``step(now_s)`` reads a consistent view of the shared state (nothing else
    runs while it does) and returns an update to apply, or None. The scheduler
    applies the update after the module's simulated compute latency. A module
    is skipped while the stage moves unless ``runs_during_stage_motion``.
    """

    name: str

    def step(self, now_s: float) -> Update | None: ...


@runtime_checkable
class OffloadableModule(Protocol):
    """A module whose work can run on a worker thread in wall-clock time.

    ``read(now_s)`` runs on the control thread and copies what the module reads
    (its snapshot); ``compute(snapshot)`` may run on any thread and touches only
    the snapshot and the module's own state; the update it returns runs on the
    control thread and checks what changed since the snapshot (it drops what
    has become stale). ``step(now_s)`` is ``compute(read(now_s))``.
    """

    name: str

    def step(self, now_s: float) -> Update | None: ...

    def read(self, now_s: float) -> Any: ...

    def compute(self, snapshot: Any) -> Update | None: ...


@runtime_checkable
class BatchedModule(Protocol):
    """A module whose consecutive steps may run as one call in simulated time.

    ``step_ticks(now_s, count, period_s)`` does exactly what ``count`` calls of
    ``step`` at ``now_s``, ``now_s + period_s``, ... would do, and returns no
    update. The scheduler batches only steps between which no other event is
    due, so nothing else could have read or written the state in between; in
    wall-clock time every step runs at its own tick.
    """

    name: str

    def step(self, now_s: float) -> None: ...

    def step_ticks(self, now_s: float, count: int, period_s: float) -> None: ...


class RunStopped(Exception):
    """Raised inside the run to end it: the watchdog or a signal asked it to stop."""


class _AtTick(Event):
    """A timeout whose ties at one tick break by ``priority`` (lower first)."""

    def __init__(self, env: simpy.Environment, delay: int, priority: int) -> None:
        super().__init__(env)
        self._ok = True
        self._value = None
        # simpy orders events by any int priority; its annotation names only its two levels.
        env.schedule(self, cast("EventPriority", priority), delay)


def _percentile(samples: array, q: float) -> float:
    return float(np.percentile(np.frombuffer(samples, float), q)) if len(samples) else 0.0


@dataclass
class ModuleTiming:
    """Wall-clock figures of one module (for timing.json; never for results).

    Lag: how late a start was against its due time on the wall clock (zero in
    simulated time). Compute: the wall time of one step (on a worker, for an
    offloaded module).
    """

    calls: int = 0
    wall_s: float = 0.0
    missed_starts: int = 0
    stale_updates: int = 0
    max_lag_at_s: float = 0.0  # loop time of the start that came latest
    _max_lag_s: float = -1.0
    lags_s: array = field(default_factory=lambda: array("d"))
    computes_s: array = field(default_factory=lambda: array("d"))

    def record(self, lag_s: float | None, compute_s: float, now_s: float, steps: int = 1) -> None:
        """One start at loop time ``now_s`` (``steps`` batched steps, their mean compute
        time sampled once); ``lag_s`` None in simulated time (where starts are never late)."""
        self.calls += steps
        self.wall_s += compute_s
        compute_s /= steps
        if lag_s is not None:
            if not self.lags_s or lag_s > max(self._max_lag_s, 0.0):
                self._max_lag_s, self.max_lag_at_s = lag_s, now_s
            self.lags_s.append(lag_s)
        self.computes_s.append(compute_s)

    def as_dict(self, wall_elapsed_s: float) -> dict[str, float]:
        """``wall_elapsed_s``: the wall time in which the module was due to run (a module
        that pauses during stage moves is not due meanwhile)."""
        lags = np.frombuffer(self.lags_s, float)
        return {
            "calls": self.calls,
            "wall_s": round(self.wall_s, 6),
            "achieved_rate_hz": round(self.calls / wall_elapsed_s, 4) if wall_elapsed_s > 0 else 0.0,
            "mean_lag_s": round(float(lags.mean()), 6) if len(lags) else 0.0,
            "p50_lag_s": round(_percentile(self.lags_s, 50), 6),
            "p99_lag_s": round(_percentile(self.lags_s, 99), 6),
            "max_lag_s": round(float(lags.max()), 6) if len(lags) else 0.0,
            "max_lag_at_s": round(self.max_lag_at_s, 6),
            "p50_compute_s": round(_percentile(self.computes_s, 50), 6),
            "p99_compute_s": round(_percentile(self.computes_s, 99), 6),
            "max_compute_s": round(float(np.max(np.frombuffer(self.computes_s, float))), 6)
            if len(self.computes_s) else 0.0,
            "missed_starts": self.missed_starts,
            "stale_updates": self.stale_updates,
        }


@dataclass
class Deadline:
    """Work in progress that must end by ``due_wall_s`` (monotonic s): the watchdog's to check."""

    what: str
    cause: str
    started_wall_s: float
    due_wall_s: float


@dataclass
class Scheduler:
    """Runs modules at their rates on one clock; pauses them while the stage moves.

    ``realtime``: the clock is the wall clock, offloadable modules compute on
    ``workers`` threads, and :meth:`clock_s` (what the devices see as now) reads
    the wall clock since the run started.
    """

    tick_hz: float
    realtime: bool = False
    workers: int = 3
    module_timeout_s: float = 10.0
    max_lag_s: dict[str, float] = field(default_factory=dict)  # wall-clock runs: a fault beyond
    env: simpy.Environment = field(init=False)
    resumed_wall_s: float | None = None  # wall clock: when the modules last started running
    paused_wall_s: float = 0.0  # wall seconds of the run spent paused
    _paused: bool = False
    _paused_since_wall_s: float = 0.0
    timings: dict[str, ModuleTiming] = field(default_factory=dict)
    unpaused_modules: set[str] = field(default_factory=set)  # they run during stage moves
    deadlines: dict[int, Deadline] = field(default_factory=dict)
    _count: int = 0
    _started: bool = False
    _stop_request: tuple[str, str] | None = None
    _pool: ThreadPoolExecutor | None = None
    _kinematics_beat_wall_s: float | None = None

    def __post_init__(self) -> None:
        if self.realtime:
            self.env = simpy.rt.RealtimeEnvironment(factor=1.0 / self.tick_hz, strict=False)
        else:
            self.env = simpy.Environment()
        self.finished = self.env.event()

    @property
    def paused(self) -> bool:
        """Whether the modules are paused (a stage move, the initial survey)."""
        return self._paused

    @paused.setter
    def paused(self, value: bool) -> None:
        now = time.monotonic()
        if self._paused and not value:
            self.resumed_wall_s = now
            if self._started:
                self.paused_wall_s += now - self._paused_since_wall_s
        elif value and not self._paused:
            self._paused_since_wall_s = now
            if self.realtime and self._started:
                gc.collect()  # the modules wait anyway: the one time a full collection is free
        self._paused = value

    # ------------------------------------------------------------------ clocks
    def now_s(self) -> float:
        """The loop's time: simulated seconds, or the due time of the running event."""
        return float(self.env.now) / self.tick_hz

    def clock_s(self) -> float:
        """What the devices take for now: the loop's time in simulated runs; in wall-clock
        runs, the wall seconds since the run started (0 before), so that the twin advances
        with the wall clock, as a real rig does."""
        if not self.realtime:
            return self.now_s()
        if not self._started:
            return 0.0
        assert isinstance(self.env, simpy.rt.RealtimeEnvironment)
        return max(0.0, time.monotonic() - self.env.real_start)

    def ticks(self, seconds: float) -> int:
        return int(round(seconds * self.tick_hz))

    def _lag_s(self) -> float | None:
        if not self.realtime:
            return None
        assert isinstance(self.env, simpy.rt.RealtimeEnvironment)
        return max(0.0, time.monotonic() - self.env.real_start - self.now_s())

    def wait(self, seconds: float, priority: int = 1) -> Event:
        return _AtTick(self.env, max(1, self.ticks(seconds)), priority)

    # ------------------------------------------------------------------ modules
    def add(self, module: Module, rate_hz: float, latency_s: float = 0.0,
            runs_during_stage_motion: bool = False) -> None:
        """Run ``module.step`` every 1/rate_hz s, on whole ticks, from tick 0."""
        period = self.ticks(1.0 / rate_hz)
        latency = self.ticks(latency_s)
        priority = 1 + self._count
        self._count += 1
        timing = self.timings.setdefault(module.name, ModuleTiming())
        if runs_during_stage_motion:
            self.unpaused_modules.add(module.name)
        offloaded = module if self.realtime and isinstance(module, OffloadableModule) else None
        batched = module if not self.realtime and isinstance(module, BatchedModule) else None
        beats = self.realtime and module.name == "kinematics"
        lag_bound_s = self.max_lag_s.get(module.name)

        def process() -> Generator[Event, Any, None]:
            k = 0
            while True:
                if runs_during_stage_motion or not self.paused:
                    lag = self._lag_s()
                    if lag is not None and lag_bound_s is not None and lag > lag_bound_s:
                        raise Fault(f"{module.name}_lag", f"{module.name} started {lag:.4f} s late "
                                    f"(bound {lag_bound_s:.4f} s)")
                    with _ModuleFaults(module.name):
                        steps = 1
                        if offloaded is not None:
                            update, compute_s = yield from self._on_worker(
                                module.name, priority, offloaded.compute,
                                offloaded.read(self.now_s()))
                        elif batched is not None:
                            steps = self._quiet_steps(period)
                            started = time.perf_counter()
                            batched.step_ticks(self.now_s(), steps, period / self.tick_hz)
                            compute_s = time.perf_counter() - started
                            update = None
                            k += steps - 1
                        else:
                            started = time.perf_counter()
                            update = module.step(self.now_s())
                            compute_s = time.perf_counter() - started
                        timing.record(lag, compute_s, self.now_s(), steps)
                        if beats:
                            self._kinematics_beat_wall_s = time.monotonic()
                        if update is not None:
                            if latency:
                                yield _AtTick(self.env, latency, priority)
                            update()
                k += 1
                delay = k * period - int(self.env.now)
                if delay < 1:  # still computing at the due tick: skip to the next one
                    due = int(self.env.now) // period + 1
                    timing.missed_starts += due - k
                    k = due
                    delay = k * period - int(self.env.now)
                yield _AtTick(self.env, delay, priority)

        self.env.process(process())

    def _quiet_steps(self, period: int) -> int:
        """How many steps of a module of ``period`` ticks, from now on, come before any other
        scheduled event (at least the one due now)."""
        next_event = self.env.peek()
        now = int(self.env.now)
        if next_event <= now:
            return 1
        return max(1, math.ceil((next_event - now) / period))

    def _on_worker(self, name: str, priority: int, work: Callable[[Any], Any], argument: Any
                   ) -> Generator[Event, Any, tuple[Any, float]]:
        """Run ``work(argument)`` on a worker; poll each tick until it is done. Returns its
        result and its compute time (s); re-raises what it raised."""
        assert self._pool is not None, "workers exist only while a realtime run lasts"

        def timed() -> tuple[Any, float]:
            started = time.perf_counter()
            try:
                result = work(argument)
            except Exception as error:
                error.oemtwin_wall_s = time.monotonic()  # type: ignore[attr-defined]
                raise
            return result, time.perf_counter() - started

        now = time.monotonic()
        key = id(timed)
        self.deadlines[key] = Deadline(name, "module_stalled", now, now + self.module_timeout_s)
        future: Future = self._pool.submit(timed)
        try:
            while not future.done():
                yield _AtTick(self.env, 1, priority)
        finally:
            del self.deadlines[key]
        return future.result()

    def compute(self, name: str, work: Callable[[], Any]) -> Generator[Event, Any, Any]:
        """For a module written as a process: ``work()`` inline in simulated time, on a worker
        in wall-clock time (the process yields meanwhile). Returns its result."""
        timing = self.timings.setdefault(name, ModuleTiming())
        lag = self._lag_s()
        if self.realtime:
            result, compute_s = yield from self._on_worker(name, 0, lambda _none: work(), None)
        else:
            started = time.perf_counter()
            result = work()
            compute_s = time.perf_counter() - started
        timing.record(lag, compute_s, self.now_s())
        return result

    def prefetch(self, work: Callable[[], Any]) -> None:
        """Wall-clock runs: start ``work()`` on a worker and do not wait for it (its result is
        a cache that a module fills itself otherwise; its errors are that module's to meet).
        Simulated runs: nothing."""
        if self.realtime and self._pool is not None:
            self._pool.submit(work)

    def add_process(self, name: str, body: Callable[[], Generator[Event, Any, None]]) -> None:
        """A module written as its own simpy process (for example, stage motion)."""
        self.timings.setdefault(name, ModuleTiming())

        def guarded() -> Generator[Event, Any, None]:
            with _ModuleFaults(name):
                yield from body()

        self.env.process(guarded())

    # ------------------------------------------------------------------ watchdog's view
    def kinematics_heartbeat_wall_s(self) -> float | None:
        """Monotonic wall time of the last kinematics step, or None before the first."""
        return self._kinematics_beat_wall_s

    def request_stop(self, cause: str, detail: str) -> None:
        """Ask the run to end at its next tick (any thread; the first request wins)."""
        if self._stop_request is None:
            self._stop_request = (cause, detail)

    @property
    def stop_request(self) -> tuple[str, str] | None:
        return self._stop_request

    def _guard(self) -> Generator[Event, Any, None]:
        """Wall-clock runs: end the run at the first tick after a stop request."""
        while True:
            if self._stop_request is not None:
                raise RunStopped(*self._stop_request)
            yield _AtTick(self.env, 1, 0)

    # ------------------------------------------------------------------ running
    def finish(self) -> None:
        if not self.finished.triggered:
            self.finished.succeed()

    def run(self, limit_s: float) -> float:
        """Run until :meth:`finish` or ``limit_s``; returns the loop's end time (s).

        What a module raises ends the run and propagates to the caller, as does
        :class:`RunStopped` after :meth:`request_stop`.
        """
        # The limit fires before any module due at that tick (priority 0): a run of T s
        # runs every module on [0, T).
        limit = _AtTick(self.env, self.ticks(limit_s), 0)
        self.finished.callbacks.append(StopSimulation.callback)
        thresholds = gc.get_threshold()
        if self.realtime:
            # A full collection walks every object (the roadmap, the map) and takes tens of
            # ms, which the 500 Hz loop cannot lose: collect now, before the clock starts, keep
            # what set-up made out of the collector's way, and collect the oldest generation
            # only while the modules are paused (stage moves). Young generations still collect
            # as usual (< 2 ms).
            gc.collect()
            gc.freeze()
            gc.set_threshold(thresholds[0], thresholds[1], 1 << 30)
            self.env.process(self._guard())
            # Workers compute at normal priority even when the control thread runs at SCHED_FIFO.
            self._pool = ThreadPoolExecutor(max_workers=self.workers, thread_name_prefix="oemtwin-module",
                                            initializer=normal_priority)
            assert isinstance(self.env, simpy.rt.RealtimeEnvironment)
            self.env.sync()  # the wall clock starts now
        self._started = True
        self.resumed_wall_s = self._paused_since_wall_s = time.monotonic()
        try:
            self.env.run(until=limit)
        finally:
            if self.realtime:
                gc.set_threshold(*thresholds)
                gc.unfreeze()
            if self._pool is not None:
                # A worker stuck in a device call is not waited for: the run has ended.
                self._pool.shutdown(wait=False, cancel_futures=True)
        return self.now_s()

    def timing_report(self, run_wall_s: float) -> dict[str, dict[str, float]]:
        """Each module's figures; rates over the wall time in which it was due to run."""
        if self._paused:  # the run ended paused
            self.paused = False
        running_wall_s = max(run_wall_s - self.paused_wall_s, 0.0)
        return {name: t.as_dict(run_wall_s if name in self.unpaused_modules or name == "stage_planning"
                                else running_wall_s)
                for name, t in sorted(self.timings.items())}


class _ModuleFaults:
    """Turns what a module raises into a :class:`Fault` that names the module: a device that
    did not answer is ``device_timeout``, a device's error ``device_error``, anything else
    ``module_exception``."""

    def __init__(self, module: str) -> None:
        self.module = module

    def __enter__(self) -> None:
        return None

    def __exit__(self, kind: type[BaseException] | None, error: BaseException | None,
                 _traceback: TracebackType | None) -> Literal[False]:
        if error is None or isinstance(error, (Fault, RunStopped, GeneratorExit)) or not isinstance(
                error, Exception):
            return False
        cause = ("device_timeout" if isinstance(error, DeviceTimeout) else
                 "device_error" if isinstance(error, DeviceError) else "module_exception")
        raise Fault(cause, f"{self.module}: {type(error).__name__}: {error}",
                    getattr(error, "oemtwin_wall_s", None)) from error


def fifo_priority(level: int = 10) -> str | None:
    """Put the calling thread at SCHED_FIFO ``level``; None when done, else why not.

    Against other processes on the same cores (the twin's rendering, a viewer), a 500 Hz
    loop at real-time priority keeps its lag far lower than at normal priority.
    """
    if not hasattr(os, "sched_setscheduler"):
        return "this system has no SCHED_FIFO"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(level))
    except PermissionError:
        return ("no privilege for SCHED_FIFO (run as root, or grant CAP_SYS_NICE or an rtprio "
                "limit in /etc/security/limits.conf)")
    return None


def normal_priority() -> None:
    """Put the calling thread back at SCHED_OTHER (threads inherit their creator's policy)."""
    if hasattr(os, "sched_setscheduler") and os.sched_getscheduler(0) != os.SCHED_OTHER:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
