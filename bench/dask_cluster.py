"""A sweep on a Dask scheduler and two workers started as separate processes, as on a cluster,
against the same sweep on local processes: the tables must be byte-identical. Then the same
again with one worker killed (SIGKILL) while it runs: the scheduler reschedules its runs on the
other worker, and the tables are still the same.

    python bench/dask_cluster.py [--scenario smoke] [--repeats 6] [--keep DIR]

Everything listens on 127.0.0.1 only. Prints one line per check and exits 1 if one fails.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

TABLES = ("table.md", "table.csv", "summary.md", "summary.csv")


def _wait_for(predicate, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise SystemExit(f"dask_cluster: timed out waiting for {what}")
        time.sleep(0.1)


def _sweep(scenario: str, repeats: int, out: Path, *extra: str) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-m", "twin.cli", "sweep", scenario, "--repeats",
                             str(repeats), "--out", str(out), "--quiet", *extra],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


class Cluster:
    """``dask scheduler`` and ``dask worker`` processes on this machine."""

    def __init__(self, root: Path, workers: int) -> None:
        self.file = root / "scheduler.json"
        dask = [sys.executable, "-m", "distributed.cli.dask_scheduler"]
        self.scheduler = subprocess.Popen([*dask, "--host", "127.0.0.1", "--port", "0",
                                           "--no-dashboard", "--scheduler-file", str(self.file)],
                                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        _wait_for(self.file.exists, 60, "the scheduler file")
        time.sleep(0.2)
        self.address = json.loads(self.file.read_text())["address"]
        self.workers = [self.start_worker(i) for i in range(workers)]

    def start_worker(self, index: int) -> subprocess.Popen[bytes]:
        # --no-nanny: the worker is the process that runs the task, so killing it is a worker's
        # death (a nanny would restart it in place)
        return subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", self.address,
                                 "--nthreads", "1", "--no-nanny", "--no-dashboard",
                                 "--name", f"worker-{index}"],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)

    def close(self) -> None:
        for process in [*self.workers, self.scheduler]:
            process.terminate()
        for process in [*self.workers, self.scheduler]:
            try:
                process.wait(timeout=20)
            except subprocess.TimeoutExpired:
                process.kill()


def _same(a: Path, b: Path) -> list[str]:
    return [name for name in TABLES if (a / name).read_bytes() != (b / name).read_bytes()]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="smoke")
    parser.add_argument("--repeats", type=int, default=6)
    parser.add_argument("--keep", type=Path, default=None, help="keep the sweeps here")
    args = parser.parse_args()
    root = args.keep or Path(tempfile.mkdtemp(prefix="oemtwin-dask-"))
    root.mkdir(parents=True, exist_ok=True)
    local = root / "local"
    print(f"local processes: {args.scenario} x {args.repeats} ...", flush=True)
    if _sweep(args.scenario, args.repeats, local, "--jobs", "2").wait() != 0:
        raise SystemExit("dask_cluster: the local sweep failed")
    failures = 0
    cluster = Cluster(root, workers=2)
    try:
        print(f"scheduler {cluster.address}, 2 workers (dask worker --nthreads 1)", flush=True)
        on_cluster = root / "cluster"
        started = time.perf_counter()
        sweep = _sweep(args.scenario, args.repeats, on_cluster, "--dask", cluster.address)
        _, err = sweep.communicate()
        differ = _same(local, on_cluster) if sweep.returncode == 0 else ["(sweep failed: " + err + ")"]
        failures += bool(differ)
        print(f"{'FAIL' if differ else 'ok'}: scheduler + 2 workers, {time.perf_counter() - started:.1f} s"
              f"; tables {'differ: ' + ', '.join(differ) if differ else 'byte-identical to local'}")

        killed = root / "worker-killed"
        sweep = _sweep(args.scenario, args.repeats, killed, "--dask", cluster.address)
        time.sleep(2.0)  # both workers are running a run now
        victim = cluster.workers[0]
        if sweep.poll() is not None:
            raise SystemExit("dask_cluster: the sweep ended before a worker could be killed")
        os.kill(victim.pid, signal.SIGKILL)
        victim.wait()
        _, err = sweep.communicate()
        differ = _same(local, killed) if sweep.returncode == 0 else ["(sweep failed: " + err + ")"]
        failures += bool(differ)
        print(f"{'FAIL' if differ else 'ok'}: a worker killed mid-sweep (SIGKILL); its runs "
              f"rescheduled; tables {'differ: ' + ', '.join(differ) if differ else 'byte-identical to local'}")
    finally:
        cluster.close()
    print(f"sweeps in {root}")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
