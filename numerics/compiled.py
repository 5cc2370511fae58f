"""Numba's ``njit`` with an on-disk cache that processes may share while they compile.

Numba's cache (``cache=True``) is not safe when two processes compile the same function at
once: each reads the function's index, picks the first free data-file number and writes
index and data separately, so one process's index can name the other's machine code for
another signature (numba issue #10128). A call of that signature then runs code compiled
for other argument types: a wrong number or a crash, from then on for every process that
loads the cache. A sweep's runs start together, often on a cache that an install or an
edit has just made cold, so this is not rare here.

:func:`cached_njit` compiles as ``numba.njit(cache=True, ...)`` does, but each compile of
a function (cache lookup, compilation and save) holds that function's lock file, shared by
every process of this user on this machine, so a function's index and data files are only
ever read and written by one process at a time, while other processes compile other
functions. A caller's compile compiles its callees inside it, so locks are only ever taken
from caller to callee, in the order of an acyclic call graph: no two processes can wait
for each other. Warm calls never take a lock.
"""

from __future__ import annotations

import hashlib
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

# One lock file per compiled function, in a directory of this user's.
LOCK_DIR = Path(tempfile.gettempdir()) / f"oemtwin-numba-cache-{getattr(os, 'getuid', int)()}.locks"
_DISPATCHERS: list[Dispatcher] = []  # every cached_njit function, in definition order
_process_lock = threading.RLock()  # file locks are per process: threads nest through this
_held: dict[str, list[int]] = {}  # lock file name -> [descriptor, depth] in this process
_index_seen: dict[int, tuple[int, int, int]] = {}  # id(dispatcher) -> its cache index's
# (mtime_ns, size, inode) when this process last loaded it


def lock_name(dispatcher: Dispatcher) -> str:
    """The name of ``dispatcher``'s lock file in :data:`LOCK_DIR`: its cache index's name
    and a digest of that index's path (two checkouts' functions lock apart)."""
    try:
        index_path = str(dispatcher._cache._cache_file._index_path)  # type: ignore[attr-defined]
    except AttributeError:  # no cache locator: the function's name keys its lock
        function = dispatcher.py_func
        index_path = f"{function.__module__}.{function.__qualname__}"
    digest = hashlib.sha1(index_path.encode(), usedforsecurity=False).hexdigest()[:16]
    return f"{Path(index_path).name}.{digest}.lock"


@contextmanager
def compile_lock(dispatcher: Dispatcher, wait: bool = True) -> Iterator[None]:
    """Hold ``dispatcher``'s compile lock (re-entrant within a process); with ``wait`` False,
    raise BlockingIOError at once if another process holds it."""
    name = lock_name(dispatcher)
    with _process_lock:
        held = _held.get(name)
        if held is None:
            descriptor = _open_lock(name)
            if descriptor >= 0:
                try:
                    fcntl.flock(descriptor, fcntl.LOCK_EX | (0 if wait else fcntl.LOCK_NB))
                except BaseException:
                    os.close(descriptor)
                    raise
            held = _held[name] = [descriptor, 0]
        held[1] += 1
        try:
            yield
        finally:
            held[1] -= 1
            if held[1] == 0:
                del _held[name]
                if held[0] >= 0:
                    os.close(held[0])  # closing the descriptor releases the lock


_warned = False


def _open_lock(name: str) -> int:
    """The lock file's descriptor, or -1 (said once on stderr) where there can be none: a
    platform without flock, or a temporary directory that cannot hold the file. Compiling
    goes on unlocked then, as numba does by itself."""
    global _warned
    if fcntl is None:
        return -1
    path = LOCK_DIR / name
    try:
        try:
            # Read-only is enough for flock, and lets the file's mode be whatever it is.
            return os.open(path, os.O_RDONLY | os.O_CREAT, 0o600)
        except FileNotFoundError:
            LOCK_DIR.mkdir(mode=0o700, exist_ok=True)  # the temporary directory must exist
            return os.open(path, os.O_RDONLY | os.O_CREAT, 0o600)
    except OSError as error:
        if not _warned:
            _warned = True
            print(f"oemtwin: cannot open the compile lock {path} ({error.strerror}): "
                  "compiling without it, so processes that compile at once may spoil numba's "
                  "cache", file=sys.stderr)
        return -1


def _locked(dispatcher: Dispatcher) -> Dispatcher:
    unlocked_compile = dispatcher.compile

    def compile_under_lock(sig: Any) -> Any:
        with compile_lock(dispatcher):
            return unlocked_compile(sig)

    # Every path to a new overload (a call, a caller's typing, a recompile) goes through
    # the dispatcher's compile method, so an instance attribute covers them all.
    dispatcher.compile = compile_under_lock  # type: ignore[method-assign]
    dispatcher.compiles_under_lock = True  # type: ignore[attr-defined]
    return dispatcher


def cached_njit(**options: Any) -> Callable[[F], F]:
    """``numba.njit(cache=True, **options)`` whose compilations hold :func:`compile_lock`."""
    if "cache" in options:
        raise TypeError("cached_njit always caches; do not pass cache=")

    def decorate(function: F) -> F:
        dispatcher = _locked(numba.njit(cache=True, **options)(function))
        _DISPATCHERS.append(dispatcher)
        return dispatcher  # type: ignore[return-value]

    return decorate


def load_cached_overloads(*, changed_only: bool = False) -> int:
    """Load into this process every overload that numba's cache holds, for this machine, of
    every :func:`cached_njit` function defined so far; returns how many. A process that
    forks workers calls it once, so that no worker loads them again (about half a second a
    run); nothing is compiled that the cache does not list.

    With ``changed_only``, only the functions whose cache index changed since this process
    last loaded it (a stat a function: cheap enough before every fork), and none that
    another process is compiling at the moment (it is looked at again the next time)."""
    loaded = 0
    for dispatcher in _DISPATCHERS:
        try:
            cache_file = dispatcher._cache._cache_file  # type: ignore[attr-defined]
            index_stat = os.stat(cache_file._index_path)
        except (AttributeError, OSError):  # not cached (yet)
            continue
        stamp = (index_stat.st_mtime_ns, index_stat.st_size, index_stat.st_ino)
        if changed_only and _index_seen.get(id(dispatcher)) == stamp:
            continue
        magic = dispatcher.targetctx.codegen().magic_tuple()  # type: ignore[attr-defined]
        try:
            with compile_lock(dispatcher, wait=not changed_only):
                for key in cache_file._load_index():
                    signature, machine = key[0], key[1]
                    if machine == magic:  # a cache shared with other CPUs lists theirs too
                        dispatcher.compile(signature)
                        loaded += 1
            _index_seen[id(dispatcher)] = stamp
        except BlockingIOError:  # being compiled elsewhere: the next call looks again
            continue
        except Exception:  # noqa: BLE001, S112 -- a head start only: an entry that does not
            continue  # load here is loaded, compiled or reported by the run that calls it
    return loaded


def load_cached_overloads_before_each_fork() -> None:
    """From now on, before each fork of this process, load what numba's cache has gained
    since (:func:`load_cached_overloads` ``changed_only``), so that every child starts with
    it in memory: a fork server started on a cold cache would otherwise hand each child
    only what was cached at its start, and each child would load the rest itself. The
    children do not look again before forks of their own."""
    server_pid = os.getpid()

    def before_fork() -> None:
        if os.getpid() == server_pid:
            load_cached_overloads(changed_only=True)

    os.register_at_fork(before=before_fork)
