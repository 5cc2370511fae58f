"""Wall time of the test phase (issue 11's target: <= 240 s unloaded), and where it goes.

    python bench/test_phase.py [PYTEST_ARGS ...]

Runs ``python -m pytest -v --durations=0`` (the README's test command, two xdist workers)
and prints its wall and CPU time, how long each worker was busy (the sum of its tests'
setup, call and teardown in the order it ran them: a worker far below the wall waited
for the other), the longest tests and the files that take longest. Extra arguments go to pytest (a file, ``-k``).
To compare commits, run it in a checkout of each, one after the other.

The CPU time is the machine's (``/proc/stat``: every process, this one's or not, so run it
on a quiet machine): the commands that the tests fork from a fork server are that server's
children, which no ``getrusage`` of this process counts once the server is orphaned.
"""

from __future__ import annotations

import collections
import os
import re
import subprocess
import sys
import time
from pathlib import Path

TARGET_S = 240.0
_DURATION = re.compile(r"([0-9.]+)s (?:call|setup|teardown)\s+(\S+)")
_RESULT = re.compile(r"\[(gw\d+)\] \[\s*\d+%\] (?:PASSED|FAILED|ERROR|SKIPPED|XFAIL|XPASS) (\S+)")


def _machine_cpu_s() -> float:
    """CPU seconds that the machine's cores have been busy since boot (user, nice, system,
    interrupts)."""
    fields = Path("/proc/stat").read_text().splitlines()[0].split()[1:]
    user, nice, system, _idle, _iowait, irq, softirq = (int(v) for v in fields[:7])
    return (user + nice + system + irq + softirq) / os.sysconf("SC_CLK_TCK")


def main() -> int:
    cpu_before_s = _machine_cpu_s()
    start = time.perf_counter()
    run = subprocess.run([sys.executable, "-m", "pytest", "-v", "-p", "no:cacheprovider",
                          "--durations=0", *sys.argv[1:]], capture_output=True, text=True,
                         check=False)
    wall_s = time.perf_counter() - start
    cpu_s = _machine_cpu_s() - cpu_before_s
    lines = run.stdout.splitlines()
    seconds: dict[str, float] = collections.defaultdict(float)
    for line in lines:
        if match := _DURATION.match(line):
            seconds[match.group(2)] += float(match.group(1))
    order: dict[str, list[str]] = collections.defaultdict(list)
    not_passed = []
    for line in lines:
        if match := _RESULT.match(line):
            order[match.group(1)].append(match.group(2))
            if " PASSED " not in line:
                not_passed.append(line.strip())
    summary = lines[-1] if lines else run.stderr.strip()
    print(f"test phase: {wall_s:.1f} s wall ({wall_s / TARGET_S:.2f}x the {TARGET_S:.0f} s target), "
          f"{cpu_s:.1f} s CPU (the machine's); {summary.strip('= ')}")
    for worker, tests in sorted(order.items()):
        busy = sum(seconds[test] for test in tests)
        print(f"  {worker}: {len(tests)} tests, busy {busy:.1f} s")
    for line in not_passed:  # a timing of a red suite is no figure: say what went wrong
        print(f"  not passed: {line}")
    print("longest tests (setup + call + teardown, s):")
    for test, spent in sorted(seconds.items(), key=lambda item: -item[1])[:12]:
        print(f"  {spent:7.1f}  {test}")
    by_file: dict[str, float] = collections.defaultdict(float)
    for test, spent in seconds.items():
        by_file[test.split("::")[0]] += spent
    print("test files by time (s):")
    for path, spent in sorted(by_file.items(), key=lambda item: -item[1])[:15]:
        print(f"  {spent:7.1f}  {path}")
    return run.returncode


if __name__ == "__main__":
    sys.exit(main())
