"""Perception (III-D, III-E; ~8 Hz): where the OEMs are, visual servoing, lost OEMs.

Reads: the pose sensor (ground truth) or the camera and the stage's odometry
(vision); the OEMs' last poses and the patterns' positions. Update: the OEMs'
observed poses and seen flags, restarts of patterns that lag their OEM, the
failure of OEMs lost from view; with vision also the map M around the field
(stitched labeled frame, its clearance).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from hardware.interfaces import PoseSensor
from twin.engine import Update
from twin.interlock import Fault
from twin.perception.pipeline import Observation, VisionPerception
from twin.state import LoopState

PerceptionListener = Callable[[float, Observation, np.ndarray, np.ndarray], None]


def observation_update(state: LoopState, now_s: float, xy: np.ndarray, theta: np.ndarray,
                       seen: np.ndarray, lost_cause: Callable[[int], str]) -> Update:
    """The update of one observation: poses, visual servoing, lost OEMs.

    An OEM keeps its last observed pose while unseen. A light pattern farther
    than ``servo.leash_um`` from its OEM's observation restarts on it at rest:
    the trap has let go or lags too far behind (the paper keeps pattern and
    OEM close so that the DEP force suffices, IV-C); so does a parked OEM that the
    loop holds (``areas.parking.hold``). An active OEM unseen for
    ``servo.lost_after_s`` while its last pose lies inside the camera field,
    one radius from its edges, is lost (``lost_cause`` names why).
    """

    def apply() -> None:
        m = state.movers
        tasks = state.harvest.tasks
        state.oem_xy = np.where(seen[:, None], xy, state.oem_xy)
        state.oem_seen = seen
        state.last_seen_s[seen] = now_s
        leash = state.scenario.servo.leash_um
        for i in map(int, np.flatnonzero(seen)):
            if not state.trapped(i):
                continue
            if np.hypot(*(m.pos[i] - xy[i])) > leash:
                m.pos[i] = xy[i]
                m.theta[i] = theta[i]
                m.vel[i] = 0.0
                m.omega[i] = 0.0
                state.servo_restarts += 1
        half = np.array(state.camera_field_um) / 2 - state.oem_radius_um
        for i in map(int, np.flatnonzero(~seen)):
            task = tasks[i]
            in_view = bool(np.all(np.abs(state.oem_xy[i] - state.stage_xy) <= half))
            if (task.active and in_view
                    and now_s - state.last_seen_s[i] > state.scenario.servo.lost_after_s):
                state.fail(i, lost_cause(i), now_s)

    return apply


class TruthPerception:
    """Perception by the simulated pose sensor (paper IV-A): what a perfect detector reports."""

    name = "perception"

    def __init__(self, state: LoopState, pose_sensor: PoseSensor) -> None:
        self.state = state
        self.pose_sensor = pose_sensor

    def step(self, now_s: float) -> Update:
        xy, theta, seen = self.pose_sensor.oem_poses_um()
        return observation_update(self.state, now_s, xy, theta, seen, lambda i: "oem_out_of_fov")


@dataclass(frozen=True)
class VisionSnapshot:
    now_s: float
    odometry_um: np.ndarray
    stage_generation: int
    oem_xy: np.ndarray
    oem_theta: np.ndarray


class VisionPerceptionModule:
    """Grab, detect, track, stitch (III-D, III-E); OEM i is track i of the tracker.

    Offloadable: the frame is grabbed and processed on a worker in wall-clock time.
    Only this module touches the tracker and the stitcher. A frame older than the
    last one (the camera delivered nothing new) is no observation; none new for
    ``realtime.frame_gap_periods`` periods of running perception is a fault.
    """

    name = "perception"

    def __init__(self, state: LoopState, vision: VisionPerception) -> None:
        self.state = state
        self.vision = vision
        self.listeners: list[PerceptionListener] = []
        period_s = 1.0 / state.scenario.modules.perception.rate_hz
        self.period_s = period_s
        self.frame_gap_s = state.scenario.realtime.frame_gap_periods * period_s
        self._last_frame_timestamp_s: float | None = None
        self._last_read_s: float | None = None
        self._gap_since_s = 0.0  # loop time from which a new frame is awaited
        self.last_new_frame_wall_s: float | None = None  # for the watchdog (monotonic s)
        self.stale_updates = 0

    def read(self, now_s: float) -> VisionSnapshot:
        state = self.state
        if self._last_read_s is None or now_s - self._last_read_s > 1.5 * self.period_s:
            self._gap_since_s = now_s  # (re)started after a pause: frames are awaited from now
        self._last_read_s = now_s
        n = len(state.oem_xy)
        return VisionSnapshot(now_s, state.stage.odometry_now_um(), state.stage_generation,
                              state.oem_xy.copy(), state.movers.theta[:n].copy())

    def compute(self, snapshot: VisionSnapshot) -> Update | None:
        vision = self.vision
        now_s = snapshot.now_s
        frame = vision.camera.snap()
        if self._last_frame_timestamp_s is not None and frame.timestamp_s <= self._last_frame_timestamp_s:
            if now_s - self._gap_since_s > self.frame_gap_s:
                raise Fault("frame_gap", f"no new camera frame for {now_s - self._gap_since_s:.3f} s "
                            f"(bound {self.frame_gap_s:.3f} s)")
            return None
        self._last_frame_timestamp_s = frame.timestamp_s
        self._gap_since_s = now_s
        self.last_new_frame_wall_s = time.monotonic()
        tracked = np.array([t.xy_um for t in vision.tracker.tracks]).reshape(-1, 2)
        observation = vision.process(frame, snapshot.odometry_um, tracked)
        matched, _new = vision.tracker.update(observation.xy_um, observation.theta_rad,
                                              observation.apt, now_s)
        n = len(snapshot.oem_xy)
        xy, theta = snapshot.oem_xy.copy(), snapshot.oem_theta.copy()
        seen = np.zeros(n, bool)
        for track, detection in matched.items():
            if track < n:
                xy[track] = observation.xy_um[detection]
                theta[track] = observation.theta_rad[detection]
                seen[track] = True
        recovered = self._redetect(observation, snapshot, seen, xy, theta, now_s)
        # an OEM found again is no obstacle either: stitched, its own body would close its way
        window = vision.stitch(observation, xy[recovered])
        patch = None if window is None else vision.stitcher.clearance_patch(
            self.state.map.clearance_um, window, margin_um=4 * self.state.clearance_radius_um)
        for listener in self.listeners:
            listener(now_s, observation, xy, seen)
        share = self.state.scenario.vision.overexposed_share

        def cause(i: int) -> str:
            glare = vision.overexposed_share(observation, self.state.oem_xy[i])
            return "non_observable_oem" if glare >= share else "oem_out_of_fov"

        observe = observation_update(self.state, now_s, xy, theta, seen, cause)

        def apply() -> None:
            if self.state.stage_generation != snapshot.stage_generation:
                self.stale_updates += 1  # the stage moved since the frame: its positions are stale
                return
            if patch is not None:
                (r0, c0, r1, c1), values = patch
                self.state.map.clearance_um[r0:r1, c0:c1] = values
            for i in recovered:
                self.state.events.add(now_s, "redetected", oem=i,
                                      at_um=[round(float(v), 3) for v in xy[i]])
            observe()

        return apply

    def _redetect(self, observation: Observation, snapshot: VisionSnapshot, seen: np.ndarray,
                  xy: np.ndarray, theta: np.ndarray, now_s: float) -> list[int]:
        """``vision.redetect``: each trapped OEM (active, or parked and held) that the detector
        missed although its last pose is in the frame is searched for within one OEM diameter
        of that pose (its own template, relaxed threshold, merged blobs cut); found, it is
        seen (``xy``, ``theta``, ``seen`` and its track updated in place). Returns the OEMs
        found so."""
        state = self.state
        if not state.scenario.vision.redetect:
            return []
        vision = self.vision
        calibration = vision.calibration
        image = observation.frame.image
        height, width = image.shape
        diameter_um = state.scenario.oems.outer_diameter_um
        found_px = np.array([[d.x_px, d.y_px] for d in observation.detections]).reshape(-1, 2)
        recovered = []
        for i in map(int, np.flatnonzero(~seen)):
            if not state.trapped(i) or i >= len(vision.tracker.tracks):
                continue
            u, v = calibration.map_to_pixels(snapshot.oem_xy[i][None, :], observation.axis_um)[0]
            if not (0 <= u < width and 0 <= v < height):
                continue
            detection = vision.detector.search_near(
                image, float(u), float(v), diameter_um / calibration.pixel_size_um, found_px)
            if detection is None:
                continue
            uv = np.array([[detection.x_px, detection.y_px]])
            xy[i] = calibration.pixels_to_map_um(uv, observation.axis_um)[0]
            theta[i] = detection.theta_rad
            seen[i] = True
            track = vision.tracker.tracks[i]
            track.xy_um, track.theta_rad, track.last_seen_s = xy[i].copy(), theta[i], now_s
            found_px = np.vstack([found_px, uv])
            recovered.append(i)
        return recovered

    def step(self, now_s: float) -> Update | None:
        return self.compute(self.read(now_s))

