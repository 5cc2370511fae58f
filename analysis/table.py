"""Table I over repeated runs: mean +- sample standard deviation, in the paper's layout, and
the 95 % confidence interval of each mean."""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass
from typing import Any

from analysis.metrics import FAILURE_CAUSES
from analysis.statistics import mean_ci, mean_std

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


def _format(value: float) -> str:
    if value != 0 and abs(value) < 0.1:
        return f"{value:.2e}"
    return f"{value:.2f}"


@dataclass(frozen=True)
class Row:
    label: str
    text: str  # "mean ± std" (Table I), "mean" for failure rates, "-" when no run has it
    mean: float | None
    std: float | None
    ci: tuple[float, float] | None  # 95 % interval of the mean


def metric_values(metrics: list[dict[str, Any]], label: str) -> list[float]:
    """The values of the Table-I row ``label`` over the runs that have it."""
    get = next(get for row_label, get, _ in ROWS if row_label == label)
    return [float(get(m)) for m in metrics if get(m) is not None]


def table_rows(metrics: list[dict[str, Any]]) -> list[Row]:
    """One row per Table-I metric."""
    rows: list[Row] = []
    for label, _get, with_std in ROWS:
        values = metric_values(metrics, label)
        if not values:
            rows.append(Row(label, "-", None, None, None))
            continue
        mean, std = mean_std(values)
        text = f"{_format(mean)} ± {_format(std)}" if with_std else _format(mean)
        rows.append(Row(label, text, mean, std, within_range(label, mean_ci(values))))
    return rows


def within_range(label: str, ci: tuple[float, float] | None) -> tuple[float, float] | None:
    """The interval clipped to what the metric can be: every Table-I metric is >= 0, rates
    (%) are <= 100 (a t-interval of bounded values otherwise reaches past them)."""
    if ci is None:
        return None
    high = min(ci[1], 100.0) if label.endswith("(%)") else ci[1]
    return max(ci[0], 0.0), high


def format_ci(ci: tuple[float, float] | None) -> str:
    return "-" if ci is None else f"[{_format(ci[0])}, {_format(ci[1])}]"


def _runs(metrics: list[dict[str, Any]], failed: int) -> str:
    return f"x{len(metrics)}" + (f", {failed} failed" if failed else "")


def table_markdown(metrics: list[dict[str, Any]], column: str, failed: int = 0) -> str:
    """Table I of the finished runs; ``failed`` runs (no record) are counted in the header."""
    lines = [f"| Avg. per experiment ({_runs(metrics, failed)}) | {column} | 95 % CI |",
             "|---|---|---|"]
    lines += [f"| {row.label} | {row.text} | {format_ci(row.ci)} |" for row in table_rows(metrics)]
    return "\n".join(lines) + "\n"


def _number(value: float | None) -> str:
    return "" if value is None else f"{value:.6g}"


def table_csv(metrics: list[dict[str, Any]], failed: int = 0) -> str:
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(["metric", "mean", "std", "ci95_low", "ci95_high", "runs", "failed_runs"])
    for row in table_rows(metrics):
        low, high = row.ci if row.ci is not None else (None, None)
        writer.writerow([row.label, _number(row.mean), _number(row.std), _number(low),
                         _number(high), len(metrics), failed])
    return out.getvalue()
