"""Imported by the sweep's fork server only (``twin.sweep_worker``), before it forks any run.

It imports the simulation and the built-in planners and loads every compiled kernel that
numba's on-disk cache holds for this machine, so that each run forked from the server
starts with them in memory instead of loading them itself (about half a second a run), and
before each fork it loads what the cache has gained since (runs that compiled on a cold
cache). It runs nothing: importing a planner's module makes no planner, and loading compiled
code changes no state that a run's result depends on (a forked run gives a fresh
interpreter's bytes, tests/test_sweeps.py).
"""

import importlib

import twin.run  # noqa: F401  -- every module with kernels but the planners'
from numerics.compiled import load_cached_overloads, load_cached_overloads_before_each_fork
from twin.planning.registry import BUILT_IN

for _target in BUILT_IN.values():
    importlib.import_module(_target.partition(":")[0])
load_cached_overloads()
load_cached_overloads_before_each_fork()
