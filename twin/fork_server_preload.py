"""Imported by the sweep's fork server only (``twin.sweep_worker``), before it forks any run.

It imports the simulation and the built-in planners and loads every compiled kernel that
numba's on-disk cache holds for this machine, so that each run forked from the server
starts with them in memory instead of loading them itself (about half a second a run), and
before each fork it loads what the cache has gained since (runs that compiled on a cold
cache), then freezes its objects out of the collector's way (``gc.freeze``). It runs
nothing: importing a planner's module makes no planner, and neither loading compiled code
nor freezing objects changes state that a run's result depends on (a forked run gives a
fresh interpreter's bytes, tests/test_sweeps.py).
"""

import gc
import importlib
import os

import twin.run  # noqa: F401  -- every module with kernels but the planners'
from numerics.compiled import load_cached_overloads, load_cached_overloads_before_each_fork
from twin.planning.registry import BUILT_IN

for _target in BUILT_IN.values():
    importlib.import_module(_target.partition(":")[0])
load_cached_overloads()
# Right before each fork (after the loading below: hooks registered later run first), every
# object of the server goes into the collector's permanent generation: a run's collections
# then skip what it inherited instead of walking it and writing to each object's header,
# which copied the server's heap page by page into every run (a 30 s smoke run forked from
# the server spent 76 to 215 ms in the collector, 2 to 3 ms with this: bench/forked_run_gc.py).
os.register_at_fork(before=gc.freeze)
load_cached_overloads_before_each_fork()
