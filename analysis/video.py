"""A run replayed from its record as an MP4 (imageio-ffmpeg, H.264): the map M with its areas
and targets, each OEM with its light pattern, heading and trail, the camera's field of view,
failures where they happened; sped up. Drawn with OpenCV, one frame at a time."""

from __future__ import annotations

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


def write_video(record: RunRecord, out: Path, speed: float = 20.0, fps: int = 20,
                width_px: int = 960) -> int:
    """Write ``out`` (MP4): ``speed`` simulated seconds per video second. Returns the frame count."""
    import imageio.v2 as imageio

    canvas = _Canvas(tuple(record.map["size_um"]), width_px)
    background = _background(record, canvas)
    rows = record.trajectories
    oems = [o["id"] for o in record.result["oems"]]
    colours = [_bgr(c) for c in oem_colours(len(oems))]
    end_s = float(rows[:, 0].max()) if len(rows) else 0.0
    times = np.arange(0.0, end_s + 1e-9, speed / fps)
    tracks = {}
    for oem in oems:
        mine = rows[rows[:, 1] == oem]
        if len(mine):
            tracks[oem] = mine
    targets = np.asarray(record.map["targets_um"]).reshape(-1, 2)
    taken = _target_taken_s(record)
    carried = _carried(record)
    axes = _stage_axis(record)
    field_w, field_h = record.map["camera_field_um"]
    failures = [(row["t_s"], row["oem"], row["cause"]) for row in record.events
                if row["event"] == "failure"]
    radius = canvas.length(record.map["oem_radius_um"])
    pattern = canvas.length(record.map.get("pattern_radius_um", record.map["oem_radius_um"]))
    out.parent.mkdir(parents=True, exist_ok=True)
    writer = imageio.get_writer(out, fps=fps, codec="libx264", quality=7, pixelformat="yuv420p",
                                macro_block_size=_BLOCK, ffmpeg_log_level="error")
    try:
        for t in times:
            frame = background.copy()
            for k, xy in enumerate(targets):
                if taken.get(k, np.inf) > t:
                    cv2.ellipse(frame, canvas.px(xy), (radius // 2 + 2, radius // 3 + 2), 0, 0, 360,
                                (189, 103, 148), 2)
            placed = [axis for settled_s, axis in axes if settled_s <= t]
            if placed:
                x, y = placed[-1]
                cv2.rectangle(frame, canvas.px(np.array([x - field_w / 2, y + field_h / 2])),
                              canvas.px(np.array([x + field_w / 2, y - field_h / 2])), (90, 90, 90), 1)
            for oem, colour in zip(oems, colours):
                track = tracks.get(oem)
                if track is None:
                    continue
                x = np.interp(t, track[:, 0], track[:, 2])
                y = np.interp(t, track[:, 0], track[:, 3])
                theta = float(track[np.searchsorted(track[:, 0], t, side="right") - 1, 4]) \
                    if t >= track[0, 0] else float(track[0, 4])
                past = track[(track[:, 0] <= t) & (track[:, 0] >= t - _TRAIL_S)]
                if len(past) > 1:
                    points = np.array([canvas.px(p) for p in past[:, 2:4]], np.int32)
                    cv2.polylines(frame, [points], False, colour, 1, cv2.LINE_AA)
                centre = canvas.px(np.array([x, y]))
                cv2.circle(frame, centre, pattern, (0, 200, 255), 1, cv2.LINE_AA)  # the light pattern
                cv2.circle(frame, centre, radius, colour, -1, cv2.LINE_AA)
                tip = canvas.px(np.array([x + 1.6 * record.map["oem_radius_um"] * np.cos(theta),
                                          y + 1.6 * record.map["oem_radius_um"] * np.sin(theta)]))
                cv2.line(frame, centre, tip, (20, 20, 20), 1, cv2.LINE_AA)
                if any(o == oem and start <= t < stop for o, start, stop in carried):
                    cv2.circle(frame, centre, max(2, radius // 3), (189, 103, 148), -1, cv2.LINE_AA)
            for failed_s, oem, cause in failures:
                if failed_s <= t and oem in tracks:
                    track = tracks[oem]
                    where = canvas.px(np.array([np.interp(failed_s, track[:, 0], track[:, 2]),
                                                np.interp(failed_s, track[:, 0], track[:, 3])]))
                    cv2.drawMarker(frame, where, (40, 39, 214), cv2.MARKER_TILTED_CROSS, 18, 3)
                    cv2.putText(frame, cause, (where[0] + 10, where[1] - 10),
                                cv2.FONT_HERSHEY_SIMPLEX, 0.45, (40, 39, 214), 1, cv2.LINE_AA)
            cv2.rectangle(frame, (0, 0), (230, 34), (255, 255, 255), -1)
            cv2.putText(frame, f"t = {t:6.1f} s  ({speed:g}x)", (10, 24), cv2.FONT_HERSHEY_SIMPLEX,
                        0.6, (0, 0, 0), 1, cv2.LINE_AA)
            writer.append_data(frame[:, :, ::-1])  # RGB
    finally:
        writer.close()
    return len(times)
