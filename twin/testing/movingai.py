"""MovingAI grid benchmarks: ``.map`` files and their ``.scen`` scenarios, read and written.

    free = read_map("den312d.map")            # bool (rows, cols), True passable
    queries = read_scen("den312d-even-1.scen")

A map: ``type octile``, ``height H``, ``width W``, ``map``, then H rows of W characters:
``.`` and ``G`` passable, ``S`` (swamp) passable, ``@``, ``O``, ``T`` blocked, ``W``
(water) not passable from land. A scenario: ``version 1``, then one query a line, tab
separated: bucket, map, width, height, start x, start y, goal x, goal y, optimal octile
length (x is the column, y the row). Bad files raise :class:`BenchmarkFileError`, one line.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

PASSABLE = frozenset(".GS")
BLOCKED = frozenset("@OTW")


class BenchmarkFileError(ValueError):
    """A .map or .scen file that cannot be read; the message names file, line and fault."""


@dataclass(frozen=True)
class Query:
    bucket: int
    map_name: str
    width: int
    height: int
    start_xy: tuple[int, int]
    goal_xy: tuple[int, int]
    optimal_length: float

    @property
    def start_rc(self) -> tuple[int, int]:
        return self.start_xy[1], self.start_xy[0]

    @property
    def goal_rc(self) -> tuple[int, int]:
        return self.goal_xy[1], self.goal_xy[0]


def _lines(path: Path) -> list[str]:
    try:
        return Path(path).read_text(encoding="ascii").splitlines()
    except FileNotFoundError:
        raise BenchmarkFileError(f"{path}: no such file") from None
    except (UnicodeDecodeError, OSError) as exc:
        raise BenchmarkFileError(f"{path}: cannot read: {exc}") from None


def read_map(path: str | Path) -> np.ndarray:
    lines = _lines(Path(path))
    header: dict[str, str] = {}
    for number, line in enumerate(lines[:4], start=1):
        key, _, value = line.strip().partition(" ")
        header[key] = value
        if key == "map":
            break
    if header.get("type") != "octile" or "map" not in header:
        raise BenchmarkFileError(f"{path}: not a MovingAI map (it needs 'type octile', 'height', "
                                 "'width' and 'map' lines)")
    try:
        height, width = int(header["height"]), int(header["width"])
    except (KeyError, ValueError):
        raise BenchmarkFileError(f"{path}: height and width must be integers") from None
    rows = lines[4:4 + height]
    if len(rows) != height:
        raise BenchmarkFileError(f"{path}: {len(rows)} rows, the header says {height}")
    free = np.zeros((height, width), bool)
    for r, row in enumerate(rows):
        if len(row) != width:
            raise BenchmarkFileError(f"{path}: line {5 + r}: {len(row)} columns, the header says {width}")
        for c, char in enumerate(row):
            if char in PASSABLE:
                free[r, c] = True
            elif char not in BLOCKED:
                raise BenchmarkFileError(f"{path}: line {5 + r}, column {c + 1}: unknown terrain {char!r}")
    return free


def write_map(path: str | Path, free: np.ndarray) -> None:
    free = np.asarray(free, bool)
    rows = ["".join("." if cell else "@" for cell in row) for row in free]
    Path(path).write_text(f"type octile\nheight {free.shape[0]}\nwidth {free.shape[1]}\nmap\n"
                          + "\n".join(rows) + "\n", encoding="ascii")


def read_scen(path: str | Path) -> list[Query]:
    lines = _lines(Path(path))
    if not lines or lines[0].strip() != "version 1":
        raise BenchmarkFileError(f"{path}: line 1: a scenario starts with 'version 1'")
    queries = []
    for number, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        fields = line.split("\t")
        if len(fields) != 9:
            raise BenchmarkFileError(f"{path}: line {number}: {len(fields)} tab-separated fields, not 9")
        try:
            b, w, h, sx, sy, gx, gy = (int(v) for v in (fields[0], *fields[2:8]))
            optimal = float(fields[8])
        except ValueError:
            raise BenchmarkFileError(f"{path}: line {number}: a field that is not a number") from None
        queries.append(Query(b, fields[1], w, h, (sx, sy), (gx, gy), optimal))
    return queries


def write_scen(path: str | Path, queries: list[Query]) -> None:
    rows = [f"{q.bucket}\t{q.map_name}\t{q.width}\t{q.height}\t{q.start_xy[0]}\t{q.start_xy[1]}\t"
            f"{q.goal_xy[0]}\t{q.goal_xy[1]}\t{q.optimal_length:.8f}" for q in queries]
    Path(path).write_text("version 1\n" + "".join(r + "\n" for r in rows), encoding="ascii")
