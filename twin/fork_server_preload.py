"""Imported by the sweep's fork server only (``twin.sweep_worker``), before it forks any run.

It imports the simulation and loads every compiled kernel that numba's on-disk cache holds
for this machine, so that each run forked from the server starts with them in memory
instead of loading them itself (about half a second a run). It runs nothing: loading
compiled code changes no state that a run's result depends on (a forked run gives a fresh
interpreter's bytes, tests/test_sweeps.py).
"""

import twin.run  # noqa: F401  -- every module with kernels
from numerics.compiled import load_cached_overloads

load_cached_overloads()
