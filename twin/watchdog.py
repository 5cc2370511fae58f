"""The watchdog of a wall-clock run: a thread that trips the interlock when a bound is crossed.

Every ``1 / realtime.watchdog_hz`` s it checks, on the wall clock:

* device calls in progress (every call of the loop goes through
  :class:`GuardedDevice`) and worker computations past their deadline;
* the kinematics heartbeat: no step for ``max_lag_periods`` periods while the
  modules run (the control thread is stuck);
* with vision, the last new camera frame: none for ``frame_gap_periods``
  perception periods while perception runs.

A trip switches the field off from the watchdog's own thread (the control
thread may be the one that hangs) and asks the scheduler to stop the run.
"""

from __future__ import annotations

import functools
import itertools
import threading
import time
from collections.abc import Callable
from typing import Any

from twin.engine import Deadline, Scheduler
from twin.interlock import SafetyInterlock

_CALLS = itertools.count(1)


class GuardedDevice:
    """A device whose every method call must return within ``timeout_s`` (wall clock).

    Calls register a deadline with the scheduler while they last; the watchdog
    trips the interlock with ``device_timeout`` when one is passed, even if the
    call never returns.
    """

    def __init__(self, device: Any, label: str, timeout_s: float, scheduler: Scheduler) -> None:
        self._device = device
        self._label = label
        self._timeout_s = timeout_s
        self._deadlines = scheduler.deadlines

    def __getattr__(self, name: str) -> Any:
        attribute = getattr(self._device, name)
        if not callable(attribute) or name.startswith("_"):
            return attribute
        label, timeout_s, deadlines = self._label, self._timeout_s, self._deadlines

        @functools.wraps(attribute)
        def guarded(*args: Any, **kwargs: Any) -> Any:
            started = time.monotonic()
            key = -next(_CALLS)  # negative: apart from the scheduler's keys (ids, positive)
            deadlines[key] = Deadline(f"{label}.{name}", "device_timeout", started, started + timeout_s)
            try:
                return attribute(*args, **kwargs)
            finally:
                deadlines.pop(key, None)

        setattr(self, name, guarded)  # later calls skip __getattr__
        return guarded


class Watchdog:
    """Checks the bounds of a wall-clock run on its own thread (see the module docstring)."""

    def __init__(self, scheduler: Scheduler, interlock: SafetyInterlock, check_hz: float,
                 kinematics_bound_s: float, frame_gap_s: float | None,
                 last_frame_wall_s: Callable[[], float | None] | None) -> None:
        self.scheduler = scheduler
        self.interlock = interlock
        self.period_s = 1.0 / check_hz
        self.kinematics_bound_s = kinematics_bound_s
        self.frame_gap_s = frame_gap_s
        self.last_frame_wall_s = last_frame_wall_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="oemtwin-watchdog", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)

    def _trip(self, cause: str, detail: str, fault_wall_s: float) -> None:
        self.interlock.trip(cause, detail, fault_wall_s)
        self.scheduler.request_stop(cause, detail)

    def check(self, now_wall_s: float) -> bool:
        """One round of checks at ``now_wall_s`` (monotonic s); True when it tripped."""
        s = self.scheduler
        for deadline in list(s.deadlines.values()):
            if now_wall_s > deadline.due_wall_s:
                self._trip(deadline.cause, f"{deadline.what} took longer than "
                           f"{deadline.due_wall_s - deadline.started_wall_s:.3f} s",
                           deadline.due_wall_s)
                return True
        if s.paused:
            return False
        running_since = s.resumed_wall_s
        if running_since is None:
            return False
        frame = self.last_frame_wall_s() if self.last_frame_wall_s is not None else None
        for last, bound_s, cause, what in (
                (s.kinematics_heartbeat_wall_s(), self.kinematics_bound_s, "kinematics_lag",
                 "kinematics step"),
                (frame, self.frame_gap_s, "frame_gap", "new camera frame")):
            # Counted from the later of the last event and the modules' resumption.
            if last is not None and bound_s is not None:
                due = max(last, running_since) + bound_s
                if now_wall_s > due:
                    self._trip(cause, f"no {what} for more than {bound_s:.3f} s", due)
                    return True
        return False

    def _run(self) -> None:
        while not self._stop.wait(self.period_s):
            if self.interlock.tripped:
                self.scheduler.request_stop(self.interlock.trip_record.cause,  # type: ignore[union-attr]
                                            self.interlock.trip_record.detail)  # type: ignore[union-attr]
                return
            if self.check(time.monotonic()):
                return
