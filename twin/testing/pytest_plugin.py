"""pytest plugin (installed with oemtwin): the planner kit's suite against any planner.

    pytest --oemtwin-planner=my_package.planners:Fancy [--oemtwin-examples=200]
           [--oemtwin-options='{"cell_um": 10}'] [--oemtwin-min-success=0.9]

With ``--oemtwin-planner`` and no paths given, pytest runs the kit's suite
(``twin/testing/planner_suite.py``) alone; with paths, the suite joins them. Without the
option the plugin does nothing. A bad planner name or options end the run with one line
(status 4, pytest's usage error).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

SUITE = Path(__file__).with_name("planner_suite.py")


def pytest_addoption(parser: pytest.Parser) -> None:
    group = parser.getgroup("oemtwin", "oemtwin planner-testing kit")
    group.addoption("--oemtwin-planner", default=None, metavar="PLANNER",
                    help="run the kit's suite against PLANNER: a built-in name or "
                         "package.module:Class")
    group.addoption("--oemtwin-examples", type=int, default=100, metavar="N",
                    help="hypothesis examples a check (default 100)")
    group.addoption("--oemtwin-options", default="{}", metavar="JSON",
                    help="the planner's constructor options, a JSON object")
    group.addoption("--oemtwin-min-success", type=float, default=0.0, metavar="RATE",
                    help="fail below this share of solvable problems solved (default 0)")


def pytest_configure(config: pytest.Config) -> None:
    spec = config.getoption("--oemtwin-planner")
    if spec is None:
        return
    from twin.planning.registry import PlannerError, make_planner

    try:
        options = json.loads(config.getoption("--oemtwin-options"))
    except ValueError as exc:
        raise pytest.UsageError(f"--oemtwin-options: {exc}") from None
    if not isinstance(options, dict):
        raise pytest.UsageError("--oemtwin-options: not a JSON object")
    if config.getoption("--oemtwin-examples") < 1:
        raise pytest.UsageError("--oemtwin-examples must be at least 1")
    from twin.testing.check import checks_for

    try:
        checks = checks_for(make_planner(spec, options))
    except PlannerError as exc:
        raise pytest.UsageError(str(exc)) from None
    config.oemtwin_kit = {"planner": spec, "options": options,  # type: ignore[attr-defined]
                          "checks": checks,
                          "examples": config.getoption("--oemtwin-examples"),
                          "min_success": config.getoption("--oemtwin-min-success")}
    explicit = config.args_source == pytest.Config.ArgsSource.ARGS
    config.args[:] = ([*config.args, str(SUITE)] if explicit else [str(SUITE)])


def pytest_generate_tests(metafunc: pytest.Metafunc) -> None:
    """The suite's ``check`` parameter: the checks that the planner's kind has."""
    if "oemtwin_check" in metafunc.fixturenames:
        kit = getattr(metafunc.config, "oemtwin_kit", None)
        if kit is None:
            raise pytest.UsageError(f"{SUITE.name} runs with --oemtwin-planner=PLANNER")
        metafunc.parametrize("oemtwin_check", kit["checks"])


@pytest.fixture
def oemtwin_kit(request: pytest.FixtureRequest) -> dict[str, Any]:
    """The planner under test and the kit's budget (from the command line)."""
    return request.config.oemtwin_kit  # type: ignore[attr-defined]
