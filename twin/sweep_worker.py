"""One run of a sweep in a fresh Python process, its record returned as bytes.

Every executor (local processes, Dask workers) runs a sweep's runs through
:func:`run_in_fresh_process`: a run's result then never depends on what ran before it in
the same process (OMPL's generator is seeded once a process, numba and module state stay
per process), and whoever asked for the run writes its record. The child (:func:`main`) reads
a pickled :class:`RunTask` on stdin and writes a pickled :class:`RunOutcome` on stdout; it exits by itself when its parent dies (a sweep killed with
SIGKILL leaves no orphan that writes afterwards).
"""

from __future__ import annotations

import os
import pickle
import signal
import subprocess
import sys
import tempfile
import threading
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

from scenarios import Scenario

_PARENT_POLL_S = 0.2
# The child imports this module by name (under ``python -m`` it would be __main__, and the
# outcome that it pickles would name a class that its parent cannot find).
_CHILD = "import sys; from twin.sweep_worker import main; sys.exit(main())"
_live: set[subprocess.Popen[bytes]] = set()  # runs' processes, for kill_running
_live_lock = threading.Lock()


@dataclass(frozen=True)
class RunTask:
    scenario: Scenario
    seed: int


@dataclass
class RunOutcome:
    """A finished run's record files (name -> bytes), or why there is none."""

    seed: int
    files: dict[str, bytes] = field(default_factory=dict)
    error: str | None = None  # one line; None when the run finished
    detail: str = ""  # the traceback or the process's last words
    written: bool = False  # the record is in place already (written where the run ran)

    @property
    def failed(self) -> bool:
        return self.error is not None


def _run_here(task: RunTask) -> RunOutcome:
    from twin.run import run_scenario

    with tempfile.TemporaryDirectory(prefix="oemtwin-run-") as temporary:
        out = Path(temporary) / "record"
        try:
            run_scenario(task.scenario, task.seed, out)
        except Exception as exc:  # noqa: BLE001 -- whatever a run raises is its outcome
            return RunOutcome(task.seed, error=f"{type(exc).__name__}: {exc}".splitlines()[0],
                              detail=traceback.format_exc())
        files = {str(p.relative_to(out)): p.read_bytes() for p in sorted(out.rglob("*"))
                 if p.is_file()}
    return RunOutcome(task.seed, files=files)


def _exit_with_parent() -> None:
    parent = os.getppid()

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(_PARENT_POLL_S)
        os._exit(1)

    threading.Thread(target=watch, daemon=True, name="parent-watch").start()


def main() -> int:
    _exit_with_parent()
    result_stream = os.fdopen(os.dup(sys.stdout.fileno()), "wb")
    os.dup2(sys.stderr.fileno(), sys.stdout.fileno())  # stray prints must not corrupt the result
    task = pickle.load(sys.stdin.buffer)
    outcome = _run_here(task)
    pickle.dump(outcome, result_stream, protocol=pickle.HIGHEST_PROTOCOL)
    result_stream.close()
    return 0


def run_in_fresh_process(task: RunTask) -> RunOutcome:
    """Run ``task`` in a new interpreter; a run that raises or a process that dies is an
    outcome with ``error`` set, never an exception."""
    process = subprocess.Popen([sys.executable, "-c", _CHILD], stdin=subprocess.PIPE,
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    with _live_lock:
        _live.add(process)
    try:
        stdout, stderr = process.communicate(pickle.dumps(task, protocol=pickle.HIGHEST_PROTOCOL))
    except BaseException:
        process.kill()
        process.wait()
        raise
    finally:
        with _live_lock:
            _live.discard(process)
    if process.returncode == 0 and stdout:
        outcome: RunOutcome = pickle.loads(stdout)
        return outcome
    code = process.returncode
    how = (f"killed by {signal.Signals(-code).name}" if code < 0 and -code in signal.valid_signals()
           else f"exited with status {code}")
    last = stderr.decode("utf-8", "replace").strip().splitlines()[-20:]
    return RunOutcome(task.seed, error=f"the run's process {how}", detail="\n".join(last))


def kill_running() -> None:
    """Kill the processes of the runs that are under way in this process (an interrupted sweep)."""
    with _live_lock:
        for process in _live:
            process.kill()

