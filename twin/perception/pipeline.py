"""One perception cycle with vision (III-I2): grab, detect, place on the map, track, label, stitch.

Undistortion is applied where it is needed, not to the whole frame: detected
centres are undistorted as points, and the labeled frame (at 1/4 scale) is
undistorted as it is stitched into the map (each map pixel samples its
observed pixel). Both give what detection and labeling on an undistorted
frame would give, for a fraction of the cost of remapping 2048 x 2048 pixels.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hardware.interfaces import Camera, Frame
from scenarios.oem_geometry import CogwheelGeometry
from scenarios.schema import Scenario
from twin.calibration import LoopCalibration
from twin.perception.detection import Detection
from twin.perception.frame_analysis import FrameAnalysis, ProcessFrameAnalysis
from twin.perception.labeling import LabelingSettings
from twin.perception.slam import MapStitcher
from twin.perception.tracking import Tracker


@dataclass
class Observation:
    frame: Frame
    axis_um: np.ndarray
    detections: list[Detection]
    xy_um: np.ndarray  # (k, 2) detected centres on the map
    theta_rad: np.ndarray  # (k,) on the map
    apt: np.ndarray  # (k, rings)
    labeled: np.ndarray | None  # uint8 0/1 obstacles at the map's scale; None: not labeled

    @property
    def whole_frame(self) -> bool:
        """Was the whole frame analysed (detected and labeled), not only windows around OEMs?"""
        return self.labeled is not None


class VisionPerception:
    def __init__(self, scenario: Scenario, calibration: LoopCalibration, camera: Camera,
                 extent_um: tuple[float, float, float, float]) -> None:
        self.scenario = scenario
        self.calibration = calibration
        self.camera = camera
        self.bit_depth = camera.get_bit_depth()
        self.geometry = CogwheelGeometry.from_config(scenario.oems)
        self.labeling = LabelingSettings()
        self.analysis: FrameAnalysis | ProcessFrameAnalysis = FrameAnalysis(
            self.geometry, calibration.pixel_size_um, self.bit_depth, self.labeling)
        self.detector = self.analysis.detector
        self.stitcher = MapStitcher(calibration, extent_um, self.labeling.scale)
        v = scenario.vision
        radius = scenario.oems.outer_diameter_um / 2
        self.tracker = Tracker(match_radius_um=radius, reid_radius_um=v.reid_radius_um,
                               t_apt_r=v.t_apt_r)
        self.clear_radius_um = radius + v.oem_clear_margin_um
        self.whole_frame_every = v.whole_frame_every
        # the stage may stay within this of the last whole frame's odometry (one working pixel)
        self._stage_tolerance_um = calibration.pixel_size_um / self.detector.settings.scale
        self._whole_odometry_um: np.ndarray | None = None  # of the last whole frame
        self._since_whole = 0  # frames analysed in windows since then

    def observe(self, odometry_um: np.ndarray) -> Observation:
        """Grab a frame now and analyse it whole (:meth:`process`)."""
        return self.process(self.camera.snap(), odometry_um)

    def process(self, frame: Frame, odometry_um: np.ndarray, tracked_um: np.ndarray | None = None
                ) -> Observation:
        """Detect, place on the map and label one frame taken at stage odometry ``odometry_um``.

        With ``tracked_um`` ((k, 2) map um: the tracked OEMs' last positions) the frame is
        searched only in windows around them (not labeled), unless the stage has moved
        since the last whole frame or ``vision.whole_frame_every`` frames have passed.
        """
        axis = self.calibration.axis_um(odometry_um)
        odometry_um = np.asarray(odometry_um, float)
        windows_px = None
        if (tracked_um is not None and len(tracked_um) and self._whole_odometry_um is not None
                and self._since_whole + 1 < self.whole_frame_every
                and np.all(np.abs(odometry_um - self._whole_odometry_um) <= self._stage_tolerance_um)):
            windows_px = self.calibration.map_to_pixels(np.asarray(tracked_um, float).reshape(-1, 2),
                                                        axis)
        detections, labeled = self.analysis.analyse(frame.image, windows_px)
        if labeled is None:
            self._since_whole += 1
        else:
            self._whole_odometry_um, self._since_whole = odometry_um.copy(), 0
        uv = np.array([[d.x_px, d.y_px] for d in detections]).reshape(-1, 2)
        xy = self.calibration.pixels_to_map_um(uv, axis)
        theta = np.array([d.theta_rad for d in detections])  # the map's axes are the camera's
        rings = self.detector.settings.rings
        apt = np.array([d.apt for d in detections], float).reshape(len(detections), rings)
        return Observation(frame, axis, detections, xy, theta, apt, labeled)

    def analyse_in_a_process(self) -> None:
        """From now on, detection and labeling run in a child process (wall-clock runs)."""
        if isinstance(self.analysis, FrameAnalysis):
            height, width = self.camera.get_shape_px()
            self.analysis = ProcessFrameAnalysis(self.geometry, self.calibration.pixel_size_um,
                                                 self.bit_depth, self.labeling, (height, width))

    def close(self) -> None:
        self.analysis.close()

    def stitch(self, observation: Observation, also_oems_um: np.ndarray | None = None
               ) -> tuple[int, int, int, int] | None:
        """Write the observation's labeled frame into M; its OEMs, and the OEMs at
        ``also_oems_um`` ((k, 2) map um: found in the frame by other means), are not obstacles.
        A frame searched only in windows (not labeled) writes nothing but those OEMs'
        discs: a whole frame that missed an OEM stitched its body in as an obstacle, and the
        windows that find it free it again before the next whole frame.
        Returns the map window written (r0, c0, r1, c1); None: nothing changed."""
        oems = observation.xy_um if also_oems_um is None else \
            np.vstack([observation.xy_um, np.asarray(also_oems_um, float).reshape(-1, 2)])
        if observation.labeled is None:
            return self.stitcher.clear_discs(oems, self.clear_radius_um)
        return self.stitcher.integrate(observation.labeled, observation.axis_um, oems,
                                       self.clear_radius_um)

    def overexposed_share(self, observation: Observation, xy_um: np.ndarray) -> float:
        """The share of saturated pixels in an OEM-sized disc around a map point in the frame."""
        uv = self.calibration.map_to_pixels(np.asarray(xy_um, float)[None, :], observation.axis_um)[0]
        image = observation.frame.image
        radius = self.scenario.oems.outer_diameter_um / 2 / self.calibration.pixel_size_um
        h, w = image.shape
        x0, x1 = int(max(uv[0] - radius, 0)), int(min(uv[0] + radius + 1, w))
        y0, y1 = int(max(uv[1] - radius, 0)), int(min(uv[1] + radius + 1, h))
        if x1 <= x0 or y1 <= y0:
            return 0.0
        patch = image[y0:y1, x0:x1]
        return float((patch >= 2**self.bit_depth - 1).mean())
