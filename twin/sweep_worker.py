"""One run of a sweep in a process of its own, its record returned as bytes.

Every run of a sweep runs in a new process: a run's result then never depends on what ran
before it (OMPL's generator is seeded once a process, numba and module state stay per
process), and whoever asked for the run writes its record. Two ways to get that process:

* :func:`run_in_forked_process` (local sweeps): forked from a warm fork server
  (``multiprocessing``'s forkserver) that has imported the simulation and loaded its
  compiled kernels once (``twin.fork_server_preload``) and run nothing, so a run does not
  pay the interpreter's start, the imports and the kernels' loading (about 1.5 s) again.
* :func:`run_in_fresh_process` (Dask workers whose daemonic processes may not fork
  children through ``multiprocessing``): a new interpreter; the child (:func:`main`) reads a
  pickled :class:`RunTask` on stdin and writes a pickled :class:`RunOutcome` on stdout.

Either child exits by itself as soon as the process that asked for it ends (a sweep killed
with SIGKILL leaves no run that computes or writes afterwards).
"""

from __future__ import annotations

import atexit
import multiprocessing
import multiprocessing.connection
import os
import pickle
import select
import signal
import subprocess
import sys
import tempfile
import threading
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from scenarios import Scenario

_REQUESTER_POLL_S = 0.2
# The child imports this module by name (under ``python -m`` it would be __main__, and the
# outcome that it pickles would name a class that its parent cannot find).
_CHILD = "import sys; from twin.sweep_worker import main; sys.exit(main())"
_live: set[subprocess.Popen[bytes] | multiprocessing.process.BaseProcess] = set()  # for kill_running
_LAST_WORDS_LINES = 20
# The fork server imports these once (it runs nothing); each run is forked from it.
FORK_SERVER_PRELOAD = ("twin.fork_server_preload", "twin.sweep_worker")
_FORK_SERVER = multiprocessing.get_context("forkserver")
_FORK_SERVER.set_forkserver_preload(list(FORK_SERVER_PRELOAD))
_live_lock = threading.Lock()
# multiprocessing's processes are not thread-safe, and a sweep starts and joins its runs from
# a thread a job: ``Process.start`` polls every child that is still listed
# (``multiprocessing.process._cleanup``), and a forked child's exit status is one message on
# its sentinel, so two threads that poll one child race for it and the loser overwrites the
# status with 255 (CPython gh-130895; 21 of 400 processes from four threads, measured here): a
# run that had finished was recorded as failed. Every start and every read of a status is
# taken under this lock, a read only once the sentinel is readable, so that none blocks.
_status_lock = threading.Lock()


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
    import cv2

    from numerics.threads import blas_on_one_thread_by_default
    from twin.run import run_scenario

    # A sweep's parallelism is its runs side by side (one a core by default): OpenCV's own
    # pool inside each would only contend for the cores (a fifth more CPU time a calibration
    # or vision run, measured) and changes no bit of a record; BLAS's likewise (a Dask
    # worker on another machine has not had the command line's say).
    cv2.setNumThreads(1)
    blas_on_one_thread_by_default()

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


def _exit_when_gone(requester_pid: int) -> None:
    """Exit (status 1) as soon as the process that asked for this run has ended: nobody is
    left to take the record, and a long run would go on computing for nothing."""

    def watch() -> None:
        try:
            handle = os.pidfd_open(requester_pid)  # readable once the process has ended
        except ProcessLookupError:
            os._exit(1)
        except (AttributeError, OSError):  # no pidfds (not Linux 5.3 or later): poll
            handle = None
        if handle is not None:
            select.select([handle], [], [])
            os._exit(1)
        while True:
            try:
                os.kill(requester_pid, 0)
            except ProcessLookupError:
                os._exit(1)
            time.sleep(_REQUESTER_POLL_S)

    threading.Thread(target=watch, daemon=True, name="requester-watch").start()


def main() -> int:
    _exit_when_gone(os.getppid())
    result_stream = os.fdopen(os.dup(sys.stdout.fileno()), "wb")
    os.dup2(sys.stderr.fileno(), sys.stdout.fileno())  # stray prints must not corrupt the result
    task = pickle.load(sys.stdin.buffer)
    outcome = _run_here(task)
    pickle.dump(outcome, result_stream, protocol=pickle.HIGHEST_PROTOCOL)
    result_stream.close()
    return 0


def _forked_main(payload: bytes, results: Any, last_words_path: str, requester_pid: int) -> None:
    """A forked run's body: the task unpickled here, the outcome sent back pickled, and
    stderr into ``last_words_path`` (the requester tells the tail when the process dies)."""
    last_words = os.open(last_words_path, os.O_WRONLY | os.O_APPEND)
    os.dup2(last_words, sys.stderr.fileno())
    os.dup2(last_words, sys.stdout.fileno())  # stray prints too
    os.close(last_words)
    # Not the parent: the fork server outlives a requester that dies while a run that it
    # forked is under way (the run holds the server's "a client is alive" pipe open).
    _exit_when_gone(requester_pid)
    outcome = _run_here(pickle.loads(payload))
    results.send_bytes(pickle.dumps(outcome, protocol=pickle.HIGHEST_PROTOCOL))
    results.close()


def run_in_forked_process(task: RunTask) -> RunOutcome:
    """Run ``task`` in a process forked from the warm fork server; a run that raises or a
    process that dies is an outcome with ``error`` set, never an exception."""
    receiver, sender = _FORK_SERVER.Pipe(duplex=False)
    descriptor, last_words_path = tempfile.mkstemp(prefix="oemtwin-run-", suffix=".stderr")
    os.close(descriptor)
    process = _FORK_SERVER.Process(
        target=_forked_main, name=f"oemtwin-run-seed-{task.seed}",
        args=(pickle.dumps(task, protocol=pickle.HIGHEST_PROTOCOL), sender, last_words_path,
              os.getpid()))
    try:
        with _status_lock:
            process.start()
        sender.close()
        with _live_lock:
            _live.add(process)
        try:
            data = receiver.recv_bytes()
        except EOFError:  # the process died before it answered
            data = b""
        exitcode = _join(process)
        if exitcode == 0 and data:
            outcome: RunOutcome = pickle.loads(data)
            return outcome
        last = Path(last_words_path).read_text("utf-8", "replace").strip().splitlines()
        return RunOutcome(task.seed, error=f"the run's process {_how_it_ended(exitcode)}",
                          detail="\n".join(last[-_LAST_WORDS_LINES:]))
    except BaseException:
        if process.pid is not None:  # started: it may run still
            process.kill()
            _join(process)
        raise
    finally:
        with _live_lock:
            _live.discard(process)
        receiver.close()
        os.unlink(last_words_path)


def _join(process: multiprocessing.process.BaseProcess) -> int | None:
    """``process``'s exit status, once it has ended (read under ``_status_lock``)."""
    multiprocessing.connection.wait([process.sentinel])
    with _status_lock:
        process.join()  # does not block: the process has ended
    return process.exitcode


def _how_it_ended(code: int | None) -> str:
    if code is not None and code < 0 and -code in signal.valid_signals():
        return f"killed by {signal.Signals(-code).name}"
    return f"exited with status {code}"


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
    last = stderr.decode("utf-8", "replace").strip().splitlines()[-_LAST_WORDS_LINES:]
    return RunOutcome(task.seed, error=f"the run's process {_how_it_ended(process.returncode)}",
                      detail="\n".join(last))


def kill_running() -> None:
    """Kill the processes of the runs that are under way in this process (an interrupted sweep)."""
    with _live_lock:
        for process in _live:
            process.kill()


# A process that exits with runs under way (a Dask worker that its nanny closes) kills them
# first: multiprocessing would otherwise wait at exit for a forked run, which itself waits
# for its fork server, which waits for this process. (atexit calls the handlers registered
# last first: this one before multiprocessing's.)
atexit.register(kill_running)

