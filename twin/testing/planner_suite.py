"""The kit's suite, run by ``pytest --oemtwin-planner=PLANNER`` (see pytest_plugin.py):
one test a check of :func:`twin.testing.check_planner` that the planner's kind has, each
failing with hypothesis's shrunk counterexample."""

from __future__ import annotations

from typing import Any

from twin.testing.check import check_planner


def test_planner_check(oemtwin_kit: dict[str, Any], oemtwin_check: str) -> None:
    report = check_planner(oemtwin_kit["planner"], oemtwin_kit["options"],
                           examples=oemtwin_kit["examples"],
                           min_success_rate=oemtwin_kit["min_success"], checks=(oemtwin_check,))
    print(report)
