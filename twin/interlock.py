"""The safety interlock: the one owner of the field generator's output.

On a real rig the function generator drives electrodes under somebody's
sample. Rules:

* Only :meth:`SafetyInterlock.switch_on` switches the field on, and only
  while the interlock is armed and has not tripped. A run arms a new
  interlock when it starts.
* The field is off while the stage moves (III-I) and before every DMD image.
* A fault trips it: the field is switched off at once (through the
  generator's most direct path, :meth:`FieldGenerator.emergency_off`) and
  stays off (latched) for the rest of the run. Faults: an exception in a
  module or a device call; a device call or a worker's computation past its
  timeout; no new camera frame for ``realtime.frame_gap_periods`` perception
  periods; kinematics later than ``realtime.max_lag_periods`` periods; a stage
  that does not settle; a field generator whose read-back disagrees; SIGINT or
  SIGTERM; process exit while the field is on (``atexit``).
* Each trip is an ``interlock_trip`` event with its cause, its detail and the
  wall time from the fault to the field being off; the run then ends with a
  complete record whose ``aborted`` says why.

Exit statuses of ``oemtwin run``: 3 after a fault, 130 after SIGINT, 143 after
SIGTERM (see :data:`EXIT_STATUS`).
"""

from __future__ import annotations

import atexit
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from hardware.interfaces import FieldGenerator
from twin.events import EventLog

EXIT_FAULT = 3
EXIT_SIGINT = 130
EXIT_SIGTERM = 143


def exit_status(cause: str) -> int:
    """The command's exit status for a run that the interlock ended with ``cause``."""
    return {"signal_SIGINT": EXIT_SIGINT, "signal_SIGTERM": EXIT_SIGTERM}.get(cause, EXIT_FAULT)


class Fault(Exception):
    """A fault that ends the run: the interlock trips with ``cause``."""

    def __init__(self, cause: str, detail: str, wall_s: float | None = None) -> None:
        wall_s = time.monotonic() if wall_s is None else wall_s  # when it happened
        # simpy re-raises a process's exception as type(e)(*e.args): keep all in args
        super().__init__(cause, detail, wall_s)
        self.cause = cause
        self.detail = detail
        self.wall_s = wall_s

    def __str__(self) -> str:
        return f"{self.cause}: {self.detail}"


class FieldRefused(Exception):
    """``switch_on`` while the interlock is not armed or has tripped."""


@dataclass(frozen=True)
class Trip:
    cause: str
    detail: str
    at_s: float  # the loop's time of the trip
    fault_to_off_s: float | None  # wall s from the fault to the field being off (None: unknown)
    field_off_confirmed: bool


class SafetyInterlock:
    """Owns ``field``; thread-safe (the watchdog and signal handlers trip it too).

    ``clock_s`` is the loop's clock for event times; ``record_wall`` puts the wall
    figure of a trip into its event (wall-clock runs; simulated runs keep wall
    times out of their records).
    """

    def __init__(self, field: FieldGenerator, events: EventLog, clock_s: Callable[[], float],
                 record_wall: bool) -> None:
        self._field = field
        self._events = events
        self._clock_s = clock_s
        self._record_wall = record_wall
        self._lock = threading.RLock()
        self._armed = False
        self.trip_record: Trip | None = None
        self.field_on = False  # what the interlock last commanded
        self.switches: list[tuple[float, bool, str]] = []  # (loop s, on, reason)
        atexit.register(self._at_exit)

    @property
    def tripped(self) -> bool:
        return self.trip_record is not None

    def arm(self) -> None:
        """A new run may switch the field on from now (once per interlock: a trip latches).
        The field starts off, whatever state the generator was left in."""
        with self._lock:
            if self.tripped:
                raise FieldRefused("the interlock has tripped; a new run arms a new one")
        self.switch_off("armed")
        with self._lock:
            self._armed = True

    def switch_on(self, reason: str) -> None:
        """Switch the field on; raises FieldRefused when not armed or tripped.

        The device call is made outside the interlock's lock, so that a trip never waits
        for a generator that hangs; a trip that lands meanwhile wins (off again)."""
        with self._lock:
            if not self._armed or self.tripped:
                raise FieldRefused(f"field on ({reason}) refused: the interlock is "
                                   f"{'tripped' if self.tripped else 'not armed'}")
        self._field.set_output(True)
        with self._lock:
            if self.tripped:
                self._field.emergency_off()
                raise FieldRefused(f"field on ({reason}) overtaken by a trip")
            self._switched(True, reason)

    def switch_off(self, reason: str) -> None:
        self._field.set_output(False)
        with self._lock:
            self._switched(False, reason)

    def read_back(self) -> bool:
        """The generator's output as it reports it (any thread)."""
        return bool(self._field.get_output())

    def _switched(self, on: bool, reason: str) -> None:
        self.field_on = on
        t = self._clock_s()
        self.switches.append((t, on, reason))
        self._events.add(t, "field", on=on, reason=reason)

    def trip(self, cause: str, detail: str, fault_wall_s: float | None = None) -> Trip:
        """Field off now, latched; the first trip's cause is the run's. Any thread.

        ``fault_wall_s``: when the fault happened (``time.monotonic()``), if known
        before this call; else the call's start is taken.
        """
        started = time.monotonic() if fault_wall_s is None else fault_wall_s
        with self._lock:
            if self.trip_record is not None:
                return self.trip_record
            self._armed = False
            confirmed = True
            try:
                self._field.emergency_off()
            except Exception as exc:  # noqa: BLE001 - the trip must complete whatever failed
                confirmed = False
                detail = f"{detail}; FIELD STATE UNKNOWN, the generator did not take 'off' ({exc})"
            off_wall = time.monotonic()
            self.field_on = False
            at_s = self._clock_s()
            self.trip_record = Trip(cause, detail, at_s, round(off_wall - started, 6), confirmed)
            fields: dict[str, Any] = {"cause": cause, "detail": detail,
                                      "field_off_confirmed": confirmed}
            if self._record_wall:
                fields["fault_to_off_s"] = self.trip_record.fault_to_off_s
            self.switches.append((at_s, False, f"trip: {cause}"))
            self._events.add(at_s, "interlock_trip", **fields)
            return self.trip_record

    def shutdown(self) -> None:
        """End of a run, however it ended: the field is off and the interlock disarmed."""
        with self._lock:
            self._armed = False
            if self.field_on:
                self.switch_off("run ended")
        atexit.unregister(self._at_exit)

    def _at_exit(self) -> None:
        # The interpreter is leaving with a run that did not shut down: off, by the direct path.
        if self.field_on or self._armed:
            self._armed = False
            self.field_on = False
            self._field.emergency_off()

    def aborted(self) -> dict[str, Any] | None:
        """``result.json``'s ``aborted``: {cause, at_s, detail}, or None for a run not tripped."""
        if self.trip_record is None:
            return None
        t = self.trip_record
        return {"cause": t.cause, "at_s": round(t.at_s, 6), "detail": t.detail,
                "field_off_confirmed": t.field_off_confirmed}


class FieldReadback:
    """A module of wall-clock runs (``realtime.field_check_hz``): the generator's output, read
    back on a worker, must be what the interlock last commanded; a mismatch is a fault."""

    name = "field_check"

    def __init__(self, interlock: SafetyInterlock) -> None:
        self.interlock = interlock

    def read(self, _now_s: float) -> tuple[bool, int]:
        return self.interlock.field_on, len(self.interlock.switches)

    def compute(self, snapshot: tuple[bool, int]) -> Callable[[], None]:
        actual = self.interlock.read_back()

        def apply() -> None:
            expected, switches = snapshot
            if actual != expected and len(self.interlock.switches) == switches:
                raise Fault("field_mismatch", f"the field generator reports output "
                            f"{'on' if actual else 'off'}, the interlock commanded "
                            f"{'on' if expected else 'off'}")

        return apply

    def step(self, now_s: float) -> Callable[[], None]:
        return self.compute(self.read(now_s))
