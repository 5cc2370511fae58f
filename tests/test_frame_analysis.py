"""Detection and labeling in a child process give what they give in the calling thread."""

from __future__ import annotations

import numpy as np
import pytest

from hardware.simulated import SimulatedRig
from scenarios import load_scenario
from scenarios.oem_geometry import CogwheelGeometry
from scenarios.schema import central
from twin.perception.frame_analysis import FrameAnalysis, ProcessFrameAnalysis
from twin.perception.labeling import LabelingSettings


def frame_and_analysis_arguments() -> tuple[np.ndarray, tuple]:
    """A frame of paper-on-device seed 0, and FrameAnalysis's arguments for its camera."""
    scenario = load_scenario("paper-on-device")
    rig = SimulatedRig(scenario, 0, clock_s=lambda: 0.0)
    return rig.camera.snap().image, (
        CogwheelGeometry.from_config(scenario.oems), central(scenario.optics.pixel_size_um),
        rig.camera.get_bit_depth(), LabelingSettings())


def test_the_child_process_finds_the_same_oems_and_labels_the_same_frame():
    image, arguments = frame_and_analysis_arguments()
    inline = FrameAnalysis(*arguments).analyse(image)
    child = ProcessFrameAnalysis(*arguments, shape=image.shape)
    try:
        for _ in range(2):  # the shared buffer is reused frame after frame
            detections, labeled = child.analyse(image)
            assert detections == inline[0] and len(detections) > 0
            assert np.array_equal(labeled, inline[1])
        with pytest.raises(ValueError, match="frames of"):
            child.analyse(image[:100])
    finally:
        child.close()
    child.close()  # idempotent


def test_the_child_process_searches_windows_as_the_calling_thread_does():
    image, arguments = frame_and_analysis_arguments()
    inline = FrameAnalysis(*arguments)
    whole, _labeled = inline.analyse(image)
    windows = np.array([[d.x_px, d.y_px] for d in whole])
    child = ProcessFrameAnalysis(*arguments, shape=image.shape)
    try:
        # before a whole frame there is no envelope: the whole frame, labeled
        assert child.analyse(image, windows)[1] is not None
        found, labeled = child.analyse(image, windows)
        assert labeled is None and found == inline.analyse(image, windows)[0]
        assert len(found) == len(whole) > 0
    finally:
        child.close()


def test_frames_between_whole_ones_are_searched_around_the_tracked_oems():
    """VisionPerception analyses one frame in vision.whole_frame_every whole, the others in
    windows around the tracked OEMs (not labeled); a stage move starts a whole frame; with
    whole_frame_every = 1 every frame is whole."""
    from twin.calibration import LoopCalibration
    from twin.grid import with_overrides
    from twin.perception.pipeline import VisionPerception

    def whole_frames(every: int, moves: dict[int, float]) -> tuple[list[bool], list[int]]:
        """(whole or not, per frame; tracked OEMs found, per windowed frame)"""
        scenario = with_overrides(load_scenario("paper-on-device"),
                                  {"perception": "vision", "vision.whole_frame_every": every})
        clock = [0.0]
        rig = SimulatedRig(scenario, 0, clock_s=lambda: clock[0])
        vision = VisionPerception(scenario, LoopCalibration.nominal(scenario), rig.camera,
                                  (0.0, 0.0, 3300.0, 2300.0))
        odometry = np.array(rig.stage.get_position_um(), float)
        tracked = None
        kinds, counts = [], []
        for k in range(12):
            clock[0] = k / 8
            odometry = odometry + [moves.get(k, 0.0), 0.0]
            observation = vision.process(rig.camera.snap(), odometry, tracked)
            if tracked is None:
                tracked = observation.xy_um
            kinds.append(observation.whole_frame)
            if not observation.whole_frame:  # each tracked OEM found near where it was
                near = np.linalg.norm(observation.xy_um[:, None] - tracked[None], axis=2) < 20.0
                counts.append(int(near.any(axis=0).sum()))
            assert (observation.labeled is None) != observation.whole_frame
        tracked_oems.extend(tracked)
        return kinds, counts

    tracked_oems: list[np.ndarray] = []
    kinds, counts = whole_frames(8, {})
    assert kinds == [True] + [False] * 7 + [True] + [False] * 3
    assert counts == [len(tracked_oems)] * 10 and len(tracked_oems) >= 4
    # the stage moved by 5 um (more than a working pixel) before frame 3: whole; a tenth of
    # a micrometre (encoder noise) before frame 5: windows still
    kinds, _ = whole_frames(8, {3: 5.0, 5: 0.1})
    assert kinds == [True, False, False, True] + [False] * 7 + [True]
    kinds, _ = whole_frames(1, {})
    assert all(kinds)


def test_a_frame_searched_in_windows_frees_the_oems_it_found_in_m():
    """A whole frame that missed an OEM stitched its body into M as an obstacle; a windowed
    frame that finds it frees its disc (and says where, for the clearance), and writes
    nothing else; when nothing is to be freed it returns None."""
    from hardware.interfaces import Frame
    from twin.calibration import LoopCalibration
    from twin.perception.pipeline import Observation, VisionPerception

    scenario = load_scenario("paper-on-device")

    class _Camera:
        def get_bit_depth(self) -> int:
            return 16

    vision = VisionPerception(scenario, LoopCalibration.nominal(scenario), _Camera(),
                              (0.0, 0.0, 3300.0, 2300.0))
    stitcher = vision.stitcher
    stitcher.obstacles[:] = 0
    stitcher.obstacles[100:140, 200:240] = 1  # an OEM's body, stitched in
    stitcher.obstacles[10:20, 10:20] = 1  # a structure elsewhere
    before = stitcher.obstacles.copy()
    oem_um = stitcher.origin_um + (np.array([220.0, 120.0]) + 0.5) * stitcher.resolution_um
    windowed = Observation(Frame(np.zeros((4, 4), np.uint16), 0.0, 10.0), np.zeros(2), [],
                           oem_um[None, :], np.zeros(1), np.zeros((1, 8)), None)
    window = vision.stitch(windowed)
    assert window is not None
    r0, c0, r1, c1 = window
    yy, xx = np.mgrid[0:before.shape[0], 0:before.shape[1]]
    disc = np.hypot(xx - 220, yy - 120) <= vision.clear_radius_um / stitcher.resolution_um - 1
    assert not stitcher.obstacles[disc].any() and before[disc].any()
    assert np.array_equal(stitcher.obstacles[~disc & ~((yy >= r0) & (yy < r1) & (xx >= c0) & (xx < c1))],
                          before[~disc & ~((yy >= r0) & (yy < r1) & (xx >= c0) & (xx < c1))])
    assert stitcher.obstacles[10:20, 10:20].all()
    assert vision.stitch(windowed) is None  # nothing left to free
