"""``oemtwin compare A B``: is sweep B better than sweep A, metric by metric."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

from analysis.run_record import sweep_results
from analysis.statistics import compare_samples
from analysis.table import ROWS, format_ci, metric_values

EXIT_BAD_INPUT = 2


class CompareError(ValueError):
    """A directory that holds no runs to compare; one line."""


def _records(path: Path) -> list[dict[str, Any]]:
    if not path.is_dir():
        raise CompareError(f"{path}: no such sweep directory")
    records = sweep_results(path)
    if not records:
        try:
            manifest = json.loads((path / "sweep.json").read_text(encoding="utf-8"))
        except (OSError, ValueError):
            manifest = {}
        if manifest.get("settings"):
            raise CompareError(f"{path}: a grid sweep; name one of its cells ({path}/CELL)")
        raise CompareError(f"{path}: no finished runs (seed-*/result.json)")
    return records


def _p(value: float | None) -> str:
    if value is None:
        return "-"
    return f"{value:.3g}" if value >= 1e-3 else f"{value:.1e}"


def compare_markdown(a: Path, b: Path) -> str:
    """Per Table-I metric: A and B (mean ± std, n), B - A with Welch's 95 % interval, and the
    two-sided Mann-Whitney U p-value."""
    records_a, records_b = _records(a), _records(b)
    metrics_a = [r["metrics"] for r in records_a]
    metrics_b = [r["metrics"] for r in records_b]
    seeds_a = sorted(r["seed"] for r in records_a)
    same_seeds = seeds_a == sorted(r["seed"] for r in records_b)
    lines = [f"A: {a} ({len(records_a)} runs)", f"B: {b} ({len(records_b)} runs)"
             + (", the same seeds" if same_seeds else ""), "",
             "| metric | A | B | B - A [95 % CI] | Mann-Whitney p |", "|---|---|---|---|---|"]
    for label, _get, _ in ROWS:
        values_a, values_b = metric_values(metrics_a, label), metric_values(metrics_b, label)
        if not values_a or not values_b:
            continue
        c = compare_samples(values_a, values_b)
        lines.append(f"| {label} | {c.mean_a:.4g} | {c.mean_b:.4g} | {c.difference:+.4g} "
                     f"{format_ci(c.ci)} | {_p(c.p_value)} |")
    lines += ["", ("A difference whose interval excludes 0 and whose p is below 0.05 is unlikely "
                   "to be chance at these numbers of runs.")]
    return "\n".join(lines) + "\n"


def compare_command(a: Path, b: Path) -> int:
    try:
        print(compare_markdown(a, b), end="")
    except CompareError as exc:
        print(f"oemtwin: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    return 0
