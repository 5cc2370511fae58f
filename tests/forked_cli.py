"""``oemtwin ARGS`` in a process of its own, forked from a warm fork server (the suite's).

A fresh interpreter pays 1.3 to 2.5 s before the command does anything: the interpreter's
start, the imports (OpenCV, scipy, OMPL, OR-Tools, numba) and numba's loading of the
compiled kernels from its cache. The suite starts well over a hundred commands: forking
them saves about a sixth of its CPU time. Each command still runs in a process of its own,
as a user's does (its own OMPL generator, module state, signal handlers, exit status,
stdout and stderr), but forked from a server that has imported all of that once and run nothing
(``multiprocessing``'s forkserver, the one that sweeps use: ``twin.sweep_worker``); a
forked run's records are a fresh interpreter's bytes (tests/test_sweeps.py).

What a fork cannot give stays with a fresh interpreter (:func:`needs_fresh_interpreter`):
another environment (a variable read at start, such as ``PYTHONHASHSEED`` or
``OPENCV_FOR_THREADS_NUM``, would not take effect), and what only the interpreter's start
or end does (which modules a command imports, what prints at interpreter exit): those
tests call ``subprocess`` themselves or pass ``fresh=True``.
"""

from __future__ import annotations

import atexit
import multiprocessing
import os
import subprocess
import sys
import tempfile
import traceback
from pathlib import Path

import twin.cli
import twin.run  # as the server's preload does: its imports set variables (below)
import twin.sweep_worker  # it sets the fork server's preload list: extended below

_FORK_SERVER = multiprocessing.get_context("forkserver")
_FORK_SERVER.set_forkserver_preload([*twin.sweep_worker.FORK_SERVER_PRELOAD, "tests.forked_cli"])
# Read only when used, so a forked command takes them over from its caller: pytest's name
# of the running test, and the search path (pymmcore-plus adds Micro-Manager's folder to it).
_READ_WHEN_USED = ("PYTEST_CURRENT_TEST", "PATH")


def _environment(env: dict[str, str] | os._Environ[str]) -> dict[str, str]:
    return {name: value for name, value in env.items() if name not in _READ_WHEN_USED}


# The environment that the fork server has once its preload is imported: the same imports
# here first, since some set variables (OpenCV LD_LIBRARY_PATH, threadpoolctl
# KMP_DUPLICATE_LIB_OK), and a later comparison would otherwise send every command fresh.
_ENVIRONMENT_AT_IMPORT = _environment(os.environ)


def needs_fresh_interpreter(env: dict[str, str] | None) -> bool:
    """True when a forked command would not see the environment that it is asked to run in."""
    return _environment(os.environ if env is None else env) != _ENVIRONMENT_AT_IMPORT


def _child(args: list[str], cwd: str | None, stdout_path: str, stderr_path: str,
           environment: dict[str, str]) -> None:
    """The command's body in the forked process: its exit status is the process's."""
    os.environ.clear()
    os.environ.update(environment)
    for path, stream in ((stdout_path, 1), (stderr_path, 2)):
        descriptor = os.open(path, os.O_WRONLY | os.O_APPEND)
        os.dup2(descriptor, stream)
        os.close(descriptor)
    if cwd is not None:
        os.chdir(cwd)
    sys.argv = [twin.cli.__file__, *args]
    try:
        code = twin.cli.entry()
    except SystemExit as exit_:
        code = exit_.code if isinstance(exit_.code, int) else (0 if exit_.code is None else 1)
        if isinstance(exit_.code, str):
            print(exit_.code, file=sys.stderr)
    except BaseException:  # noqa: BLE001 -- as the interpreter does: a traceback, status 1
        traceback.print_exc()
        code = 1
    atexit._run_exitfuncs()  # what the interpreter runs at exit (the interlock's last word)
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


def run(args: list[str], timeout: float, cwd: str | os.PathLike[str] | None = None,
        ) -> subprocess.CompletedProcess[str]:
    """``oemtwin ARGS`` forked from the warm server, as ``subprocess.run(..., text=True,
    capture_output=True)`` would report it; raises subprocess.TimeoutExpired (after killing
    the process) when it runs longer than ``timeout`` seconds."""
    words = [str(a) for a in args]
    with tempfile.TemporaryDirectory(prefix="oemtwin-cli-") as temporary:
        stdout_path, stderr_path = Path(temporary) / "stdout", Path(temporary) / "stderr"
        stdout_path.touch()
        stderr_path.touch()
        process = _FORK_SERVER.Process(target=_child, name="oemtwin-cli", args=(
            words, None if cwd is None else str(cwd), str(stdout_path),
            str(stderr_path), dict(os.environ)))
        process.start()
        process.join(timeout)
        if process.exitcode is None:
            process.kill()
            process.join()
            raise subprocess.TimeoutExpired(["oemtwin", *words], timeout,
                                            stdout_path.read_text(), stderr_path.read_text())
        return subprocess.CompletedProcess(["oemtwin", *words], process.exitcode,
                                           stdout_path.read_text(), stderr_path.read_text())
