"""Planners by name: the built-in ones, ``"package.module:Class"``, or an entry point.

    planner = make_planner("grid_astar", {"cell_um": 10.0})
    planner = make_planner("my_package.planners:Fancy", {})

Third-party packages register planners under the entry-point group ``oemtwin.planners``
(``fancy = "my_package.planners:Fancy"`` in their ``pyproject.toml``); a built-in name
wins over an entry point of the same name. Whatever goes wrong -- an unknown name, an
import error, a class that is not a planner, an option that it refuses -- is a
:class:`PlannerError` of one line.
"""

from __future__ import annotations

import importlib
import importlib.metadata
from typing import Any

from scenarios.schema import PathfindingConfig
from twin.planning.planner import MultiOEMPlanner, SingleOEMPlanner

ENTRY_POINT_GROUP = "oemtwin.planners"

BUILT_IN = {
    "prm_star": "twin.planning.pathfinding:PRMStarPlanner",
    "grid_astar": "twin.planning.grid_astar:GridAStarPlanner",
    "rrt_star": "twin.planning.ompl_planners:RRTStarPlanner",
    "fmt_star": "twin.planning.ompl_planners:FMTStarPlanner",
    "prioritized": "twin.planning.prioritized:PrioritizedPlanner",
    "yielding": "twin.planning.yielding:YieldingPlanner",
}


class PlannerError(ValueError):
    """A planner that cannot be found, built or used; the message is one line."""


def _entry_points() -> dict[str, str]:
    found = importlib.metadata.entry_points(group=ENTRY_POINT_GROUP)
    return {ep.name: ep.value for ep in sorted(found, key=lambda ep: ep.name)}


def planner_names() -> list[str]:
    """Every name that :func:`make_planner` takes without a module path."""
    return sorted(set(BUILT_IN) | set(_entry_points()))


def resolve_planner(spec: str) -> type:
    """The planner class that ``spec`` names."""
    target = BUILT_IN.get(spec) or _entry_points().get(spec) or spec
    if ":" not in target:
        raise PlannerError(f"planner {spec!r}: not a built-in name ({', '.join(planner_names())}) "
                           f"nor 'package.module:Class'")
    module_name, _, attribute = target.partition(":")
    try:
        module = importlib.import_module(module_name)
    except Exception as exc:  # noqa: BLE001 -- any import-time failure of a plug-in is the user's to see
        raise PlannerError(f"planner {spec!r}: cannot import {module_name}: "
                           f"{type(exc).__name__}: {exc}") from None
    found: Any = module
    for part in attribute.split("."):
        found = getattr(found, part, None)
        if found is None:
            raise PlannerError(f"planner {spec!r}: {module_name} has no {attribute}")
    if not isinstance(found, type):
        raise PlannerError(f"planner {spec!r}: {attribute} is not a class")
    kind = planner_kind(found)
    if kind is None:
        raise PlannerError(f"planner {spec!r}: {attribute} is not a planner: it needs prepare() "
                           f"and plan() (one OEM) or plan_all() (all OEMs)")
    return found


def planner_kind(cls: type) -> str | None:
    """"single", "multi", or None for a class that implements neither interface."""
    if not callable(getattr(cls, "prepare", None)):
        return None
    if callable(getattr(cls, "plan_all", None)):
        return "multi"
    if callable(getattr(cls, "plan", None)):
        return "single"
    return None


def make_planner(spec: str, options: dict[str, Any] | None = None
                 ) -> SingleOEMPlanner | MultiOEMPlanner:
    """A new planner of ``spec`` built with ``options`` as keyword arguments."""
    cls = resolve_planner(spec)
    try:
        return cls(**(options or {}))
    except (TypeError, ValueError) as exc:
        raise PlannerError(f"planner {spec!r}: {exc}") from None


def scenario_planner(config: PathfindingConfig) -> SingleOEMPlanner | MultiOEMPlanner:
    """The planner that a scenario's ``[pathfinding]`` section selects."""
    options = dict(config.planner_options)
    if config.planner == "prm_star":
        options = {"milestones": config.roadmap_milestones,
                   "connect_neighbours": config.connect_neighbours, **options}
    return make_planner(config.planner, options)


def make_single_planner(owner: str, name: str, options: dict[str, Any] | None
                        ) -> SingleOEMPlanner:
    """The single-OEM planner that the multi-OEM planner ``owner`` builds on; PlannerError
    (one line) if ``name`` is not one."""
    inner = make_planner(name, options)
    if not isinstance(inner, SingleOEMPlanner) or hasattr(inner, "plan_all"):
        raise PlannerError(f"{owner}: single = {name!r} is not a single-OEM planner")
    return inner
