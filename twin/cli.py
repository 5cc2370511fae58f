"""The ``oemtwin`` command line.

    oemtwin run SCENARIO [--seed N] [--out DIR] [--realtime [--fifo]] [--time-limit-s T] [--perception P]
                         [--calibration C] [--rig RIG] [--planner P]
    oemtwin sweep SCENARIO --repeats N --out DIR [--set KEY=V1,V2 ...] [--jobs J | --dask ADDR]
                           [--perception P] [--calibration C] [--planner P] [--quiet]
    oemtwin compare SWEEP_A SWEEP_B
    oemtwin plot RUN_DIR | SWEEP_DIR [--out DIR]
    oemtwin video RUN_DIR --out run.mp4 [--speed X] [--fps N] [--width-px W] [--camera]
    oemtwin calibrate SCENARIO [--seed N] [--out calibration.json]
    oemtwin calibrate --rig RIG [--yes] [--out calibration.json]
    oemtwin snap SCENARIO [--seed N] [--time T] --out DIR
    oemtwin dataset SCENARIO --frames N [--time T] [--first-seed S] --out DIR
                           [--format tiff16|png8] [--labels coco|yolo|yolo-pose] [--val-share F]
    oemtwin detect IMAGE | DATASET_DIR --scenario SCENARIO [--calibration FILE] [--out FILE]
    oemtwin check-rig RIG [--stage-step-um S]
    oemtwin planners list | check PLANNER | bench --planner P ... --out DIR  (twin/planners_command.py)

SCENARIO is a TOML file or the name of a built-in scenario (``paper-simulation``,
``paper-on-device``, ``smoke``). Bad input exits with status 2 and one line on stderr;
a run that the safety interlock ended exits 3 (a fault), 130 (SIGINT) or 143 (SIGTERM).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, NoReturn

from scenarios import Scenario, ScenarioError, load_scenario
from scenarios.schema import CALIBRATION_SOURCES

EXIT_BAD_INPUT = 2
# check-rig and calibrate have no loop to keep in time: a frame may take this long (the twin's
# first frames of a target compile and render for seconds on a cold numba cache)
_OFFLINE_FRAME_TIMEOUT_S = 15.0


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:  # one line, status 2, as for any bad input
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
    run.add_argument("--fifo", action="store_true",
                     help="with --realtime: the control thread at SCHED_FIFO priority")
    run.add_argument("--time-limit-s", type=float, default=None,
                     help="stop earlier than the scenario's time limit")
    run.add_argument("--quiet", action="store_true", help="no progress on stderr")
    run.add_argument("--perception", choices=("truth", "vision"), default=None,
                     help="override the scenario's perception")
    run.add_argument("--calibration", default=None, metavar="C",
                     help="override the scenario's calibration: nominal, measure, truth or a file")
    run.add_argument("--rig", type=Path, default=None,
                     help="a rig file: the devices to drive (default: the twin in process)")
    run.add_argument("--planner", default=None, metavar="P",
                     help="override the scenario's path planner: a built-in name or "
                          "package.module:Class")
    run.add_argument("--planner-options", default=None, metavar="JSON",
                     help="override the planner's options (a JSON object)")
    run.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                     help="set a scenario key (dotted, e.g. stage.max_speed_mm_s=2); repeatable")
    sweep = sub.add_parser("sweep", help="run a grid of settings x seeds 0..N-1 in parallel and "
                           "print Table I (resumable: finished runs are kept)")
    sweep.add_argument("scenario")
    sweep.add_argument("--repeats", type=int, required=True)
    sweep.add_argument("--set", action="append", default=[], metavar="KEY=V1,V2",
                       help="a grid axis: a dotted scenario key and its values; repeatable (the "
                            "grid is their cartesian product)")
    sweep.add_argument("--jobs", type=int, default=None,
                       help="local worker processes (default: cores)")
    sweep.add_argument("--dask", default=None, metavar="ADDR",
                       help="run on Dask: local:N (a LocalCluster) or tcp://HOST:8786 (a scheduler)")
    sweep.add_argument("--shared-records", action="store_true",
                       help="with --dask: workers write records into --out themselves (a path "
                            "that every worker shares); default: records come back to this client")
    sweep.add_argument("--quiet", action="store_true", help="no progress bar or summary line")
    sweep.add_argument("--out", type=Path, required=True)
    sweep.add_argument("--perception", choices=("truth", "vision"), default=None,
                       help="override the scenario's perception")
    sweep.add_argument("--calibration", default=None, metavar="C",
                       help="override the scenario's calibration: nominal, measure or truth (per seed)")
    sweep.add_argument("--planner", default=None, metavar="P",
                       help="override the scenario's path planner")
    sweep.add_argument("--planner-options", default=None, metavar="JSON",
                       help="override the planner's options (a JSON object)")
    calibrate = sub.add_parser("calibrate", help="calibrate the simulated rig's camera, stage and "
                               "projector (III-C); writes calibration.json and rig_truth.json beside it")
    calibrate.add_argument("scenario", nargs="?", default=None,
                           help="the simulated rig's scenario (with --rig: the rig file's)")
    calibrate.add_argument("--seed", type=int, default=0)
    calibrate.add_argument("--out", type=Path, default=Path("calibration.json"))
    calibrate.add_argument("--rig", type=Path, default=None,
                           help="calibrate the devices of this rig file, in wall-clock time")
    calibrate.add_argument("--yes", action="store_true",
                           help="with --rig: do not wait for the operator at each manual step")
    snap = sub.add_parser("snap", help="write the camera frame at simulated time T and its truth")
    snap.add_argument("scenario")
    snap.add_argument("--seed", type=int, default=0)
    snap.add_argument("--time", type=float, default=0.0, help="simulated seconds (default 0)")
    snap.add_argument("--out", type=Path, required=True)
    data = sub.add_parser("dataset", help="export labelled synthetic frames (COCO annotations; "
                          "with --labels yolo|yolo-pose also the Ultralytics YOLO layout)")
    data.add_argument("scenario")
    data.add_argument("--frames", type=int, required=True)
    data.add_argument("--time", type=float, default=0.0, help="simulated seconds into each run")
    data.add_argument("--first-seed", type=int, default=0)
    data.add_argument("--out", type=Path, required=True)
    data.add_argument("--format", dest="image_format", choices=("tiff16", "png8"), default=None,
                      help="image files: the camera's 16-bit TIFF (default with COCO labels) or "
                      "8-bit PNG, round(255 v / (2^bits - 1)) (default with YOLO labels)")
    data.add_argument("--labels", choices=("coco", "yolo", "yolo-pose"), default="coco",
                      help="yolo: also Ultralytics segment labels; yolo-pose: OEM boxes with "
                      "centre and aperture keypoints (default coco only)")
    data.add_argument("--val-share", type=float, default=0.2,
                      help="with YOLO labels: the share of seeds in the validation split "
                      "(default 0.2, every fifth)")
    check = sub.add_parser("check-rig", help="open each device of a rig file and run the checks "
                           "that are safe with a sample (the field stays off); prints a table")
    check.add_argument("rig", type=Path)
    check.add_argument("--stage-step-um", type=float, default=50.0,
                       help="how far the stage moves (and back) (default 50)")
    from twin import planners_command

    planners_command.add_parser(sub)
    compare = sub.add_parser("compare", help="per Table-I metric: B - A with its 95 %% interval "
                             "and a Mann-Whitney U test")
    compare.add_argument("sweep_a", type=Path, help="a sweep directory, or a cell of a grid")
    compare.add_argument("sweep_b", type=Path)
    plot = sub.add_parser("plot", help="draw a run (map, trajectories, failures, fields of view) "
                          "or a sweep (Table-I distributions, a metric against a grid key)")
    plot.add_argument("path", type=Path, help="a run directory or a sweep directory")
    plot.add_argument("--out", type=Path, default=None,
                      help="where the PNG and SVG files go (default: RUN_DIR, or SWEEP_DIR/plots)")
    video = sub.add_parser("video", help="replay a run from its record as an MP4")
    video.add_argument("run_dir", type=Path)
    video.add_argument("--out", type=Path, required=True, help="the .mp4 file to write")
    video.add_argument("--speed", type=float, default=20.0,
                       help="simulated seconds per video second (default 20)")
    video.add_argument("--fps", type=int, default=20, help="frames per second (default 20)")
    video.add_argument("--width-px", type=int, default=960, help="frame width (default 960)")
    video.add_argument("--camera", action="store_true",
                       help="beside the map, the camera's frames: the run re-run on the twin from "
                            "its record (scenario.json and seed), checked against its trajectories")
    detect = sub.add_parser("detect", help="find OEMs in a brightfield image (prints JSON), or "
                            "in every image of a data set (prints COCO AP and AR)")
    detect.add_argument("path", type=Path, help="an image, or a directory with annotations.json")
    detect.add_argument("--scenario", required=True,
                        help="the scenario whose OEM geometry and optics the image follows")
    detect.add_argument("--calibration", type=Path, default=None,
                        help="a calibration file whose pixel size to use (default: search for "
                             "the pixel size within 12 %% of the scenario's, in every frame)")
    detect.add_argument("--out", type=Path, default=None,
                        help="with a data set: the COCO results file (default "
                             "DATASET_DIR/detections.json)")
    return parser


def _positive(name: str, value: float | None) -> None:
    if value is not None and value <= 0:
        print(f"oemtwin: {name} must be positive (got {value})", file=sys.stderr)
        raise SystemExit(EXIT_BAD_INPUT)


# Errors that mean bad input, besides ScenarioError: (module, class). Each is looked up only if
# its module is loaded (an error of a module never imported cannot be one of them), so that
# `oemtwin --help` and input errors need not import OpenCV, scipy and numba (about a second).
_BAD_INPUT_ERRORS = (("twin.calibration.camera", "CalibrationError"),
                     ("twin.calibration.file", "CalibrationFileError"),
                     ("twin.planning.registry", "PlannerError"))


def _is_bad_input(exc: Exception) -> bool:
    if isinstance(exc, ScenarioError):
        return True
    for module, name in _BAD_INPUT_ERRORS:
        error = getattr(sys.modules.get(module), name, None)
        if isinstance(error, type) and isinstance(exc, error):
            return True
    return False


def main(argv: list[str] | None = None) -> int:
    """The command line; bad input of any kind exits 2 with one line on stderr."""
    try:
        return _main(argv)
    except Exception as exc:
        if not _is_bad_input(exc):
            raise
        print(f"oemtwin: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT


def _main(argv: list[str] | None) -> int:
    from numerics.threads import blas_on_one_thread_by_default

    args = _parser().parse_args(argv)
    blas_on_one_thread_by_default()
    if args.command == "planners":
        from twin import planners_command

        return planners_command.run(args)
    if args.command == "compare":
        from twin.compare import compare_command

        return compare_command(args.sweep_a, args.sweep_b)
    if args.command in ("plot", "video"):
        return _draw(args)
    if args.command == "detect":
        from twin import detect_command

        return detect_command.run(args.path, args.scenario, args.calibration, args.out)
    if args.command == "check-rig":
        _positive("--stage-step-um", args.stage_step_um)
        return _check_rig(args.rig, args.stage_step_um)
    if args.command == "calibrate" and args.rig is not None:
        return _calibrate_rig(args.rig, args.scenario, args.out, args.yes)
    if args.command == "calibrate" and args.scenario is None:
        print("oemtwin: calibrate: name a SCENARIO (the simulated rig) or --rig RIG", file=sys.stderr)
        return EXIT_BAD_INPUT
    scenario = load_scenario(args.scenario)
    if getattr(args, "perception", None) is not None:
        scenario = scenario.model_copy(update={"perception": args.perception})
    if getattr(args, "calibration", None) is not None:
        scenario = _with_calibration(scenario, args.calibration)
    scenario = _with_planner(scenario, getattr(args, "planner", None),
                             getattr(args, "planner_options", None))
    from twin.grid import parse_settings, with_overrides

    settings = parse_settings(getattr(args, "set", []))
    if args.command == "run":
        for setting in settings:
            if len(setting.values) > 1:
                raise ScenarioError(f"--set {setting.key}: run takes one value (a sweep takes "
                                    "several)")
        scenario = with_overrides(scenario, {s.key: s.values[0] for s in settings})
    calibration_path = scenario.calibration_path()
    if calibration_path is not None and args.command in ("run", "sweep"):
        from twin.calibration.file import read_calibration

        read_calibration(calibration_path)  # a bad file fails before anything starts
    if args.command in ("run", "sweep"):
        from scenarios.map_image import map_image_obstacles
        from twin.grid import cell_scenarios
        from twin.planning.registry import scenario_planner

        for _cell, cell_scenario in cell_scenarios(scenario, settings):
            scenario_planner(cell_scenario.pathfinding)  # so does a planner that cannot be built
            map_image_obstacles(cell_scenario)  # and a drawn device that cannot be read
    if args.command == "calibrate":
        return _calibrate(scenario, args.seed, args.out)
    if args.command == "run":
        _positive("--time-limit-s", args.time_limit_s)
        if args.seed < 0:
            print(f"oemtwin: --seed must not be negative (got {args.seed})", file=sys.stderr)
            return EXIT_BAD_INPUT
        from twin.run import run_scenario

        out = args.out or Path("runs") / f"{scenario.name}-seed{args.seed}"
        if not args.quiet:
            print(f"oemtwin: running {scenario.name} seed {args.seed} -> {out}", file=sys.stderr)
        if args.fifo and not args.realtime:
            print("oemtwin: --fifo needs --realtime", file=sys.stderr)
            return EXIT_BAD_INPUT
        rig_file = None
        if args.rig is not None:
            from hardware.rig_file import load_rig_file

            rig_file = load_rig_file(args.rig)
            if not args.realtime and (rig_file.uses("micromanager") or rig_file.uses("visa")):
                print(f"oemtwin: --rig {args.rig}: its devices keep wall-clock time; add --realtime",
                      file=sys.stderr)
                return EXIT_BAD_INPUT
        from hardware.interfaces import DeviceError

        try:
            record = run_scenario(scenario, args.seed, out, realtime=args.realtime,
                                  progress=not args.quiet, time_limit_s=args.time_limit_s,
                                  fifo=args.fifo, rig_file=rig_file)
        except DeviceError as exc:
            print(f"oemtwin: {args.rig}: {exc}; the field is off", file=sys.stderr)
            return EXIT_BAD_INPUT
        timing = record.pop("_timing")
        print(json.dumps(record["metrics"], indent=2, sort_keys=True))
        if args.realtime:
            print(f"oemtwin: {realtime_summary(timing)}", file=sys.stderr)
        elif not args.quiet:
            print(f"oemtwin: {timing['sim_time_s']:.1f} simulated s in {timing['run_wall_s']:.1f} "
                  f"wall s ({timing['sim_s_per_wall_s']}x real time)", file=sys.stderr)
        aborted = record.get("aborted")
        if aborted is not None:
            from twin.interlock import exit_status

            print(f"oemtwin: run aborted at {aborted['at_s']:.3f} s: {aborted['cause']} "
                  f"({aborted['detail']}); the field is off; record in {out}", file=sys.stderr)
            return exit_status(aborted["cause"])
        return 0
    if args.command in ("snap", "dataset"):
        if args.time < 0:
            print(f"oemtwin: --time must not be negative (got {args.time})", file=sys.stderr)
            return EXIT_BAD_INPUT
        from twin import snapshot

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
            if not 0 <= args.val_share < 1:
                print(f"oemtwin: --val-share must lie in [0, 1) (got {args.val_share})",
                      file=sys.stderr)
                return EXIT_BAD_INPUT
            from twin import dataset

            # YOLO trainers read 8-bit images: OpenCV's default read of a 16-bit TIFF keeps
            # only its high byte
            image_format: dataset.ImageFormat = (
                args.image_format or ("tiff16" if args.labels == "coco" else "png8"))
            counts = dataset.dataset(scenario, args.frames, args.out, args.time, args.first_seed,
                                     image_format, args.labels, args.val_share)
            print(f"oemtwin: {counts['images']} frames, {counts['annotations']} annotations "
                  f"-> {args.out}", file=sys.stderr)
        return 0
    if args.command == "sweep":
        _positive("--repeats", args.repeats)
        _positive("--jobs", args.jobs)
        from scenarios.rig import has_ranges
        from twin.executors import ExecutorError, make_executor
        from twin.sweep import SweepError, SweepInterrupted, run_sweep

        if scenario.calibration_path() is not None and has_ranges(scenario) and args.repeats > 1:
            print(f"oemtwin: scenario {scenario.name!r} draws a rig per seed, so one calibration file "
                  "cannot serve a sweep: use --calibration measure", file=sys.stderr)
            return EXIT_BAD_INPUT
        try:
            executor = make_executor(args.jobs, args.dask, args.shared_records)
        except ExecutorError as exc:
            print(f"oemtwin: {exc}", file=sys.stderr)
            return EXIT_BAD_INPUT
        try:
            report = run_sweep(scenario, args.repeats, args.out, settings, executor,
                               progress=False if args.quiet else None)
        except SweepError as exc:
            print(f"oemtwin: {exc}", file=sys.stderr)
            return EXIT_BAD_INPUT
        except SweepInterrupted as exc:
            print(f"oemtwin: sweep interrupted: {exc}", file=sys.stderr)
            return 130
        finally:
            executor.close()
        print(report.markdown, end="")
        for run_dir, error in report.failures:  # even with --quiet: a failure is never silent
            print(f"oemtwin: {run_dir} failed: {error} (its failed.json holds the traceback)",
                  file=sys.stderr)
        if not args.quiet:
            failed = f", {report.failed} failed" if report.failed else ""
            print(f"oemtwin: {report.ran} runs{failed} ({report.reused} already recorded) on "
                  f"{executor.name} in {report.wall_s:.1f} s -> {args.out}", file=sys.stderr)
        return 1 if report.failed else 0
    return EXIT_BAD_INPUT


def _draw(args: argparse.Namespace) -> int:
    """``oemtwin plot`` and ``oemtwin video``: files from records alone; prints what it wrote."""
    from analysis.run_record import RecordError, read_run

    try:
        if args.command == "video":
            _positive("--speed", args.speed)
            _positive("--fps", args.fps)
            if args.width_px < 64:
                raise RecordError(f"--width-px must be at least 64 (got {args.width_px})")
            if args.out.suffix.lower() != ".mp4":
                raise RecordError(f"--out {args.out}: must name an .mp4 file")
            from analysis.video import write_video

            camera = None
            if args.camera:
                from functools import partial

                from twin.replay import camera_frames, recorded_scenario

                recorded_scenario(args.run_dir)  # a record that cannot be re-run fails first
                camera = partial(camera_frames, args.run_dir)
            frames = write_video(read_run(args.run_dir), args.out, args.speed, args.fps,
                                 args.width_px, camera)
            print(f"oemtwin: {args.out}: {frames} frames at {args.fps} fps ({args.speed:g}x)",
                  file=sys.stderr)
            return 0
        from analysis.plots import plot_run, plot_sweep

        path = args.path
        if (path / "result.json").is_file():
            written = plot_run(read_run(path), (args.out or path) / "plot")
        elif path.is_dir():
            written = plot_sweep(path, args.out or path / "plots")
        else:
            raise RecordError(f"{path}: no such run or sweep directory")
    except RecordError as exc:
        print(f"oemtwin: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    for file in written:
        print(file)
    return 0


def _with_planner(scenario: Scenario, planner: str | None, options_json: str | None) -> Scenario:
    """The scenario with --planner / --planner-options applied (validated by the schema)."""
    update: dict[str, object] = {}
    if planner is not None:
        update["planner"] = planner
    if options_json is not None:
        try:
            options = json.loads(options_json)
        except ValueError as exc:
            raise ScenarioError(f"--planner-options: not JSON ({exc})") from None
        if not isinstance(options, dict):
            raise ScenarioError("--planner-options: not a JSON object")
        update["planner_options"] = options
    if not update:
        return scenario
    return scenario.model_copy(update={"pathfinding": scenario.pathfinding.model_copy(update=update)})


def realtime_summary(timing: dict) -> str:
    """One line: each module's achieved rate and p99 lag, and missed starts."""
    parts = []
    for name, t in sorted(timing["modules"].items()):
        if t["calls"]:
            missed = f", {t['missed_starts']} missed" if t["missed_starts"] else ""
            parts.append(f"{name} {t['achieved_rate_hz']:.1f} Hz (p99 lag "
                         f"{t['p99_lag_s'] * 1e3:.2f} ms{missed})")
    return f"{timing['run_wall_s']:.1f} wall s: " + "; ".join(parts)


def wall_clock() -> Callable[[], float]:
    """Seconds since now, on the monotonic clock: a rig's clock outside a run."""
    start = time.monotonic()
    return lambda: time.monotonic() - start


def _open_offline(path: Path, scenario_name: str | None) -> tuple[Any, Scenario, Any] | int:
    """(rig file, scenario, opened rig) of a rig file, on the wall clock, for check-rig and
    calibrate; or the exit status after one line, when a device cannot be opened."""
    from hardware.interfaces import DeviceError
    from hardware.rig import open_rig
    from hardware.rig_file import load_rig_file

    rig_file = load_rig_file(path)
    scenario = load_scenario(scenario_name or rig_file.scenario_ref())
    try:
        rig = open_rig(rig_file, scenario, rig_file.seed, wall_clock(),
                       camera_timeout_s=_OFFLINE_FRAME_TIMEOUT_S)
    except DeviceError as exc:
        print(f"oemtwin: {path}: {exc}; the field is off", file=sys.stderr)
        return EXIT_BAD_INPUT
    return rig_file, scenario, rig


def _check_rig(path: Path, stage_step_um: float) -> int:
    """``oemtwin check-rig``: a row per device; 0 when every check passed, 1 otherwise."""
    from hardware.check_rig import check_rig

    opened = _open_offline(path, None)
    if isinstance(opened, int):
        return opened
    rig_file, _scenario, rig = opened
    try:
        rows, timings = check_rig(rig, rig_file.devices.model_dump(), stage_step_um)
    finally:
        rig.close()
    print(f"{'device':<20}{'backend':<14}result")
    for row in rows:
        print(f"{row.device:<20}{row.backend:<14}{'pass' if row.passed else 'FAIL: ' + '; '.join(row.failures)}")
    names = {"frame_interval_ms": "frame interval {} ms", "stage_move_and_settle_s":
             "stage move and settle {} s", "slm_update_ms": "SLM update {} ms",
             "ring_raster_ms": "ring raster {} ms"}
    print("; ".join(names[k].format(v) for k, v in timings.items()))
    failed = sum(not row.passed for row in rows)
    print(f"oemtwin: {rig_file.name}: {len(rows) - failed} of {len(rows)} devices passed; the "
          "field is off", file=sys.stderr)
    return 1 if failed else 0


def _operator(yes: bool) -> Callable[[str], None]:
    """``ask(step)``: print the step and wait for Enter (``--yes``: only print it)."""

    def ask(step: str) -> None:
        if yes:
            print(f"oemtwin: {step} (--yes: not waiting)", file=sys.stderr)
            return
        print(f"oemtwin: {step}, then press Enter", file=sys.stderr, end=" ", flush=True)
        if not sys.stdin.readline():
            print(file=sys.stderr)
            raise OperatorAbsent(f"{step}: no operator answered (standard input closed); "
                                 "use --yes for scripted use")

    return ask


class OperatorAbsent(RuntimeError):
    """A manual step found nobody at the terminal."""


def _calibrate_rig(path: Path, scenario_name: str | None, out: Path, yes: bool) -> int:
    """``oemtwin calibrate --rig``: calibration.json (and rig_truth.json on the twin)."""
    from hardware.interfaces import DeviceError
    from twin.calibration.accuracy import calibration_errors
    from twin.calibration.file import to_loop_calibration
    from twin.calibration.on_rig import calibrate_on_rig
    from twin.records import dumps_json, write_files_atomic
    from twin.run import sensed_by_twin

    if out.suffix != ".json" or out.is_dir():
        print(f"oemtwin: --out {out}: must name a .json file", file=sys.stderr)
        return EXIT_BAD_INPUT
    opened = _open_offline(path, scenario_name)
    if isinstance(opened, int):
        return opened
    rig_file, scenario, rig = opened
    say = lambda message: print(f"oemtwin: {message}", file=sys.stderr)
    try:
        content, truth = calibrate_on_rig(rig_file, scenario, rig, _operator(yes),
                                          sensed_by_twin(rig_file), say)
    except (DeviceError, OperatorAbsent) as exc:
        print(f"oemtwin: calibration stopped: {exc}; the field is off", file=sys.stderr)
        return EXIT_BAD_INPUT
    finally:
        rig.close()
    files: dict[Path, str] = {out: dumps_json(content)}
    report: dict[str, object] = {"quality": content["quality"]}
    if truth is not None:
        files[out.parent / "rig_truth.json"] = dumps_json(truth)
        errors = calibration_errors(to_loop_calibration(content), to_loop_calibration(truth))
        report["errors_against_rig_truth"] = {k: round(v, 6) for k, v in errors.items()}
    write_files_atomic(files)
    print(f"oemtwin: {' and '.join(str(p) for p in files)} written", file=sys.stderr)
    print(json.dumps(report, indent=2, sort_keys=True))
    return 0


def _with_calibration(scenario: Scenario, value: str) -> Scenario:
    """The scenario with its calibration overridden from the command line (paths from the cwd)."""
    if value not in CALIBRATION_SOURCES:
        if not value.endswith(".json"):
            raise ScenarioError(f'--calibration: "nominal", "measure", "truth" or a .json file, '
                                f'got {value!r}')
        value = str(Path(value).resolve())
    return scenario.model_copy(update={"calibration": value})


def _calibrate(scenario: Scenario, seed: int, out: Path) -> int:
    """``oemtwin calibrate``: measure the simulated rig; calibration.json + rig_truth.json."""
    if seed < 0:
        print(f"oemtwin: --seed must not be negative (got {seed})", file=sys.stderr)
        return EXIT_BAD_INPUT
    if out.suffix != ".json" or out.is_dir():
        print(f"oemtwin: --out {out}: must name a .json file", file=sys.stderr)
        return EXIT_BAD_INPUT
    from twin.calibration.accuracy import calibration_errors
    from twin.calibration.file import to_loop_calibration
    from twin.calibration.simulated import calibrate_simulated
    from twin.records import dumps_json, write_files_atomic

    content, truth = calibrate_simulated(
        scenario, seed, lambda message: print(f"oemtwin: {message}", file=sys.stderr))
    errors = calibration_errors(to_loop_calibration(content), to_loop_calibration(truth))
    write_files_atomic({out: dumps_json(content), out.parent / "rig_truth.json": dumps_json(truth)})
    print(f"oemtwin: {out} and {out.parent / 'rig_truth.json'} written", file=sys.stderr)
    print(json.dumps({"quality": content["quality"],
                      "errors_against_rig_truth": {k: round(v, 6) for k, v in errors.items()}},
                     indent=2, sort_keys=True))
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
