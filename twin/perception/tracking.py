"""OEM tracking (III-E3): each detection updates the nearest known OEM, else one that looks alike.

A detection within ``match_radius_um`` (m_s / 2) of a known OEM's last pose
updates the nearest such OEM (pairs taken in increasing distance, one to one).
A detection left over is compared, in increasing distance up to
``reid_radius_um``, with the OEMs left over by the MSE of their APT vectors;
the first below ``t_apt_r`` is updated. Any detection still left over is a new
OEM (returned, so that the caller decides what to do with it).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Track:
    xy_um: np.ndarray
    theta_rad: float
    apt: np.ndarray
    last_seen_s: float


class Tracker:
    def __init__(self, match_radius_um: float, reid_radius_um: float, t_apt_r: float) -> None:
        self.match_radius_um = match_radius_um
        self.reid_radius_um = reid_radius_um
        self.t_apt_r = t_apt_r
        self.tracks: list[Track] = []

    def add(self, xy_um: np.ndarray, theta_rad: float, apt: np.ndarray, now_s: float) -> int:
        self.tracks.append(Track(np.asarray(xy_um, float).copy(), float(theta_rad),
                                 np.asarray(apt, float).copy(), now_s))
        return len(self.tracks) - 1

    def update(self, xy_um: np.ndarray, theta_rad: np.ndarray, apt: np.ndarray, now_s: float
               ) -> tuple[dict[int, int], list[int]]:
        """Match detections to tracks; returns ({track: detection}, unmatched detections)."""
        xy_um = np.asarray(xy_um, float).reshape(-1, 2)
        matched: dict[int, int] = {}
        if len(xy_um) == 0 or not self.tracks:
            return matched, list(range(len(xy_um)))
        known = np.array([t.xy_um for t in self.tracks])
        distance = np.linalg.norm(known[:, None, :] - xy_um[None, :, :], axis=2)
        used_detections: set[int] = set()
        order = np.argsort(distance, axis=None, kind="stable")
        for flat in order:
            track, detection = (int(v) for v in np.unravel_index(int(flat), distance.shape))
            if distance[track, detection] > self.match_radius_um:
                break
            if track in matched or detection in used_detections:
                continue
            matched[track] = detection
            used_detections.add(detection)
        for detection in range(len(xy_um)):
            if detection in used_detections:
                continue
            for nearest in np.argsort(distance[:, detection], kind="stable"):
                track = int(nearest)
                if distance[track, detection] > self.reid_radius_um:
                    break
                if track in matched:
                    continue
                if float(np.mean((self.tracks[track].apt - apt[detection]) ** 2)) <= self.t_apt_r:
                    matched[track] = detection
                    used_detections.add(detection)
                    break
        for track, detection in matched.items():
            t = self.tracks[track]
            t.xy_um = xy_um[detection].copy()
            t.theta_rad = float(theta_rad[detection])
            t.apt = np.asarray(apt[detection], float).copy()
            t.last_seen_s = now_s
        return matched, [d for d in range(len(xy_um)) if d not in used_detections]
