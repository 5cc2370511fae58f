"""A sweep's progress bar on stderr: done / running / failed and an ETA (rich); nothing when
stderr is not a terminal or the user asked for quiet."""

from __future__ import annotations

import sys
from types import TracebackType
from typing import Self


class SweepProgress:
    def __init__(self, total: int, reused: int, capacity: int, enabled: bool | None = None) -> None:
        self.total = total
        self.capacity = capacity
        self.done = self.failed = 0
        self.enabled = sys.stderr.isatty() if enabled is None else enabled
        self._progress = None
        if self.enabled and total:
            from rich.console import Console
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeElapsedColumn,
                TimeRemainingColumn,
            )

            self._progress = Progress(
                TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                TextColumn("running {task.fields[running]}, failed {task.fields[failed]}"),
                TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn(),
                console=Console(file=sys.stderr), transient=False)
            reuse = f" ({reused} reused)" if reused else ""
            self._task = self._progress.add_task(f"runs{reuse}", total=total,
                                                 running=self._running(), failed=0)
            self._progress.start()

    def _running(self) -> int:
        return min(self.capacity, self.total - self.done)

    def finished(self, failed: bool) -> None:
        self.done += 1
        self.failed += failed
        if self._progress is not None:
            self._progress.update(self._task, advance=1, running=self._running(),
                                  failed=self.failed)

    def __enter__(self) -> Self:
        return self

    def __exit__(self, kind: type[BaseException] | None, value: BaseException | None,
                 trace: TracebackType | None) -> None:
        if self._progress is not None:
            self._progress.stop()
