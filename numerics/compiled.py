"""Numba's ``njit`` with an on-disk cache that processes may share while they compile.

Numba's cache (``cache=True``) is not safe when two processes compile the same function at
once: each reads the function's index, picks the first free data-file number and writes
index and data separately, so one process's index can name the other's machine code for
another signature (numba issue #10128). A call of that signature then runs code compiled
for other argument types: a wrong number or a crash, from then on for every process that
loads the cache. A sweep's runs start together, often on a cache that an install or an
edit has just made cold, so this is not rare here.

:func:`cached_njit` compiles as ``numba.njit(cache=True, ...)`` does, but each compile
(cache lookup, compilation and save, callees compiled on the way included) holds one lock
file shared by every process of this user on this machine, so the index and data files
are only ever read and written by one process at a time. Warm calls never take it.
"""

from __future__ import annotations

import os
import sys
import tempfile
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any, TypeVar

import numba
from numba.core.dispatcher import Dispatcher

try:
    import fcntl
except ImportError:  # not POSIX: numba's own behaviour, unlocked
    fcntl = None  # type: ignore[assignment]

F = TypeVar("F", bound=Callable[..., Any])

LOCK_PATH = Path(tempfile.gettempdir()) / f"oemtwin-numba-cache-{getattr(os, 'getuid', int)()}.lock"
_DISPATCHERS: list[Dispatcher] = []  # every cached_njit function, in definition order
_process_lock = threading.RLock()  # the file lock is per process: threads nest through this
_depth = 0
_lock_fd = -1


@contextmanager
def cache_lock() -> Iterator[None]:
    """Hold the machine-wide compile lock (re-entrant within a process)."""
    global _depth, _lock_fd
    with _process_lock:
        if _depth == 0:
            _lock_fd = _open_lock()
            if _lock_fd >= 0:
                try:
                    fcntl.flock(_lock_fd, fcntl.LOCK_EX)
                except BaseException:
                    os.close(_lock_fd)
                    raise
        _depth += 1
        try:
            yield
        finally:
            _depth -= 1
            if _depth == 0 and _lock_fd >= 0:
                os.close(_lock_fd)  # closing the descriptor releases the lock
                _lock_fd = -1


_warned = False


def _open_lock() -> int:
    """The lock file's descriptor, or -1 (said once on stderr) where there can be none: a
    platform without flock, or a temporary directory that cannot hold the file. Compiling
    goes on unlocked then, as numba does by itself."""
    global _warned
    if fcntl is None:
        return -1
    try:
        # Read-only is enough for flock, and lets the file's mode be whatever it is.
        return os.open(LOCK_PATH, os.O_RDONLY | os.O_CREAT, 0o600)
    except OSError as error:
        if not _warned:
            _warned = True
            print(f"oemtwin: cannot open the compile lock {LOCK_PATH} ({error.strerror}): "
                  "compiling without it, so processes that compile at once may spoil numba's "
                  "cache", file=sys.stderr)
        return -1


def _locked(dispatcher: Dispatcher) -> Dispatcher:
    unlocked_compile = dispatcher.compile

    def compile_under_lock(sig: Any) -> Any:
        with cache_lock():
            return unlocked_compile(sig)

    # Every path to a new overload (a call, a caller's typing, a recompile) goes through
    # the dispatcher's compile method, so an instance attribute covers them all.
    dispatcher.compile = compile_under_lock  # type: ignore[method-assign]
    dispatcher.compiles_under_cache_lock = True  # type: ignore[attr-defined]
    return dispatcher


def cached_njit(**options: Any) -> Callable[[F], F]:
    """``numba.njit(cache=True, **options)`` whose compilations hold :func:`cache_lock`."""
    if "cache" in options:
        raise TypeError("cached_njit always caches; do not pass cache=")

    def decorate(function: F) -> F:
        dispatcher = _locked(numba.njit(cache=True, **options)(function))
        _DISPATCHERS.append(dispatcher)
        return dispatcher  # type: ignore[return-value]

    return decorate


def load_cached_overloads() -> int:
    """Load into this process every overload that numba's cache holds, for this machine, of
    every :func:`cached_njit` function defined so far; returns how many. A process that
    forks workers calls it once, so that no worker loads them again (about half a second a
    run); nothing is compiled that the cache does not list."""
    loaded = 0
    for dispatcher in _DISPATCHERS:
        magic = dispatcher.targetctx.codegen().magic_tuple()  # type: ignore[attr-defined]
        try:
            with cache_lock():
                index = dispatcher._cache._cache_file._load_index()  # type: ignore[attr-defined]
            for key in index:
                signature, machine = key[0], key[1]
                if machine == magic:  # a cache shared with other CPUs lists theirs too
                    dispatcher.compile(signature)
                    loaded += 1
        except Exception:  # noqa: BLE001, S112 -- a head start only: an entry that does not
            continue  # load here is loaded, compiled or reported by the run that calls it
    return loaded
