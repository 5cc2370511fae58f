"""Where a sweep's runs execute: local processes (the default) or a Dask cluster.

Both run every run in a process of its own (``twin.sweep_worker``: forked from a warm fork
server, on a Dask worker too where it may have children, else a fresh interpreter) and hand
back its record, so a sweep's directory is the same whatever ran it. An executor takes
``(key, task)`` pairs and yields ``(key, outcome)`` as runs finish; a run that raises or whose
process dies is an outcome with an error, never an exception.
"""

from __future__ import annotations

import logging
import os
import socket
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor, as_completed
from pathlib import Path
from typing import Any, Protocol

from twin.records import write_record
from twin.sweep_worker import (
    RunOutcome,
    RunTask,
    kill_running,
    run_in_forked_process,
    run_in_fresh_process,
)

Keyed = tuple[Any, RunTask]


class ExecutorError(RuntimeError):
    """An executor that cannot start (no scheduler answers, a malformed address): one line."""


class Executor(Protocol):
    name: str

    def capacity(self) -> int:
        """How many runs go on at once."""
        ...

    def run(self, tasks: list[Keyed], record_dirs: dict[Any, Path]) -> Iterator[tuple[Any, RunOutcome]]:
        """Run the tasks; ``record_dirs[key]``: where a run's record belongs (executors that
        write records where they run write them there)."""
        ...

    def close(self) -> None: ...


class LocalProcesses:
    """``jobs`` runs at a time, each in its own process on this machine (forked from a warm
    fork server)."""

    def __init__(self, jobs: int | None = None) -> None:
        self.jobs = jobs or os.cpu_count() or 1
        self.name = f"{self.jobs} local process{'es' if self.jobs > 1 else ''}"

    def capacity(self) -> int:
        return self.jobs

    def run(self, tasks: list[Keyed], record_dirs: dict[Any, Path]) -> Iterator[tuple[Any, RunOutcome]]:
        pool = ThreadPoolExecutor(max_workers=max(1, min(self.jobs, len(tasks))),
                                  thread_name_prefix="sweep-run")
        futures = {pool.submit(run_in_forked_process, task): key for key, task in tasks}
        try:
            for future in as_completed(futures):
                yield futures[future], future.result()
        except BaseException:  # an interrupted sweep, or one whose caller stopped reading
            pool.shutdown(wait=False, cancel_futures=True)
            kill_running()
            raise
        pool.shutdown(wait=True)

    def close(self) -> None:
        pass


def run_on_worker(task: RunTask, record_dir: str | None) -> RunOutcome:
    """A Dask task: the run in a process of its own, forked from the worker's warm fork server
    where the worker may have child processes (``distributed.worker.daemon: False``, as the
    workers of ``--dask local:N`` are), else a fresh interpreter. With ``record_dir`` (a path
    that every worker shares with the client) the worker writes the record and returns only
    result.json."""
    import multiprocessing

    daemonic = multiprocessing.current_process().daemon  # multiprocessing forks it no children
    outcome = run_in_fresh_process(task) if daemonic else run_in_forked_process(task)
    if record_dir is not None and not outcome.failed:
        write_record(Path(record_dir), outcome.files)
        outcome.files = {"result.json": outcome.files["result.json"]}
        outcome.written = True
    return outcome


class DaskCluster:
    """Runs on Dask: ``local:N`` starts a LocalCluster of N one-thread workers;
    ``tcp://HOST:PORT`` connects to a running scheduler. A worker that dies has its runs
    rescheduled by the scheduler; records come back to the client unless ``shared_records``."""

    def __init__(self, address: str, shared_records: bool = False) -> None:
        import dask
        from distributed import Client, LocalCluster

        self.shared_records = shared_records
        self._cluster = None
        self._worker_config: Any = None
        logging.getLogger("distributed").setLevel(logging.ERROR)
        if address.startswith("local:"):
            try:
                workers = int(address.removeprefix("local:"))
            except ValueError:
                workers = 0
            if workers < 1:
                raise ExecutorError(f"--dask {address}: expected local:N with N >= 1 workers")
            # Workers that may have children fork each run from a warm fork server (about 1.5 s
            # of interpreter start and imports less a run); set for the cluster's lifetime,
            # since a worker that dies is started again.
            self._worker_config = dask.config.set({"distributed.worker.daemon": False})
            self._cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                         dashboard_address=None, silence_logs=logging.ERROR)
            self.client = Client(self._cluster)
            self.name = f"Dask LocalCluster of {workers} worker{'s' if workers > 1 else ''}"
        else:
            if "://" not in address:
                raise ExecutorError(f"--dask {address}: expected local:N or a scheduler address "
                                    "such as tcp://HOST:8786")
            _refuse_a_closed_port(address)
            try:
                self.client = Client(address, timeout="10s")
            except (OSError, TimeoutError) as exc:
                raise ExecutorError(f"--dask {address}: no scheduler answered ({exc})") from None
            except (TypeError, ValueError) as exc:  # e.g. tls:// without Dask's TLS settings
                raise ExecutorError(f"--dask {address}: {str(exc).splitlines()[0]}") from None
            self.name = f"Dask scheduler {address}"

    def capacity(self) -> int:
        info = self.client.scheduler_info(n_workers=-1)
        return max(1, sum(w.get("nthreads", 1) for w in info.get("workers", {}).values()))

    def run(self, tasks: list[Keyed], record_dirs: dict[Any, Path]) -> Iterator[tuple[Any, RunOutcome]]:
        from distributed import as_completed as dask_completed

        futures = {}
        for key, task in tasks:
            where = str(record_dirs[key].resolve()) if self.shared_records else None
            future = self.client.submit(run_on_worker, task, where, pure=False,
                                        key=f"oemtwin-run-{'-'.join(map(str, key))}-{os.getpid()}")
            futures[future] = (key, task)
        try:
            for future in dask_completed(list(futures)):
                key, task = futures[future]
                try:
                    outcome = future.result()
                except Exception as exc:  # noqa: BLE001 -- e.g. KilledWorker: the run killed every worker it met
                    outcome = RunOutcome(task.seed, error=f"{type(exc).__name__}: {exc}".splitlines()[0])
                yield key, outcome
        finally:
            for future in futures:
                future.cancel()

    def close(self) -> None:
        self.client.close()
        if self._cluster is not None:
            self._cluster.close()
        if self._worker_config is not None:
            self._worker_config.__exit__(None, None, None)  # the configuration as it was


def _refuse_a_closed_port(address: str) -> None:
    """An address whose port refuses connections has no scheduler: say so at once (Dask's
    client would try again for its whole timeout, as for a scheduler still starting)."""
    from distributed.comm import parse_address, parse_host_port

    try:
        scheme, location = parse_address(address)
        host, port = parse_host_port(location)
    except ValueError as exc:
        raise ExecutorError(f"--dask {address}: not a scheduler address ({exc})") from None
    if scheme != "tcp":
        return
    try:
        socket.create_connection((host, port), timeout=2.0).close()
    except ConnectionRefusedError:
        raise ExecutorError(f"--dask {address}: no scheduler answered (connection refused)") from None
    except OSError:
        pass  # unreachable for now, or slow: Dask's client waits its timeout


def make_executor(jobs: int | None, dask: str | None, shared_records: bool) -> Executor:
    if dask is None:
        if shared_records:
            raise ExecutorError("--shared-records needs --dask")
        return LocalProcesses(jobs)
    if jobs is not None:
        raise ExecutorError("--jobs is for local processes; with --dask the cluster's workers run")
    return DaskCluster(dask, shared_records)
