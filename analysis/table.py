"""Table I over repeated runs: mean +- sample standard deviation, in the paper's layout."""

from __future__ import annotations

import csv
import io
import math
from typing import Any

from analysis.metrics import FAILURE_CAUSES

CAUSE_LABELS = {
    "oem_out_of_fov": "OEM out of FOV (%)",
    "unreachable_destination": "Unreachable destination (%)",
    "non_observable_oem": "Non-observable OEM (%)",
    "fov_blocked_by_oem": "FOV blocked by OEM (%)",
    "unstable_path_planning": "Unstable path-planning (%)",
}

def _failure_rate(cause: str) -> Any:
    return lambda m: m["failure_rates"][cause]


# (label, getter, with std)
ROWS: list[tuple[str, Any, bool]] = [
    ("Task success rate (%)", lambda m: m["task_success_rate"], True),
    ("Task failure rate (%)", lambda m: m["task_failure_rate"], False),
    *[(CAUSE_LABELS[c], _failure_rate(c), False) for c in FAILURE_CAUSES],
    ("OEM tracking (%)", lambda m: m.get("tracking_accuracy"), True),
    ("OEM path-finding (%)", lambda m: m["pathfinding_success_rate"], True),
    ("OEM displacement (mm)", lambda m: m["displacement_mm"], True),
    ("Time (s)", lambda m: m["time_s"], True),
    ("Speed of OEMs (mm/s)", lambda m: m["speed_of_oems_mm_s"], True),
    ("Speed per OEM (mm/s)", lambda m: m["speed_per_oem_mm_s"], True),
]


def mean_std(values: list[float]) -> tuple[float, float]:
    mean = sum(values) / len(values)
    if len(values) < 2:
        return mean, 0.0
    return mean, math.sqrt(sum((v - mean) ** 2 for v in values) / (len(values) - 1))


def _format(value: float) -> str:
    if value != 0 and abs(value) < 0.1:
        return f"{value:.2e}"
    return f"{value:.2f}"


def table_rows(metrics: list[dict[str, Any]]) -> list[tuple[str, str, float | None, float | None]]:
    """(label, text, mean, std) per Table-I row; '-' where no run has the metric."""
    rows: list[tuple[str, str, float | None, float | None]] = []
    for label, get, with_std in ROWS:
        values = [get(m) for m in metrics if get(m) is not None]
        if not values:
            rows.append((label, "-", None, None))
            continue
        mean, std = mean_std([float(v) for v in values])
        text = f"{_format(mean)} ± {_format(std)}" if with_std else _format(mean)
        rows.append((label, text, mean, std))
    return rows


def table_markdown(metrics: list[dict[str, Any]], column: str) -> str:
    lines = [f"| Avg. per experiment (x{len(metrics)}) | {column} |", "|---|---|"]
    lines += [f"| {label} | {text} |" for label, text, _, _ in table_rows(metrics)]
    return "\n".join(lines) + "\n"


def table_csv(metrics: list[dict[str, Any]]) -> str:
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(["metric", "mean", "std", "runs"])
    for label, _text, mean, std in table_rows(metrics):
        writer.writerow([label, "" if mean is None else f"{mean:.6g}",
                         "" if std is None else f"{std:.6g}", len(metrics)])
    return out.getvalue()
