"""The ``oemtwin`` command line.

    oemtwin run SCENARIO [--seed N] [--out DIR] [--realtime] [--time-limit-s T] [--perception P]
    oemtwin sweep SCENARIO --repeats N [--jobs J] --out DIR [--perception P]
    oemtwin snap SCENARIO [--seed N] [--time T] --out DIR
    oemtwin dataset SCENARIO --frames N [--time T] [--first-seed S] --out DIR
    oemtwin detect IMAGE --scenario SCENARIO

SCENARIO is a TOML file or the name of a built-in scenario (``paper-simulation``,
``paper-on-device``, ``smoke``). Bad input exits with status 2 and one line on stderr.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from scenarios import ScenarioError, load_scenario

EXIT_BAD_INPUT = 2


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, status 2, as for any bad input
        print(f"oemtwin: {message}", file=sys.stderr)
        raise SystemExit(EXIT_BAD_INPUT)


def _parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="oemtwin", description="Digital twin of an OET microscope driving OEMs.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    run = sub.add_parser("run", help="run one scenario with one seed")
    run.add_argument("scenario")
    run.add_argument("--seed", type=int, default=0)
    run.add_argument("--out", type=Path, default=None, help="run directory (default runs/NAME-seedN)")
    run.add_argument("--realtime", action="store_true", help="wall-clock time (simpy.rt)")
    run.add_argument("--time-limit-s", type=float, default=None,
                     help="stop earlier than the scenario's time limit")
    run.add_argument("--quiet", action="store_true", help="no progress on stderr")
    run.add_argument("--perception", choices=("truth", "vision"), default=None,
                     help="override the scenario's perception")
    sweep = sub.add_parser("sweep", help="run seeds 0..N-1 in parallel and print Table I")
    sweep.add_argument("scenario")
    sweep.add_argument("--repeats", type=int, required=True)
    sweep.add_argument("--jobs", type=int, default=None, help="worker processes (default: cores)")
    sweep.add_argument("--out", type=Path, required=True)
    sweep.add_argument("--perception", choices=("truth", "vision"), default=None,
                       help="override the scenario's perception")
    snap = sub.add_parser("snap", help="write the camera frame at simulated time T and its truth")
    snap.add_argument("scenario")
    snap.add_argument("--seed", type=int, default=0)
    snap.add_argument("--time", type=float, default=0.0, help="simulated seconds (default 0)")
    snap.add_argument("--out", type=Path, required=True)
    data = sub.add_parser("dataset", help="export labelled synthetic frames (COCO annotations)")
    data.add_argument("scenario")
    data.add_argument("--frames", type=int, required=True)
    data.add_argument("--time", type=float, default=0.0, help="simulated seconds into each run")
    data.add_argument("--first-seed", type=int, default=0)
    data.add_argument("--out", type=Path, required=True)
    detect = sub.add_parser("detect", help="find OEMs in a brightfield image; prints JSON")
    detect.add_argument("image", type=Path)
    detect.add_argument("--scenario", required=True,
                        help="the scenario whose OEM geometry and optics the image follows")
    return parser


def _positive(name: str, value: float | None) -> None:
    if value is not None and value <= 0:
        print(f"oemtwin: {name} must be positive (got {value})", file=sys.stderr)
        raise SystemExit(EXIT_BAD_INPUT)


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.command == "detect":
        return _detect(args.image, args.scenario)
    try:
        scenario = load_scenario(args.scenario)
    except ScenarioError as exc:
        print(f"oemtwin: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if getattr(args, "perception", None) is not None:
        scenario = scenario.model_copy(update={"perception": args.perception})
    if args.command == "run":
        _positive("--time-limit-s", args.time_limit_s)
        if args.seed < 0:
            print(f"oemtwin: --seed must not be negative (got {args.seed})", file=sys.stderr)
            return EXIT_BAD_INPUT
        from twin.run import run_scenario

        out = args.out or Path("runs") / f"{scenario.name}-seed{args.seed}"
        if not args.quiet:
            print(f"oemtwin: running {scenario.name} seed {args.seed} -> {out}", file=sys.stderr)
        try:
            record = run_scenario(scenario, args.seed, out, realtime=args.realtime,
                                  progress=not args.quiet, time_limit_s=args.time_limit_s)
        except ScenarioError as exc:
            print(f"oemtwin: {exc}", file=sys.stderr)
            return EXIT_BAD_INPUT
        timing = record.pop("_timing")
        print(json.dumps(record["metrics"], indent=2, sort_keys=True))
        if not args.quiet:
            print(f"oemtwin: {timing['sim_time_s']:.1f} simulated s in {timing['run_wall_s']:.1f} "
                  f"wall s ({timing['sim_s_per_wall_s']}x real time)", file=sys.stderr)
        return 0
    if args.command in ("snap", "dataset"):
        if args.time < 0:
            print(f"oemtwin: --time must not be negative (got {args.time})", file=sys.stderr)
            return EXIT_BAD_INPUT
        from twin import snapshot

        try:
            if args.command == "snap":
                if args.seed < 0:
                    print(f"oemtwin: --seed must not be negative (got {args.seed})", file=sys.stderr)
                    return EXIT_BAD_INPUT
                truth = snapshot.snap(scenario, args.seed, args.time, args.out)
                print(f"oemtwin: {args.out}/frame.tif at t={truth['t_s']} s, "
                      f"{len(truth['oems'])} OEMs in view", file=sys.stderr)
            else:
                _positive("--frames", args.frames)
                if args.first_seed < 0:
                    print(f"oemtwin: --first-seed must not be negative (got {args.first_seed})",
                          file=sys.stderr)
                    return EXIT_BAD_INPUT
                counts = snapshot.dataset(scenario, args.frames, args.out, args.time, args.first_seed)
                print(f"oemtwin: {counts['images']} frames, {counts['annotations']} annotations "
                      f"-> {args.out}", file=sys.stderr)
        except ScenarioError as exc:
            print(f"oemtwin: {exc}", file=sys.stderr)
            return EXIT_BAD_INPUT
        return 0
    if args.command == "sweep":
        _positive("--repeats", args.repeats)
        _positive("--jobs", args.jobs)
        from twin.sweep import run_sweep

        try:
            table = run_sweep(scenario, args.scenario, args.repeats, args.out, jobs=args.jobs)
        except ScenarioError as exc:
            print(f"oemtwin: {exc}", file=sys.stderr)
            return EXIT_BAD_INPUT
        print(table, end="")
        return 0
    return EXIT_BAD_INPUT


def _detect(image_path: Path, scenario_name: str) -> int:
    """``oemtwin detect``: one JSON object per OEM found, best match first."""
    try:
        scenario = load_scenario(scenario_name)
    except ScenarioError as exc:
        print(f"oemtwin: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    import cv2
    import numpy as np

    from scenarios.oem_geometry import CogwheelGeometry
    from twin.perception.detection import OemDetector

    if not image_path.is_file():
        print(f"oemtwin: {image_path}: no such image file", file=sys.stderr)
        return EXIT_BAD_INPUT
    image = cv2.imread(str(image_path), cv2.IMREAD_UNCHANGED)
    if image is None:
        print(f"oemtwin: {image_path}: not an image that OpenCV can read", file=sys.stderr)
        return EXIT_BAD_INPUT
    optics = scenario.optics
    expected = (optics.sensor_height_px, optics.sensor_width_px)
    if image.ndim != 2:
        print(f"oemtwin: {image_path}: a {image.shape[2]}-channel image; the detector needs a "
              "single-channel brightfield frame", file=sys.stderr)
        return EXIT_BAD_INPUT
    if image.shape != expected:
        print(f"oemtwin: {image_path}: {image.shape[1]} x {image.shape[0]} px, but scenario "
              f"{scenario.name!r} has a {expected[1]} x {expected[0]} px camera", file=sys.stderr)
        return EXIT_BAD_INPUT
    if image.dtype not in (np.uint8, np.uint16):
        print(f"oemtwin: {image_path}: {image.dtype} pixels; expected 8- or 16-bit", file=sys.stderr)
        return EXIT_BAD_INPUT
    bit_depth = 8 if image.dtype == np.uint8 else optics.bit_depth
    detector = OemDetector(CogwheelGeometry.from_config(scenario.oems), optics.pixel_size_um,
                           bit_depth=bit_depth)
    print(json.dumps([d.as_dict() for d in detector.detect(image)], indent=2))
    return 0


def entry() -> int:
    """The console script: ``main`` that ends quietly when its reader closes the pipe."""
    try:
        return main()
    except BrokenPipeError:  # e.g. ``oemtwin detect ... | head``
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


if __name__ == "__main__":
    sys.exit(entry())
