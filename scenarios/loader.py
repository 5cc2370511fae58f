"""Loading scenario files: TOML -> frozen :class:`Scenario`, with one-line errors."""

from __future__ import annotations

import difflib
import hashlib
import json
import tomllib
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ValidationError
from pydantic_core import ErrorDetails

from scenarios.schema import RealtimeConfig, Scenario

BUILTIN_DIR = Path(__file__).resolve().parent


class ScenarioError(ValueError):
    """A scenario file that cannot be used; the message is one line naming file, field and fault."""


def _model_at(root: type[BaseModel], path: tuple[Any, ...]) -> type[BaseModel] | None:
    """The pydantic model class that holds the field at ``path`` (dotted location)."""
    model: type[BaseModel] = root
    for key in path:
        field = model.model_fields.get(str(key))
        if field is None:
            return None
        annotation = field.annotation
        models = [a for a in (annotation, *getattr(annotation, "__args__", ()))
                  if isinstance(a, type) and issubclass(a, BaseModel)]  # X or X | None
        if not models:
            return None
        model = models[0]
    return model


def _describe(root: type[BaseModel], error: ErrorDetails) -> str:
    loc = tuple(error["loc"])
    dotted = ".".join(str(part) for part in loc) or "(top level)"
    if error["type"] == "extra_forbidden":
        parent = _model_at(root, loc[:-1])
        hint = ""
        if parent is not None:
            close = difflib.get_close_matches(str(loc[-1]), list(parent.model_fields), n=1)
            if close:
                prefix = ".".join(str(part) for part in loc[:-1])
                hint = f"; did you mean '{prefix + '.' if prefix else ''}{close[0]}'?"
        return f"{dotted}: unknown key{hint}"
    message = error["msg"]
    if error["type"] not in ("missing",) and "input" in error and not isinstance(
        error["input"], dict
    ):
        message += f" (got {error['input']!r})"
    return f"{dotted}: {message}"


def resolve_scenario_path(name_or_path: str | Path) -> Path:
    """A path as given, or the name of a built-in scenario (``paper-simulation``)."""
    path = Path(name_or_path)
    if path.exists() or path.suffix:
        return path
    return BUILTIN_DIR / f"{path.name}.toml"


def validation_message(root: type[BaseModel], exc: ValidationError) -> str:
    """One line for a failed validation of ``root``: the first error, and how many more."""
    # An unknown key usually explains a missing one: report it first.
    errors = sorted(exc.errors(), key=lambda e: e["type"] != "extra_forbidden")
    more = f" (+{len(errors) - 1} more)" if len(errors) > 1 else ""
    return f"{_describe(root, errors[0])}{more}"


def parse_scenario(data: dict[str, Any], source: str = "<scenario>") -> Scenario:
    """Validate a parsed TOML mapping; raises :class:`ScenarioError` with one line."""
    try:
        return Scenario.model_validate(data)
    except ValidationError as exc:
        raise ScenarioError(f"{source}: {validation_message(Scenario, exc)}") from None


def read_toml(path: Path, what: str) -> dict[str, Any]:
    """The parsed TOML file; raises :class:`ScenarioError` with one line naming ``what``."""
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise ScenarioError(f"{path}: no such {what}") from None
    except IsADirectoryError:
        raise ScenarioError(f"{path}: a directory, not a {what}") from None
    except OSError as exc:
        raise ScenarioError(f"{path}: cannot read: {exc.strerror}") from None
    try:
        return tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError:
        raise ScenarioError(f"{path}: not UTF-8 text") from None
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: malformed TOML: {exc}") from None


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Read and validate a scenario file; raises :class:`ScenarioError` with one line."""
    path = resolve_scenario_path(name_or_path)
    data = read_toml(path, "scenario file")
    scenario = parse_scenario(data, str(path))
    scenario._source_dir = str(path.resolve().parent)
    return scenario


def scenario_sha256(scenario: Scenario) -> str:
    """Hash of the validated scenario's canonical JSON (defaults included).

    Sections and keys that later versions added (``realtime``, ``faults``, the planner's
    choice) enter it only when they differ from their defaults (``vision.whole_frame_every``:
    from the value that ran as before, 1, and only with vision), so that a scenario's hash,
    and its records, stay the same across the versions that run it the same way.
    """
    data = scenario.model_dump(mode="json")
    for path, default in _ADDED:
        *parents, key = path
        holder = data
        for parent in parents:
            holder = holder[parent]
        if holder[key] == default:
            del holder[key]
    if data["perception"] != "vision":  # it changes nothing without vision
        data["vision"].pop("whole_frame_every", None)
    for fault in data.get("faults", []):
        for key, default in _ADDED_TO_FAULTS:
            if fault[key] == default:
                del fault[key]
    canonical = json.dumps(data, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(canonical.encode()).hexdigest()


_ADDED: tuple[tuple[tuple[str, ...], Any], ...] = (
    (("realtime",), RealtimeConfig().model_dump(mode="json")),
    (("faults",), []),
    (("pathfinding", "planner"), "prm_star"),
    (("pathfinding", "planner_options"), {}),
    (("map", "image"), None),
    (("oems", "start_um"), None),
    (("targets", "positions_um"), None),
    (("vision", "redetect"), False),
    (("vision", "whole_frame_every"), 1),
    (("areas", "parking", "order"), "nearest"),
    (("areas", "parking", "hold"), False),
    (("pathfinding", "start_near_oems"), "leave_freely"),
    (("pathfinding", "start_slack_px"), 2.0),
    (("targets", "routing"), "nearest"),
)
# keys that each [[faults]] entry gained later
_ADDED_TO_FAULTS: tuple[tuple[str, Any], ...] = (("oem", None), ("duration_s", None))
