"""Sweeps: seeds 0..N-1 of one scenario in parallel processes, then Table I."""

from __future__ import annotations

import multiprocessing
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any

from analysis.table import table_csv, table_markdown
from scenarios import Scenario
from twin.records import write_text_atomic


def _run_one(scenario: Scenario, seed: int, out_dir: Path) -> dict[str, Any]:
    from twin.run import run_scenario

    record = run_scenario(scenario, seed, out_dir)
    record.pop("_timing")
    return record


def run_sweep(scenario: Scenario, label: str, repeats: int, out_dir: Path,
              jobs: int | None = None) -> str:
    """Run every seed (each in a fresh process), write ``table.md``/``table.csv``; returns the table.

    Progress goes to stderr, one line per finished run.
    """
    out_dir = Path(out_dir)
    jobs = min(jobs or os.cpu_count() or 1, repeats)
    started = time.perf_counter()
    metrics: dict[int, dict[str, Any]] = {}
    # A fresh process per run keeps runs independent of each other (and of process history).
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=jobs, mp_context=context, max_tasks_per_child=1) as pool:
        futures = {pool.submit(_run_one, scenario, seed, out_dir / f"seed-{seed:04d}"): seed
                   for seed in range(repeats)}
        for done, future in enumerate(as_completed(futures), start=1):
            seed = futures[future]
            try:
                record = future.result()
            except BaseException:
                for pending in futures:
                    pending.cancel()
                raise
            metrics[seed] = record["metrics"]
            elapsed = time.perf_counter() - started
            eta = elapsed / done * (repeats - done)
            print(f"[{done}/{repeats}] seed {seed}: success {record['metrics']['task_success_rate']:.1f} %"
                  f", path-finding {record['metrics']['pathfinding_success_rate']:.1f} %"
                  f"  ({elapsed:.0f} s elapsed, ~{eta:.0f} s left)", file=sys.stderr, flush=True)
    ordered = [metrics[seed] for seed in range(repeats)]
    markdown = table_markdown(ordered, f"{scenario.name} (oemtwin)")
    write_text_atomic(out_dir / "table.md", markdown)
    write_text_atomic(out_dir / "table.csv", table_csv(ordered))
    return markdown
