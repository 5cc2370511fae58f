"""Parameter grids: ``--set key=v1,v2`` settings, validated as a scenario file, and their cells.

A setting names a scenario key by its dotted TOML path (``stage.max_speed_mm_s``) and one or
more values in TOML syntax (``1,2,4``; ``vision``; ``[0.5, 0.5]``). A cell is one value for each
setting; a grid is the cartesian product of the settings, in the order they were given.
"""

from __future__ import annotations

import itertools
import re
import tomllib
from dataclasses import dataclass
from typing import Any

from scenarios import Scenario, ScenarioError
from scenarios.loader import parse_scenario


@dataclass(frozen=True)
class Setting:
    key: str  # dotted path into the scenario, e.g. "stage.max_speed_mm_s"
    values: tuple[Any, ...]  # TOML values, in the order given
    texts: tuple[str, ...]  # the values as written (for directory names)


def _split_top_level(text: str) -> list[str]:
    """``text`` split at commas outside brackets, braces and quotes."""
    parts, depth, quote, start = [], 0, "", 0
    for i, char in enumerate(text):
        if quote:
            if char == quote:
                quote = ""
        elif char in "\"'":
            quote = char
        elif char in "[{":
            depth += 1
        elif char in "]}":
            depth -= 1
        elif char == "," and depth == 0:
            parts.append(text[start:i].strip())
            start = i + 1
    parts.append(text[start:].strip())
    return parts


def _toml_value(text: str) -> Any:
    """A value in TOML syntax; a bare word that TOML does not read is a string (``vision``)."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def parse_setting(spec: str) -> Setting:
    """``key=v1,v2,...`` -> Setting; raises ScenarioError (one line) on a malformed spec."""
    key, sep, values_text = spec.partition("=")
    key = key.strip()
    if not sep or not key or not values_text.strip():
        raise ScenarioError(f"--set {spec!r}: expected KEY=VALUE[,VALUE...]")
    if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*", key):
        raise ScenarioError(f"--set {spec!r}: {key!r} is not a dotted scenario key")
    texts = tuple(_split_top_level(values_text))
    if any(not t for t in texts):
        raise ScenarioError(f"--set {spec!r}: an empty value")
    if len(set(texts)) != len(texts):
        raise ScenarioError(f"--set {spec!r}: a value given twice")
    return Setting(key, tuple(_toml_value(t) for t in texts), texts)


def parse_settings(specs: list[str]) -> list[Setting]:
    settings = [parse_setting(spec) for spec in specs]
    keys = [s.key for s in settings]
    for key in keys:
        if keys.count(key) > 1:
            raise ScenarioError(f"--set {key}: given more than once; list its values in one --set")
    return settings


def with_overrides(scenario: Scenario, overrides: dict[str, Any], source: str = "--set") -> Scenario:
    """The scenario with each dotted key set to its value, validated by the schema as a file
    would be; raises ScenarioError naming the key on a bad key or value."""
    data = scenario.model_dump(mode="json")
    for key, value in overrides.items():
        *parents, leaf = key.split(".")
        holder = data
        for depth, parent in enumerate(parents):
            child = holder.setdefault(parent, {})
            if not isinstance(child, dict):
                raise ScenarioError(f"{source} {key}: {'.'.join(parents[:depth + 1])} is a value, "
                                    "not a table")
            holder = child
        holder[leaf] = value
    updated = parse_scenario(data, source)
    updated._source_dir = scenario._source_dir
    return updated


@dataclass(frozen=True)
class Cell:
    """One point of the grid: a value for each setting."""

    settings: tuple[tuple[str, Any], ...]  # (key, value) in the grid's order
    texts: tuple[str, ...]  # each value as written on the command line
    name: str  # directory name; "" for the grid without settings

    @property
    def overrides(self) -> dict[str, Any]:
        return dict(self.settings)

    @property
    def keys(self) -> tuple[str, ...]:
        return tuple(key for key, _ in self.settings)

    def label(self) -> str:
        return ", ".join(f"{k}={t}" for k, t in zip(self.keys, self.texts)) or "(scenario as given)"


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9._+\-\[\],]", "_", text)


def grid_cells(settings: list[Setting]) -> list[Cell]:
    """The cartesian product of the settings (the first setting varies slowest)."""
    if not settings:
        return [Cell((), (), "")]
    cells = []
    for combination in itertools.product(*(range(len(s.values)) for s in settings)):
        pairs = tuple((s.key, s.values[i]) for s, i in zip(settings, combination))
        texts = tuple(s.texts[i] for s, i in zip(settings, combination))
        name = "__".join(f"{s.key}={_slug(s.texts[i])}" for s, i in zip(settings, combination))
        cells.append(Cell(pairs, texts, name))
    names = [c.name for c in cells]
    if len(set(names)) != len(names):  # values that differ only in characters the slug drops
        cells = [Cell(c.settings, c.texts, f"cell-{i:03d}") for i, c in enumerate(cells)]
    return cells


def cell_scenarios(scenario: Scenario, settings: list[Setting]) -> list[tuple[Cell, Scenario]]:
    """Each cell with its scenario; every cell is validated before any runs."""
    return [(cell, with_overrides(scenario, cell.overrides)) for cell in grid_cells(settings)]
