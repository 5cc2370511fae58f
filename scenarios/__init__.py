"""Scenario files and their schema."""

from scenarios.loader import (
    ScenarioError,
    load_scenario,
    parse_scenario,
    resolve_scenario_path,
    scenario_sha256,
)
from scenarios.schema import Scenario

__all__ = [
    "Scenario",
    "ScenarioError",
    "load_scenario",
    "parse_scenario",
    "resolve_scenario_path",
    "scenario_sha256",
]
