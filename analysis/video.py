"""A run replayed from its record as an MP4 (imageio-ffmpeg, H.264): the map M with its areas
and targets, each OEM with its light pattern, heading and trail, the camera's field of view,
failures where they happened; sped up. Drawn with OpenCV, one frame at a time."""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from pathlib import Path

import cv2
import numpy as np

from analysis.plots import oem_colours
from analysis.run_record import RunRecord

_BLOCK = 16  # H.264 macro blocks: frame sides a multiple of 16 (no resize by the writer)
_TRAIL_S = 60.0


def _bgr(colour: tuple[float, ...]) -> tuple[int, int, int]:
    r, g, b = (int(round(255 * c)) for c in colour[:3])
    return b, g, r


class _Canvas:
    """Map micrometres -> frame pixels (y up on the map, down in the frame)."""

    def __init__(self, size_um: tuple[float, float], width_px: int) -> None:
        width_um, height_um = size_um
        self.width_px = max(_BLOCK, width_px // _BLOCK * _BLOCK)
        scale = self.width_px / width_um
        self.height_px = max(_BLOCK, int(round(height_um * scale)) // _BLOCK * _BLOCK)
        self.scale = (self.width_px / width_um, self.height_px / height_um)

    def px(self, xy_um: np.ndarray) -> tuple[int, int]:
        return (int(round(xy_um[0] * self.scale[0])),
                int(round(self.height_px - xy_um[1] * self.scale[1])))

    def length(self, um: float) -> int:
        return max(1, int(round(um * self.scale[0])))


def _background(record: RunRecord, canvas: _Canvas) -> np.ndarray:
    free = cv2.resize((~record.obstacles).astype(np.uint8) * 255, (canvas.width_px, canvas.height_px),
                      interpolation=cv2.INTER_AREA)[::-1]
    image = cv2.cvtColor(np.where(free > 127, 245, 40).astype(np.uint8), cv2.COLOR_GRAY2BGR)
    for key, colour in (("dropoff_um", (44, 160, 44)), ("parking_um", (180, 119, 31))):
        x0, y0, x1, y1 = record.map[key]
        cv2.rectangle(image, canvas.px(np.array([x0, y1])), canvas.px(np.array([x1, y0])), colour, 2)
    for slot in np.asarray(record.map["parking_slots_um"]).reshape(-1, 2):
        cv2.drawMarker(image, canvas.px(slot), (180, 119, 31), cv2.MARKER_CROSS, 8, 1)
    return image


def _target_taken_s(record: RunRecord) -> dict[int, float]:
    """When each target was picked up (it then travels with its OEM, and leaves the map)."""
    return {row["target"]: row["t_s"] for row in record.events if row["event"] == "pick_up"}


def _carried(record: RunRecord) -> list[tuple[int, float, float]]:
    """(oem, from_s, to_s) while an OEM carries cargo: from a pick-up to its release."""
    spans: list[tuple[int, float, float]] = []
    since: dict[int, float] = {}
    for row in record.events:
        if row["event"] == "pick_up":
            since.setdefault(row["oem"], row["t_s"])
        elif row["event"] == "release" and row["oem"] in since:
            spans.append((row["oem"], since.pop(row["oem"]), row["t_s"]))
    spans += [(oem, start, np.inf) for oem, start in since.items()]
    return spans


def _stage_axis(record: RunRecord) -> list[tuple[float, np.ndarray]]:
    return [(row["t_s"] + row.get("duration_s", 0.0), np.asarray(row["to_um"], float))
            for row in record.events if row["event"] == "stage_move"]


def frame_times_s(record: RunRecord, speed: float, fps: int) -> np.ndarray:
    """The simulated time of each video frame."""
    rows = record.trajectories
    end_s = float(rows[:, 0].max()) if len(rows) else 0.0
    return np.arange(0.0, end_s + 1e-9, speed / fps)


def _beside(frame: np.ndarray, camera: np.ndarray) -> np.ndarray:
    """The map view and the camera's frame (grey, scaled to the same height) side by side."""
    height = frame.shape[0]
    width = max(_BLOCK, int(round(camera.shape[1] * height / camera.shape[0])) // _BLOCK * _BLOCK)
    # the camera's rows run along +y: flipped, its frame is upright like the map beside it
    small = cv2.resize(camera[::-1], (width, height), interpolation=cv2.INTER_AREA)
    side = cv2.cvtColor(small, cv2.COLOR_GRAY2BGR)
    cv2.putText(side, "camera (y up)", (10, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 255, 255), 1,
                cv2.LINE_AA)
    return np.hstack([frame, side])


class _Scene:
    """Everything that a frame of the replay draws, prepared once from the record."""

    def __init__(self, record: RunRecord, width_px: int, speed: float) -> None:
        self.speed = speed
        self.canvas = canvas = _Canvas(tuple(record.map["size_um"]), width_px)
        self.background = _background(record, canvas)
        rows = record.trajectories
        self.oems = [o["id"] for o in record.result["oems"]]
        self.colours = [_bgr(c) for c in oem_colours(len(self.oems))]
        self.tracks = {oem: rows[rows[:, 1] == oem] for oem in self.oems
                       if (rows[:, 1] == oem).any()}
        self.targets = np.asarray(record.map["targets_um"]).reshape(-1, 2)
        self.taken = _target_taken_s(record)
        self.carried = _carried(record)
        self.axes = _stage_axis(record)
        self.field_um = record.map["camera_field_um"]
        self.failures = [(row["t_s"], row["oem"], row["cause"]) for row in record.events
                         if row["event"] == "failure"]
        self.oem_radius_um = record.map["oem_radius_um"]
        self.radius = canvas.length(self.oem_radius_um)
        self.pattern = canvas.length(record.map.get("pattern_radius_um", self.oem_radius_um))

    def _position(self, oem: int, t: float) -> np.ndarray:
        track = self.tracks[oem]
        return np.array([np.interp(t, track[:, 0], track[:, 2]), np.interp(t, track[:, 0], track[:, 3])])

    def _oem(self, frame: np.ndarray, oem: int, colour: tuple[int, int, int], t: float) -> None:
        track, canvas = self.tracks[oem], self.canvas
        xy = self._position(oem, t)
        row = max(0, int(np.searchsorted(track[:, 0], t, side="right")) - 1)
        theta = float(track[row, 4])
        past = track[(track[:, 0] <= t) & (track[:, 0] >= t - _TRAIL_S)]
        if len(past) > 1:
            points = np.array([canvas.px(p) for p in past[:, 2:4]], np.int32)
            cv2.polylines(frame, [points], False, colour, 1, cv2.LINE_AA)
        centre = canvas.px(xy)
        cv2.circle(frame, centre, self.pattern, (0, 200, 255), 1, cv2.LINE_AA)  # the light pattern
        cv2.circle(frame, centre, self.radius, colour, -1, cv2.LINE_AA)
        heading = xy + 1.6 * self.oem_radius_um * np.array([np.cos(theta), np.sin(theta)])
        cv2.line(frame, centre, canvas.px(heading), (20, 20, 20), 1, cv2.LINE_AA)
        if any(o == oem and start <= t < stop for o, start, stop in self.carried):
            cv2.circle(frame, centre, max(2, self.radius // 3), (189, 103, 148), -1, cv2.LINE_AA)

    def frame(self, t: float) -> np.ndarray:
        """The map view at simulated time ``t`` (BGR)."""
        canvas, frame = self.canvas, self.background.copy()
        for k, xy in enumerate(self.targets):
            if self.taken.get(k, np.inf) > t:
                cv2.ellipse(frame, canvas.px(xy), (self.radius // 2 + 2, self.radius // 3 + 2), 0, 0,
                            360, (189, 103, 148), 2)
        placed = [axis for settled_s, axis in self.axes if settled_s <= t]
        if placed:
            (x, y), (w, h) = placed[-1], self.field_um
            cv2.rectangle(frame, canvas.px(np.array([x - w / 2, y + h / 2])),
                          canvas.px(np.array([x + w / 2, y - h / 2])), (90, 90, 90), 1)
        for oem, colour in zip(self.oems, self.colours):
            if oem in self.tracks:
                self._oem(frame, oem, colour, t)
        for failed_s, oem, cause in self.failures:
            if failed_s <= t and oem in self.tracks:
                where = canvas.px(self._position(oem, failed_s))
                cv2.drawMarker(frame, where, (40, 39, 214), cv2.MARKER_TILTED_CROSS, 18, 3)
                cv2.putText(frame, cause, (where[0] + 10, where[1] - 10), cv2.FONT_HERSHEY_SIMPLEX,
                            0.45, (40, 39, 214), 1, cv2.LINE_AA)
        cv2.rectangle(frame, (0, 0), (230, 34), (255, 255, 255), -1)
        cv2.putText(frame, f"t = {t:6.1f} s  ({self.speed:g}x)", (10, 24), cv2.FONT_HERSHEY_SIMPLEX,
                    0.6, (0, 0, 0), 1, cv2.LINE_AA)
        return frame


def write_video(record: RunRecord, out: Path, speed: float = 20.0, fps: int = 20,
                width_px: int = 960,
                camera: Callable[[np.ndarray], Iterator[np.ndarray]] | None = None) -> int:
    """Write ``out`` (MP4): ``speed`` simulated seconds per video second. ``camera(times_s)``:
    the camera's 8-bit frame at each time, shown beside the map. Written through a temporary
    file: a failure leaves no video. Returns the frame count."""
    import imageio.v2 as imageio

    scene = _Scene(record, width_px, speed)
    times = frame_times_s(record, speed, fps)
    cameras = camera(times) if camera is not None else None
    out.parent.mkdir(parents=True, exist_ok=True)
    partial = out.with_name(f".{out.stem}.partial.mp4")
    writer = imageio.get_writer(partial, fps=fps, codec="libx264", quality=7, pixelformat="yuv420p",
                                macro_block_size=_BLOCK, ffmpeg_log_level="error")
    try:
        for t in times:
            frame = scene.frame(float(t))
            if cameras is not None:
                frame = _beside(frame, next(cameras))
            writer.append_data(frame[:, :, ::-1])  # RGB
        if cameras is not None:
            for _ in cameras:  # lets the camera finish its own checks of the replay
                pass
    except BaseException:
        writer.close()
        partial.unlink(missing_ok=True)
        raise
    writer.close()
    os.replace(partial, out)
    return len(times)
