"""A parameter grid's summary: one row per cell with its Table-I metrics (``summary.md``,
``summary.csv``)."""

from __future__ import annotations

import csv
import io
import re
from dataclasses import dataclass
from typing import Any

from analysis.table import ROWS, Row, format_ci, table_rows

# The Table-I rows that summary.md shows for every cell (summary.csv holds them all); a
# failure cause is shown where any cell has it.
_SHOWN = ("Task success rate (%)", "OEM path-finding (%)", "OEM tracking (%)",
          "OEM displacement (mm)", "Time (s)", "Speed of OEMs (mm/s)")


@dataclass(frozen=True)
class CellResult:
    settings: tuple[tuple[str, str], ...]  # (key, value as text), the grid's order
    metrics: list[dict[str, Any]]  # per finished run, seed order
    failed: int  # runs that raised or whose process died


def column_name(label: str) -> str:
    """A Table-I label as a CSV column stem: "Task success rate (%)" -> "task_success_rate_pct"."""
    text = label.replace("(%)", "pct").replace("(mm/s)", "mm_s").replace("(mm)", "mm")
    text = text.replace("(s)", "s")
    return re.sub(r"[^a-z0-9]+", "_", text.lower()).strip("_")


def _cell_text(row: Row) -> str:
    if row.mean is None:
        return "-"
    return row.text if row.ci is None else f"{row.text} {format_ci(row.ci)}"


def summary_markdown(cells: list[CellResult], title: str) -> str:
    keys = [key for key, _ in cells[0].settings] if cells else []
    tables = [{row.label: row for row in table_rows(cell.metrics)} for cell in cells]
    shown = [label for label, _, _ in ROWS if label in _SHOWN and any(
        t[label].mean is not None for t in tables)]
    causes = [label for label, _, with_std in ROWS if label not in _SHOWN and not with_std
              and label != "Task failure rate (%)" and any((t[label].mean or 0) > 0 for t in tables)]
    header = [*keys, "runs", "failed", *shown, *causes]
    note = ("Mean ± sample standard deviation [95 % confidence interval of the mean] over each "
            "cell's finished runs.")
    lines = [f"## {title}", "", note, "",
             "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for cell, table in zip(cells, tables):
        values = [value for _, value in cell.settings]
        values += [str(len(cell.metrics)), str(cell.failed)]
        values += [_cell_text(table[label]) for label in shown]
        values += [table[label].text for label in causes]
        lines.append("| " + " | ".join(values) + " |")
    return "\n".join(lines) + "\n"


def _number(value: float | None) -> str:
    return "" if value is None else f"{value:.6g}"


def summary_csv(cells: list[CellResult]) -> str:
    keys = [key for key, _ in cells[0].settings] if cells else []
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    stems = [column_name(label) for label, _, _ in ROWS]
    writer.writerow([*keys, "runs", "failed_runs", *[f"{stem}_{part}" for stem in stems
                                                      for part in ("mean", "std", "ci95_low",
                                                                   "ci95_high")]])
    for cell in cells:
        row = [value for _, value in cell.settings] + [len(cell.metrics), cell.failed]
        for entry in table_rows(cell.metrics):
            low, high = entry.ci if entry.ci is not None else (None, None)
            row += [_number(entry.mean), _number(entry.std), _number(low), _number(high)]
        writer.writerow(row)
    return out.getvalue()
