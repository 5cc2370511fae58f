"""Sweeps: a parameter grid's cells times seeds 0..N-1, resumable, on any executor; Table I per
cell and a summary over cells.

Layout of ``DIR``::

    sweep.json              what the sweep is (scenario hash, settings, repeats)
    summary.md, summary.csv one row per cell
    CELL/seed-0000/...      a run's record (CELL is "" without --set: the runs sit in DIR)
    CELL/table.md, .csv     Table I of the cell, mean ± std and 95 % intervals
    CELL/cell.json          the cell's settings and scenario hash (grid sweeps)

A run is identified by its cell's scenario hash (the scenario with the cell's settings) and its
seed. A run whose record is complete is never redone, so the same command after an interruption
(even SIGKILL) finishes only what is missing, and the tables, computed from the records alone,
equal those of an uninterrupted sweep. A run that raises or whose process dies leaves
``failed.json`` in its directory; it is counted in the tables and tried again next time.
"""

from __future__ import annotations

import fcntl
import json
import shutil
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from analysis.summary import CellResult, summary_csv, summary_markdown
from analysis.table import table_csv, table_markdown
from scenarios import Scenario, scenario_sha256
from twin.executors import Executor, LocalProcesses
from twin.grid import Cell, Setting, cell_scenarios
from twin.progress import SweepProgress
from twin.records import dumps_json, write_files_atomic, write_record
from twin.sweep_worker import RunOutcome, RunTask

SWEEP_SCHEMA = "oemtwin.sweep/1"
FAILED_SCHEMA = "oemtwin.failed-run/1"


class SweepError(ValueError):
    """A sweep that cannot start here (the directory holds another sweep, or one is running on
    it); one line."""


class SweepInterrupted(RuntimeError):
    """The sweep was stopped before every run finished; finished runs are kept."""


@dataclass(frozen=True)
class SweepReport:
    markdown: str  # the cell's Table I (no grid) or the summary (a grid)
    ran: int
    reused: int
    wall_s: float
    failures: tuple[tuple[Path, str], ...] = ()  # (run directory, one-line error) of this sweep's failed runs

    @property
    def failed(self) -> int:
        return len(self.failures)


def seed_dir(cell_dir: Path, seed: int) -> Path:
    return cell_dir / f"seed-{seed:04d}"


def complete_record(run_dir: Path, sha256: str, seed: int) -> dict[str, Any] | None:
    """The run's result record when it is complete and of this scenario and seed, else None."""
    try:
        record = json.loads((run_dir / "result.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if (not isinstance(record, dict) or record.get("scenario_sha256") != sha256
            or record.get("seed") != seed or "metrics" not in record):
        return None
    return record


def _failed_record(run_dir: Path, sha256: str, seed: int) -> bool:
    try:
        failed = json.loads((run_dir / "failed.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    return failed.get("scenario_sha256") == sha256 and failed.get("seed") == seed


class _Lock:
    """An exclusive lock on the sweep directory, released by the kernel if the process dies."""

    def __init__(self, out_dir: Path) -> None:
        out_dir.mkdir(parents=True, exist_ok=True)
        self.handle = open(out_dir / ".sweep.lock", "w")  # noqa: SIM115 -- held until release
        try:
            fcntl.flock(self.handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            self.handle.close()
            raise SweepError(f"{out_dir}: another sweep is writing into it") from None

    def release(self) -> None:
        self.handle.close()


def _manifest(scenario: Scenario, settings: Sequence[Setting], repeats: int) -> dict[str, Any]:
    return {"schema": SWEEP_SCHEMA, "scenario": scenario.name,
            "scenario_sha256": scenario_sha256(scenario),
            "settings": [{"key": s.key, "values": list(s.values)} for s in settings],
            "repeats": repeats}


def _check_manifest(out_dir: Path, manifest: dict[str, Any]) -> None:
    """A directory of another sweep (other scenario or settings) is refused; more or fewer
    repeats of the same sweep reuse what is there."""
    try:
        old = json.loads((out_dir / "sweep.json").read_text(encoding="utf-8"))
    except FileNotFoundError:
        return
    except (OSError, ValueError):
        raise SweepError(f"{out_dir}/sweep.json: unreadable; is this a sweep directory?") from None
    for key in ("scenario_sha256", "settings"):
        if old.get(key) != manifest[key]:
            what = "scenario" if key == "scenario_sha256" else "settings (--set)"
            raise SweepError(f"{out_dir}: holds a sweep of another {what}; use another --out")


def _clear_staging(cell_dir: Path) -> None:
    """Remove what an interrupted write left (write_record's hidden siblings)."""
    if cell_dir.is_dir():
        for leftover in cell_dir.glob(".seed-*"):
            shutil.rmtree(leftover, ignore_errors=True)


def _store(outcome: RunOutcome, run_dir: Path, sha256: str) -> None:
    if outcome.failed:
        write_record(run_dir, {"failed.json": dumps_json({
            "schema": FAILED_SCHEMA, "scenario_sha256": sha256, "seed": outcome.seed,
            "error": outcome.error, "detail": outcome.detail})})
    elif not outcome.written:
        write_record(run_dir, outcome.files)


def run_sweep(scenario: Scenario, repeats: int, out_dir: Path,
              settings: Sequence[Setting] = (), executor: Executor | None = None,
              progress: bool | None = None,
              on_outcome: Callable[[Cell, RunOutcome], None] = lambda _cell, _outcome: None
              ) -> SweepReport:
    """Run every cell of the grid with seeds 0..repeats-1 (what is not recorded yet), then
    write the tables. ``progress``: a bar on stderr (None: when stderr is a terminal).
    Raises SweepError before anything runs, SweepInterrupted (finished runs kept)."""
    out_dir = Path(out_dir)
    started = time.perf_counter()
    cells = cell_scenarios(scenario, list(settings))  # every cell valid before any run
    manifest = _manifest(scenario, settings, repeats)
    lock = _Lock(out_dir)
    try:
        _check_manifest(out_dir, manifest)
        write_files_atomic({out_dir / "sweep.json": dumps_json(manifest)})
        cell_dirs = [out_dir / cell.name if cell.name else out_dir for cell, _ in cells]
        hashes = [scenario_sha256(cell_scenario) for _, cell_scenario in cells]
        tasks: list[tuple[tuple[int, int], RunTask]] = []
        record_dirs: dict[tuple[int, int], Path] = {}
        for index, ((_cell, cell_scenario), cell_dir, sha) in enumerate(zip(cells, cell_dirs, hashes)):
            _clear_staging(cell_dir)
            for seed in range(repeats):
                if complete_record(seed_dir(cell_dir, seed), sha, seed) is None:
                    tasks.append(((index, seed), RunTask(cell_scenario, seed)))
                    record_dirs[(index, seed)] = seed_dir(cell_dir, seed)
        total = len(cells) * repeats
        executor = executor or LocalProcesses()
        failures: list[tuple[Path, str]] = []
        with SweepProgress(len(tasks), total - len(tasks), executor.capacity(), progress) as bar:
            try:
                for (index, seed), outcome in executor.run(tasks, record_dirs):
                    _store(outcome, seed_dir(cell_dirs[index], seed), hashes[index])
                    if outcome.failed:
                        failures.append((seed_dir(cell_dirs[index], seed), str(outcome.error)))
                    bar.finished(outcome.failed)
                    on_outcome(cells[index][0], outcome)
            except KeyboardInterrupt:
                raise SweepInterrupted(f"{bar.done} of {len(tasks)} runs finished and kept; the "
                                       "same command finishes the rest") from None
        results = [_cell_result(cell, cell_dir, sha, repeats)
                   for (cell, _), cell_dir, sha in zip(cells, cell_dirs, hashes)]
        markdown = _write_tables(scenario, cells, cell_dirs, hashes, results, out_dir)
    finally:
        lock.release()
    return SweepReport(markdown, len(tasks), total - len(tasks), time.perf_counter() - started,
                       tuple(failures))


def _cell_result(cell: Cell, cell_dir: Path, sha: str, repeats: int) -> CellResult:
    metrics, failed = [], 0
    for seed in range(repeats):
        record = complete_record(seed_dir(cell_dir, seed), sha, seed)
        if record is not None:
            metrics.append(record["metrics"])
        elif _failed_record(seed_dir(cell_dir, seed), sha, seed):
            failed += 1
    return CellResult(tuple(zip(cell.keys, cell.texts)), metrics, failed)


def _write_tables(scenario: Scenario, cells: list[tuple[Cell, Scenario]], cell_dirs: list[Path],
                  hashes: list[str], results: list[CellResult], out_dir: Path) -> str:
    files: dict[Path, str] = {}
    for (cell, _), cell_dir, sha, result in zip(cells, cell_dirs, hashes, results):
        column = f"{scenario.name} (oemtwin)" if not cell.name else f"{scenario.name}, {cell.label()}"
        files[cell_dir / "table.md"] = table_markdown(result.metrics, column, result.failed)
        files[cell_dir / "table.csv"] = table_csv(result.metrics, result.failed)
        if cell.name:
            files[cell_dir / "cell.json"] = dumps_json({"settings": dict(cell.settings),
                                                       "scenario_sha256": sha})
    summary = summary_markdown(results, f"{scenario.name}: {len(cells)} "
                                        f"cell{'s' if len(cells) > 1 else ''}")
    files[out_dir / "summary.md"] = summary
    files[out_dir / "summary.csv"] = summary_csv(results)
    write_files_atomic(files)
    return files[cell_dirs[0] / "table.md"] if len(cells) == 1 and not cells[0][0].name else summary
