"""The rig's optics and stage errors as parameters: drawn for the simulated rig, assumed by an
uncalibrated loop.

``RigParameters.draw(scenario, seed)`` resolves every drawn field of the scenario
(a value, or a range drawn uniformly from the run's seed) into the true rig of
that run; ``RigParameters.central(scenario)`` takes the values, or the ranges'
centres, which is what a loop that has not calibrated assumes. Each field
draws from its own child of the seed, so giving one field a range leaves the
others' draws alone.

``ProjectorGeometry`` is the parametric DMD-to-camera model, shared by the
simulated projector (physics) and the nominal calibration (twin), as
``oem_geometry`` is shared by renderer and detector. Frames: DMD pixels (u, v)
from the first element's centre; the camera frame in um relative to the
optical axis, axes along the camera's pixel axes.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from numerics.compiled import cached_njit
from scenarios.schema import Drawn, Scenario, central

STREAM_RIG = 107  # SeedSequence spawn key of the rig's parameter draws (see hardware/simulated.py)


def _rotation(theta_rad: float) -> np.ndarray:
    c, s = np.cos(theta_rad), np.sin(theta_rad)
    return np.array([[c, -s], [s, c]])


@cached_njit(nogil=True, error_model="numpy")
def _undistort(undone: np.ndarray, half_x: float, half_y: float, k1: float, steps: int
               ) -> np.ndarray:
    """The fixed point rel = undone - (distort(rel) - rel), ``steps`` steps from undone (|k1|
    << 1: it contracts by about 3 k1 a step). Point by point, the operations of
    :meth:`ProjectorGeometry._distort` on whole arrays (the same bits), without a pass over
    memory per operation: a full camera grid is 4 million points. Each step runs over a block
    of points at once, so that the compiler keeps four in flight (error_model="numpy": IEEE
    division, as numpy's); a point that has reached its fixed point stays there (a step
    depends on the point alone), so all ``steps`` are the result of stopping there."""
    n = undone.shape[0]
    out = np.empty_like(undone)
    block = 1024
    rx, ry = np.empty(block), np.empty(block)
    for first in range(0, n, block):
        m = min(block, n - first)
        for i in range(m):
            rx[i], ry[i] = undone[first + i, 0], undone[first + i, 1]
        for _ in range(steps):
            for i in range(m):
                ux, uy = undone[first + i, 0], undone[first + i, 1]
                qx, qy = rx[i] / half_x, ry[i] / half_y
                factor = 1.0 + k1 * ((qx * qx + qy * qy) / 2.0)
                rx[i], ry[i] = ux - (rx[i] * factor - rx[i]), uy - (ry[i] * factor - ry[i])
        for i in range(m):
            out[first + i, 0], out[first + i, 1] = rx[i], ry[i]
    return out


def read_only(array: np.ndarray) -> np.ndarray:
    """``array``, made read-only (a derived constant kept by a frozen model)."""
    array.setflags(write=False)
    return array


@dataclass(frozen=True)
class ProjectorGeometry:
    """DMD pixels onto the camera frame: radial distortion ``k1`` (relative stretch at the field
    corner) of the nominal centred field, then ``scale`` along u and v and ``shear``, the
    rotation, and the offset (um)."""

    resolution_px: tuple[int, int]
    field_um: tuple[float, float]
    rotation_rad: float = 0.0
    offset_um: tuple[float, float] = (0.0, 0.0)
    scale: tuple[float, float] = (1.0, 1.0)
    shear: float = 0.0
    k1: float = 0.0

    # The derived constants below are computed once (the simulated projector reads them at
    # every pattern show, 500 times a simulated second); the arrays are read-only.
    @cached_property
    def um_per_px(self) -> np.ndarray:
        return read_only(np.array([self.field_um[0] / self.resolution_px[0],
                                    self.field_um[1] / self.resolution_px[1]]))

    @cached_property
    def centre_px(self) -> np.ndarray:
        return read_only((np.array(self.resolution_px, float) - 1.0) / 2.0)

    @cached_property
    def linear(self) -> np.ndarray:
        """The 2 x 2 map after the distortion: rotation @ (scale and shear)."""
        return read_only(_rotation(self.rotation_rad) @ np.array([[self.scale[0], self.shear],
                                                                   [0.0, self.scale[1]]]))

    @cached_property
    def um_per_px_mean(self) -> float:
        return float(self.um_per_px.mean())

    def _distort(self, rel_um: np.ndarray) -> np.ndarray:
        half = np.array(self.field_um) / 2.0
        rho2 = ((rel_um / half) ** 2).sum(axis=1) / 2.0  # 1 at the field corner
        return rel_um * (1.0 + self.k1 * rho2)[:, None]

    def dmd_to_camera_um(self, uv_px: np.ndarray) -> np.ndarray:
        """DMD pixels (n, 2) to camera-frame um (n, 2) relative to the optical axis."""
        rel = (np.asarray(uv_px, float).reshape(-1, 2) - self.centre_px) * self.um_per_px
        return self._distort(rel) @ self.linear.T + np.asarray(self.offset_um, float)

    def camera_um_to_dmd(self, rel_um: np.ndarray) -> np.ndarray:
        """The inverse of :meth:`dmd_to_camera_um` (fixed-point iteration on the distortion)."""
        undone = np.linalg.solve(self.linear, (np.asarray(rel_um, float).reshape(-1, 2)
                                               - np.asarray(self.offset_um, float)).T).T
        half = np.array(self.field_um) / 2.0
        rel = _undistort(np.ascontiguousarray(undone), float(half[0]), float(half[1]),
                         float(self.k1), 20)
        return rel / self.um_per_px + self.centre_px

    @cached_property
    def mean_scale(self) -> float:
        """Area scale of the linear part: um on the device per nominal um."""
        return float(np.sqrt(abs(np.linalg.det(self.linear))))


@dataclass(frozen=True)
class RigParameters:
    """One rig's true optics and stage: what calibration (III-C) measures."""

    pixel_size_um: float
    camera_rotation_rad: float  # camera axes relative to the device's
    distortion: tuple[float, float, float, float]  # k1, k2, p1, p2 (OpenCV)
    stage_scale: float  # device um per odometry um
    stage_rotation_rad: float  # stage axes relative to the device's
    projector: ProjectorGeometry

    @staticmethod
    def central(scenario: Scenario) -> RigParameters:
        return RigParameters._resolve(scenario, lambda _key, value: central(value))

    @staticmethod
    def draw(scenario: Scenario, seed: int) -> RigParameters:
        def pick(key: int, value: Drawn) -> float:
            if isinstance(value, (int, float)):
                return float(value)
            rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(STREAM_RIG, key)))
            return float(rng.uniform(value[0], value[1]))

        return RigParameters._resolve(scenario, pick)

    @staticmethod
    def _resolve(scenario: Scenario, pick: Callable[[int, Drawn], float]) -> RigParameters:
        o, st = scenario.optics, scenario.stage
        projector = ProjectorGeometry(
            (o.dmd_width_px, o.dmd_height_px), (o.projector_field_width_um, o.projector_field_height_um),
            rotation_rad=pick(9, o.projector_rotation_rad),
            offset_um=(pick(10, o.projector_offset_um[0]), pick(11, o.projector_offset_um[1])),
            scale=(pick(12, o.projector_scale[0]), pick(13, o.projector_scale[1])),
            shear=pick(14, o.projector_shear), k1=pick(15, o.projector_k1))
        return RigParameters(
            pixel_size_um=pick(1, o.pixel_size_um), camera_rotation_rad=pick(2, o.camera_rotation_rad),
            distortion=(pick(3, o.distortion_k1), pick(4, o.distortion_k2), pick(5, o.distortion_p1),
                        pick(6, o.distortion_p2)),
            stage_scale=pick(7, st.odometry_scale), stage_rotation_rad=pick(8, st.odometry_rotation_rad),
            projector=projector)

    @property
    def stage_to_camera(self) -> tuple[float, float]:
        """(s, theta) of III-C2: image translation (camera frame) = s R(theta) stage translation."""
        return self.stage_scale, self.stage_rotation_rad - self.camera_rotation_rad


_SCALAR_OPTICS = ("pixel_size_um", "camera_rotation_rad", "distortion_k1", "distortion_k2",
                  "distortion_p1", "distortion_p2", "projector_rotation_rad", "projector_shear",
                  "projector_k1")
_PAIR_OPTICS = ("projector_offset_um", "projector_scale")  # one drawn value per axis
_SCALAR_STAGE = ("odometry_scale", "odometry_rotation_rad")


def has_ranges(scenario: Scenario) -> bool:
    """Whether any true rig parameter of the scenario is drawn from a range (so each seed's rig
    differs, and a calibration holds for one seed's rig only)."""
    values = [getattr(scenario.optics, n) for n in _SCALAR_OPTICS]
    values += [v for n in _PAIR_OPTICS for v in getattr(scenario.optics, n)]
    values += [getattr(scenario.stage, n) for n in _SCALAR_STAGE]
    return any(isinstance(v, tuple) for v in values)
