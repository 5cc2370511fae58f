"""The event log of a run (events.jsonl): what happened, in the loop's time."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any


class EventLog:
    """Rows ``{"t_s", "event", ...}`` in the order they happened; listeners see each row."""

    def __init__(self) -> None:
        self.rows: list[dict[str, Any]] = []
        self.listeners: list[Callable[[dict[str, Any]], None]] = []

    def add(self, t_s: float, kind: str, **fields: Any) -> None:
        row = {"t_s": round(t_s, 6), "event": kind, **fields}
        self.rows.append(row)
        for listener in self.listeners:
            listener(row)
