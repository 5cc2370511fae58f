"""Simulation speed of two commits side by side: the same machine, the same scenario, in turn.

    python bench/compare_commits.py BASE [HEAD] [--scenario paper-simulation] [--seed 0]
        [--time-limit-s T] [--perception truth|vision] [--rounds 2]

Checks both commits out into temporary git worktrees, then runs the scenario on each in a
fresh process, alternating (BASE, HEAD, BASE, HEAD, ...) so that a change in the machine's load
falls on both. Each process first runs the scenario for 5 simulated s, so that numba's
compilation is not counted. Prints the simulated seconds per wall second and the set-up time of
each run, the best of each commit, and HEAD's speed as a ratio of BASE's: a regression shows
as a ratio below 1 when it lands.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent

# Runs inside each worktree's process; prints one JSON line.
_MEASURE = """
import json, sys
from scenarios import load_scenario
from twin.run import run_scenario
name, seed, limit, perception = sys.argv[1], int(sys.argv[2]), sys.argv[3], sys.argv[4]
scenario = load_scenario(name)
if perception != "-":
    scenario = scenario.model_copy(update={"perception": perception})
run_scenario(scenario, seed, time_limit_s=5.0)
timing = run_scenario(scenario, seed, time_limit_s=None if limit == "-" else float(limit))["_timing"]
print(json.dumps({k: timing[k] for k in ("sim_time_s", "run_wall_s", "sim_s_per_wall_s",
                                         "setup_wall_s")}))
"""


def _git(*args: str) -> str:
    return subprocess.run(["git", *args], cwd=REPO, check=True, capture_output=True,
                          text=True).stdout.strip()


def _measure(tree: Path, args: argparse.Namespace) -> dict[str, float]:
    env = {**os.environ, "PYTHONPATH": str(tree), "OMP_NUM_THREADS": "1",
           "NUMBA_NUM_THREADS": "1"}
    limit = "-" if args.time_limit_s is None else str(args.time_limit_s)
    done = subprocess.run([sys.executable, "-c", _MEASURE, args.scenario, str(args.seed), limit,
                           args.perception or "-"], cwd=tree, env=env, capture_output=True,
                          text=True, check=False)
    if done.returncode != 0:
        tail = done.stderr.strip().splitlines()[-1:] or ["no output"]
        raise RuntimeError(f"the run at {tree.name} failed: {tail[0]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("base")
    parser.add_argument("head", nargs="?", default="HEAD")
    parser.add_argument("--scenario", default="paper-simulation")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--time-limit-s", type=float, default=None)
    parser.add_argument("--perception", choices=("truth", "vision"), default=None)
    parser.add_argument("--rounds", type=int, default=2)
    args = parser.parse_args()
    try:
        commits = {label: _git("rev-parse", "--short", ref)
                   for label, ref in (("base", args.base), ("head", args.head))}
    except subprocess.CalledProcessError as error:
        print(f"compare_commits: not a commit: {error.stderr.strip()}", file=sys.stderr)
        return 2
    best: dict[str, dict[str, float]] = {}
    with tempfile.TemporaryDirectory(prefix="oemtwin-compare-") as scratch:
        trees = {}
        for label, commit in commits.items():
            trees[label] = Path(scratch) / f"{label}-{commit}"
            _git("worktree", "add", "--detach", str(trees[label]), commit)
        try:
            for round_ in range(args.rounds):
                for label, commit in commits.items():
                    figures = _measure(trees[label], args)
                    print(f"round {round_ + 1} {label} {commit}: {figures['sim_s_per_wall_s']:.1f}x "
                          f"real time ({figures['sim_time_s']:.0f} simulated s in "
                          f"{figures['run_wall_s']:.1f} wall s), setup {figures['setup_wall_s']:.2f} s",
                          flush=True)
                    if (label not in best
                            or figures["sim_s_per_wall_s"] > best[label]["sim_s_per_wall_s"]):
                        best[label] = figures
        finally:
            for tree in trees.values():
                _git("worktree", "remove", "--force", str(tree))
    base, head = best["base"], best["head"]
    print(f"{args.scenario} seed {args.seed}: base {commits['base']} "
          f"{base['sim_s_per_wall_s']:.1f}x, head {commits['head']} {head['sim_s_per_wall_s']:.1f}x "
          f"real time: head/base = {head['sim_s_per_wall_s'] / base['sim_s_per_wall_s']:.2f}; "
          f"setup {base['setup_wall_s']:.2f} s -> {head['setup_wall_s']:.2f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
