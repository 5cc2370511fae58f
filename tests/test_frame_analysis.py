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


def test_the_child_process_finds_the_same_oems_and_labels_the_same_frame():
    scenario = load_scenario("paper-on-device")
    rig = SimulatedRig(scenario, 0, clock_s=lambda: 0.0)
    image = rig.camera.snap().image
    arguments = (CogwheelGeometry.from_config(scenario.oems), central(scenario.optics.pixel_size_um),
                 rig.camera.get_bit_depth(), LabelingSettings())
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
