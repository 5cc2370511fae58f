"""The clock and the scheduler: every module is a simpy process at its own rate.

Time runs in integer ticks (``tick_hz`` per second) so that periodic modules
never drift (a float clock after 850,000 steps of 1/500 s is off by 3e-8 s).
Simulated time uses :class:`simpy.Environment`; wall-clock time uses
:class:`simpy.rt.RealtimeEnvironment` with one tick = 1/tick_hz s: the same
processes, the same order. Modules due at the same tick run in the order
they were added (their simpy event priority), never in an order that depends
on scheduling history.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Generator
from dataclasses import dataclass, field
from typing import Any, Protocol

import simpy
import simpy.rt
from simpy.core import StopSimulation
from simpy.events import Event


class Module(Protocol):
    """A periodic module of the control framework.

    ``step(now_s)`` reads a consistent view of the shared state (nothing else
    runs while it does) and returns an update to apply, or None. The scheduler
    applies the update after the module's simulated compute latency. A module
    is skipped while the stage moves unless ``runs_during_stage_motion``.
    """

    name: str

    def step(self, now_s: float) -> Callable[[], None] | None: ...


class _AtTick(Event):
    """A timeout whose ties at one tick break by ``priority`` (lower first)."""

    def __init__(self, env: simpy.Environment, delay: int, priority: int) -> None:
        super().__init__(env)
        self._ok = True
        self._value = None
        env.schedule(self, priority, delay)


@dataclass
class ModuleTiming:
    """Wall-clock figures of one module (for timing.json; never for results)."""

    calls: int = 0
    wall_s: float = 0.0
    lag_s_sum: float = 0.0
    lag_s_max: float = 0.0

    def as_dict(self, wall_elapsed_s: float) -> dict[str, float]:
        return {
            "calls": self.calls,
            "wall_s": round(self.wall_s, 6),
            "achieved_rate_hz": round(self.calls / wall_elapsed_s, 4) if wall_elapsed_s > 0 else 0.0,
            "mean_lag_s": round(self.lag_s_sum / self.calls, 6) if self.calls else 0.0,
            "max_lag_s": round(self.lag_s_max, 6),
        }


@dataclass
class Scheduler:
    """Runs modules at their rates on one clock; pauses them while the stage moves."""

    tick_hz: float
    realtime: bool = False
    env: simpy.Environment = field(init=False)
    paused: bool = False
    timings: dict[str, ModuleTiming] = field(default_factory=dict)
    _count: int = 0
    _wall_start: float = 0.0

    def __post_init__(self) -> None:
        if self.realtime:
            self.env = simpy.rt.RealtimeEnvironment(factor=1.0 / self.tick_hz, strict=False)
        else:
            self.env = simpy.Environment()
        self.finished = self.env.event()

    def now_s(self) -> float:
        return float(self.env.now) / self.tick_hz

    def ticks(self, seconds: float) -> int:
        return int(round(seconds * self.tick_hz))

    def _lag_s(self) -> float:
        if not self.realtime:
            return 0.0
        return max(0.0, time.perf_counter() - self._wall_start - self.now_s())

    def wait(self, seconds: float, priority: int = 1) -> Event:
        return _AtTick(self.env, max(1, self.ticks(seconds)), priority)

    def add(self, module: Module, rate_hz: float, latency_s: float = 0.0,
            runs_during_stage_motion: bool = False) -> None:
        """Run ``module.step`` every 1/rate_hz s, on whole ticks, from tick 0."""
        period = self.ticks(1.0 / rate_hz)
        latency = self.ticks(latency_s)
        priority = 1 + self._count
        self._count += 1
        timing = self.timings.setdefault(module.name, ModuleTiming())

        def process() -> Generator[Event, Any, None]:
            k = 0
            while True:
                if runs_during_stage_motion or not self.paused:
                    lag = self._lag_s()
                    started = time.perf_counter()
                    update = module.step(self.now_s())
                    timing.wall_s += time.perf_counter() - started
                    timing.calls += 1
                    timing.lag_s_sum += lag
                    timing.lag_s_max = max(timing.lag_s_max, lag)
                    if update is not None:
                        if latency:
                            yield _AtTick(self.env, latency, priority)
                        update()
                k += 1
                delay = k * period - int(self.env.now)
                if delay < 1:  # a latency longer than the period: skip to the next due tick
                    k = int(self.env.now) // period + 1
                    delay = k * period - int(self.env.now)
                yield _AtTick(self.env, delay, priority)

        self.env.process(process())

    def add_process(self, name: str, body: Callable[[], Generator[Event, Any, None]]) -> None:
        """A module written as its own simpy process (for example, stage motion)."""
        self.timings.setdefault(name, ModuleTiming())
        self.env.process(body())

    def finish(self) -> None:
        if not self.finished.triggered:
            self.finished.succeed()

    def run(self, limit_s: float) -> float:
        """Run until :meth:`finish` or ``limit_s``; returns the simulated end time (s)."""
        # The limit fires before any module due at that tick (priority 0): a run of T s
        # runs every module on [0, T).
        limit = _AtTick(self.env, self.ticks(limit_s), 0)
        self.finished.callbacks.append(StopSimulation.callback)
        self._wall_start = time.perf_counter()
        if self.realtime:
            self.env.sync()
        self.env.run(until=limit)
        return self.now_s()
