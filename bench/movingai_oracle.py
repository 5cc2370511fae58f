"""The grid oracle on MovingAI benchmarks: how far its lengths are from the .scen optima.

    python bench/movingai_oracle.py DIR_WITH_MAPS_AND_SCENS

Prints, per scenario file, the queries, the worst |length - optimum| (the .scen files
carry 8 decimals) and the time to answer them all (one graph per map).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from twin.planning.grid_paths import GridGraph
from twin.testing.movingai import read_map, read_scen


def main() -> int:
    if len(sys.argv) != 2 or not Path(sys.argv[1]).is_dir():
        print("usage: python bench/movingai_oracle.py DIR_WITH_MAPS_AND_SCENS", file=sys.stderr)
        return 2
    folder = Path(sys.argv[1])
    worst_all = 0.0
    for scen in sorted(folder.glob("*.scen")):
        queries = read_scen(scen)
        started = time.perf_counter()
        graph = GridGraph(read_map(folder / queries[0].map_name))
        worst = 0.0
        unsolved = 0
        for q in queries:
            path = graph.shortest(q.start_rc, q.goal_rc)
            if path is None:
                unsolved += 1
                continue
            worst = max(worst, abs(path.length - q.optimal_length))
        worst_all = max(worst_all, worst)
        print(f"{scen.name:40s} {len(queries):5d} queries  unsolved {unsolved}  worst error "
              f"{worst:.2e}  {time.perf_counter() - started:.2f} s")
    print(f"worst error over all: {worst_all:.2e} (target < 1e-6)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
