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


def _model_at(path: tuple[Any, ...]) -> type[BaseModel] | None:
    """The pydantic model class that holds the field at ``path`` (dotted location)."""
    model: type[BaseModel] = Scenario
    for key in path:
        field = model.model_fields.get(str(key))
        if field is None:
            return None
        annotation = field.annotation
        if isinstance(annotation, type) and issubclass(annotation, BaseModel):
            model = annotation
        else:
            return None
    return model


def _describe(error: ErrorDetails) -> str:
    loc = tuple(error["loc"])
    dotted = ".".join(str(part) for part in loc) or "(top level)"
    if error["type"] == "extra_forbidden":
        parent = _model_at(loc[:-1])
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


def parse_scenario(data: dict[str, Any], source: str = "<scenario>") -> Scenario:
    """Validate a parsed TOML mapping; raises :class:`ScenarioError` with one line."""
    try:
        return Scenario.model_validate(data)
    except ValidationError as exc:
        # An unknown key usually explains a missing one: report it first.
        errors = sorted(exc.errors(), key=lambda e: e["type"] != "extra_forbidden")
        more = f" (+{len(errors) - 1} more)" if len(errors) > 1 else ""
        raise ScenarioError(f"{source}: {_describe(errors[0])}{more}") from None


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Read and validate a scenario file; raises :class:`ScenarioError` with one line."""
    path = resolve_scenario_path(name_or_path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise ScenarioError(f"{path}: no such scenario file") from None
    except OSError as exc:
        raise ScenarioError(f"{path}: cannot read: {exc.strerror}") from None
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError:
        raise ScenarioError(f"{path}: not UTF-8 text") from None
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: malformed TOML: {exc}") from None
    scenario = parse_scenario(data, str(path))
    scenario._source_dir = str(path.resolve().parent)
    return scenario


def scenario_sha256(scenario: Scenario) -> str:
    """Hash of the validated scenario's canonical JSON (defaults included).

    Sections that later versions added (``realtime``, ``faults``) enter it only when they
    differ from their defaults, so that a scenario's hash, and its records, stay the same
    across the versions that run it the same way.
    """
    data = scenario.model_dump(mode="json")
    for name in _ADDED_SECTIONS:
        if data[name] == _DEFAULTS[name]:
            del data[name]
    canonical = json.dumps(data, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(canonical.encode()).hexdigest()


_ADDED_SECTIONS = ("realtime", "faults")
_DEFAULTS = {"realtime": RealtimeConfig().model_dump(mode="json"), "faults": []}
