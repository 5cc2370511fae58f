"""Pictures of runs and sweeps (matplotlib, no pyplot state): a run drawn as the paper's Figs. 3
and 4 (the map M, each OEM's trajectory, failures and why, the stage's fields of view), and a
sweep's Table-I distributions and a metric against a grid parameter. PNG and SVG."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Rectangle

from analysis.run_record import RecordError, RunRecord, sweep_results
from analysis.statistics import mean_ci
from analysis.table import metric_values, within_range

# Fig. 4's colours: drop-off green, parking blue, targets purple
DROPOFF, PARKING, TARGET, FAILURE = "#2ca02c", "#1f77b4", "#9467bd", "#d62728"
FORMATS = ("png", "svg")
_SVG_METADATA = {"Date": None}  # no time stamp: the same record gives the same file


def oem_colours(count: int) -> list[Any]:
    from matplotlib import colormaps

    palette = colormaps["tab10" if count <= 10 else "tab20"]
    return [palette(i % palette.N) for i in range(count)]


def _save(figure: Figure, out_stem: Path) -> list[Path]:
    out_stem.parent.mkdir(parents=True, exist_ok=True)
    written = []
    for extension in FORMATS:
        path = out_stem.with_suffix(f".{extension}")
        figure.savefig(path, dpi=150, bbox_inches="tight",
                       metadata=_SVG_METADATA if extension == "svg" else None)
        written.append(path)
    return written


def position_at(trajectories: np.ndarray, oem: int, t_s: float) -> np.ndarray | None:
    """The OEM's last recorded position at or before ``t_s`` (trajectories at record_hz)."""
    rows = trajectories[(trajectories[:, 1] == oem) & (trajectories[:, 0] <= t_s + 1e-9)]
    return None if not len(rows) else rows[-1, 2:4]


def plot_run(record: RunRecord, out_stem: Path) -> list[Path]:
    """``out_stem``.png and .svg: the map with areas, targets, fields of view, trajectories and
    failures. Returns the files written."""
    description = record.map
    width_um, height_um = description["size_um"]
    figure = Figure(figsize=(10, 7.6 * height_um / width_um + 1.0), layout="constrained")
    axes = figure.add_subplot()
    axes.imshow(np.where(record.obstacles, 0.15, 0.97), cmap="gray", vmin=0, vmax=1,
                origin="lower", extent=(0, width_um, 0, height_um), interpolation="nearest")
    field_w, field_h = description["camera_field_um"]
    moves = [row for row in record.events if row["event"] == "stage_move"]
    for row in moves:  # where the camera looked
        x, y = row["to_um"]
        axes.add_patch(Rectangle((x - field_w / 2, y - field_h / 2), field_w, field_h, fill=False,
                                 linewidth=0.6, linestyle="--", edgecolor="0.45",
                                 alpha=max(0.15, min(0.8, 8 / max(len(moves), 1)))))
    for key, colour, label in (("dropoff_um", DROPOFF, "drop-off"), ("parking_um", PARKING, "parking")):
        x0, y0, x1, y1 = description[key]
        axes.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, linewidth=2,
                                 edgecolor=colour, label=f"{label} area"))
    slots = np.asarray(description["parking_slots_um"]).reshape(-1, 2)
    if len(slots):
        axes.scatter(slots[:, 0], slots[:, 1], s=12, marker="+", color=PARKING, linewidths=0.8)
    targets = np.asarray(description["targets_um"]).reshape(-1, 2)
    if len(targets):
        axes.scatter(targets[:, 0], targets[:, 1], s=60, marker="o", facecolors="none",
                     edgecolors=TARGET, linewidths=1.5, label="targets")
    oems = record.result["oems"]
    radius = description["oem_radius_um"]
    for oem, colour in zip(oems, oem_colours(len(oems))):
        rows = record.trajectories[record.trajectories[:, 1] == oem["id"]]
        if not len(rows):
            continue
        outcome = "parked" if oem["outcome"] == "success" else "failed"
        axes.plot(rows[:, 2], rows[:, 3], color=colour, linewidth=1.2,
                  label=f"OEM {oem['id']} ({outcome})")
        axes.add_patch(Circle(tuple(rows[0, 2:4]), radius, fill=False, edgecolor=colour, linewidth=1))
        axes.add_patch(Circle(tuple(rows[-1, 2:4]), radius, color=colour, alpha=0.6))
    failed_label = "failure (cause)"
    for row in record.events:
        if row["event"] != "failure":
            continue
        where = position_at(record.trajectories, row["oem"], row["t_s"])
        if where is None:
            continue
        axes.scatter([where[0]], [where[1]], marker="X", s=120, color=FAILURE, zorder=5,
                     label=failed_label)
        failed_label = "_"
        axes.annotate(f"OEM {row['oem']}: {row['cause']}\nat {row['t_s']:.0f} s",
                      (float(where[0]), float(where[1])),
                      xytext=(8, 8), textcoords="offset points", fontsize=8, color=FAILURE,
                      bbox={"facecolor": "white", "alpha": 0.75, "edgecolor": "none", "pad": 1})
    metrics = record.result["metrics"]
    axes.set_title(f"{record.result['scenario']}, seed {record.result['seed']}: task success "
                   f"{metrics['task_success_rate']:.0f} %, {metrics['time_s']:.0f} s, "
                   f"{len(moves)} fields of view (dashed)")
    axes.set_xlim(0, width_um)
    axes.set_ylim(0, height_um)
    axes.set_aspect("equal")
    axes.set_xlabel("x (µm)")
    axes.set_ylabel("y (µm)")
    axes.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
    return _save(figure, out_stem)


# The Table-I metrics that a sweep's pictures show, with their axis labels.
SWEEP_METRICS = (("Task success rate (%)", "task success (%)"),
                 ("OEM path-finding (%)", "path-finding (%)"),
                 ("Time (s)", "time (s)"),
                 ("OEM displacement (mm)", "displacement (mm)"))


def _cells(sweep_dir: Path) -> tuple[list[str], list[dict[str, Any]], list[list[dict[str, Any]]]]:
    """(grid keys, each cell's settings, each cell's metrics) of a sweep directory."""
    try:
        manifest = json.loads((sweep_dir / "sweep.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        manifest = {"settings": []}
    keys = [s["key"] for s in manifest.get("settings", [])]
    if not keys:
        results = sweep_results(sweep_dir)
        if not results:
            raise RecordError(f"{sweep_dir}: no finished runs (seed-*/result.json)")
        return [], [{}], [[r["metrics"] for r in results]]
    values = {s["key"]: s["values"] for s in manifest["settings"]}
    cells = []
    for cell_file in sweep_dir.glob("*/cell.json"):
        cell_settings = json.loads(cell_file.read_text(encoding="utf-8"))["settings"]
        if set(cell_settings) == set(keys):
            cells.append((cell_settings, [r["metrics"] for r in sweep_results(cell_file.parent)]))
    # the grid's order: the first key varies slowest, values as given on the command line
    cells.sort(key=lambda cell: [values[k].index(cell[0][k]) if cell[0][k] in values[k] else -1
                                 for k in keys])
    settings = [cell_settings for cell_settings, _ in cells]
    metrics = [cell_metrics for _, cell_metrics in cells]
    if not any(metrics):
        raise RecordError(f"{sweep_dir}: no finished runs in any cell")
    return keys, settings, metrics


def _label(settings: dict[str, Any], keys: list[str], short: bool = True) -> str:
    return ", ".join(f"{key.rsplit('.', 1)[-1] if short else key}={settings[key]}"
                     for key in keys) or "all runs"


def plot_sweep(sweep_dir: Path, out_dir: Path) -> list[Path]:
    """``distributions``: each metric's values per cell (points over a box plot); with a grid,
    also ``against_<key>``: each metric's mean and 95 % interval against the first grid key,
    a line per combination of the other keys."""
    keys, settings, metrics = _cells(Path(sweep_dir))
    written = []
    figure = Figure(figsize=(4 * len(SWEEP_METRICS), 4 + 0.15 * len(settings)), layout="constrained")
    for index, (metric, axis_label) in enumerate(SWEEP_METRICS):
        axes = figure.add_subplot(1, len(SWEEP_METRICS), index + 1)
        values = [metric_values(cell, metric) for cell in metrics]
        shown = [(i, v) for i, v in enumerate(values) if v]
        axes.boxplot([v for _, v in shown], vert=False, widths=0.5, showfliers=False)
        jitter = np.random.default_rng(0)  # a fixed spread: the same sweep, the same picture
        for row, (_, v) in enumerate(shown, start=1):
            axes.scatter(v, row + jitter.uniform(-0.15, 0.15, len(v)), s=10, alpha=0.7, zorder=3)
        axes.set_yticks(range(1, len(shown) + 1),
                        [_label(settings[i], keys) for i, _ in shown] if index == 0 else
                        [""] * len(shown))
        axes.set_xlabel(axis_label)
    runs = sum(len(cell) for cell in metrics)
    figure.suptitle(f"{Path(sweep_dir).name}: {runs} runs in {len(metrics)} cell"
                    f"{'s' if len(metrics) > 1 else ''}")
    written += _save(figure, Path(out_dir) / "distributions")
    if keys:
        written += _plot_against(keys, settings, metrics, Path(out_dir), Path(sweep_dir).name)
    return written


def _plot_against(keys: list[str], settings: list[dict[str, Any]],
                  metrics: list[list[dict[str, Any]]], out_dir: Path, title: str) -> list[Path]:
    key, others = keys[0], keys[1:]
    series: dict[str, list[tuple[Any, list[dict[str, Any]]]]] = {}
    for cell_settings, cell_metrics in zip(settings, metrics):
        series.setdefault(_label(cell_settings, others, short=False), []).append((cell_settings[key], cell_metrics))
    numeric = all(isinstance(s[key], (int, float)) and not isinstance(s[key], bool) for s in settings)
    figure = Figure(figsize=(4 * len(SWEEP_METRICS), 4), layout="constrained")
    for index, (metric, axis_label) in enumerate(SWEEP_METRICS):
        axes = figure.add_subplot(1, len(SWEEP_METRICS), index + 1)
        for name, points in series.items():
            xs, means, lows, highs = [], [], [], []
            for position, (x, cell_metrics) in enumerate(points):
                values = metric_values(cell_metrics, metric)
                if not values:
                    continue
                mean = sum(values) / len(values)
                ci = within_range(metric, mean_ci(values)) or (mean, mean)
                xs.append(x if numeric else position)
                means.append(mean)
                lows.append(mean - ci[0])
                highs.append(ci[1] - mean)
            axes.errorbar(xs, means, yerr=[lows, highs], marker="o", capsize=3, label=name)
        if not numeric:
            first = next(iter(series.values()))
            axes.set_xticks(range(len(first)), [str(x) for x, _ in first])
        axes.set_xlabel(key)
        axes.set_ylabel(axis_label + ", mean and 95 % CI")
        if index == 0 and len(series) > 1:
            axes.legend(fontsize=8)
    figure.suptitle(f"{title}: Table I against {key}")
    return _save(figure, out_dir / f"against_{key.replace('.', '_')}")
