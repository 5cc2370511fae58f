"""Synthetic brightfield frames of the device, as an sCMOS camera behind the rig's optics sees it.

Brightness works on an 8-bit radiance scale where 255 saturates the sensor:
the background sits at ``background_level`` of full scale, etched structures
and debris absorb, OEMs are SU-8 cogwheels (a translucent body with dark rims
around the teeth, the circular chamber and the aperture, Fig. 2a), cells are
dark rings with a bright centre, and substrate scratches scatter light that
overexposes nearby pixels. Virtual objects (targets, virtual obstacles) are
not drawn.

Speed: the device background at a stage position (texture sampled through
the undistortion grid, PSF blur, vignetting) is cached until the stage moves,
and so is its exposure with each frame of a pre-generated bank of
shot-plus-read noise; a frame restores the background where the last frame's
bodies were, draws the moving bodies directly in distorted pixel coordinates,
blurs only their neighbourhoods, and exposes only the boxes that they changed,
in one compiled pass with OpenCV's own products.
"""

from __future__ import annotations

import threading
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from numerics.compiled import cached_njit
from physics.device_map import DeviceMap
from physics.optics import CameraModel
from scenarios.oem_geometry import CogwheelGeometry

_SUBPIXEL_BITS = 4
_SUBPIXEL = 1 << _SUBPIXEL_BITS
_GLARE_LEVEL = 250  # radiance levels at or above this are scattered glare


@dataclass(frozen=True)
class Brightness:
    """Radiance levels on the 8-bit scale (255 saturates)."""

    background: int = 140
    structure: int = 95
    structure_edge: int = 45
    outside_device: int = 35
    oem_body: int = 112
    oem_rim: int = 40
    debris: int = 55
    cell_ring: int = 70
    cell_centre: int = 175
    scratch: int = 255


@dataclass
class Scene:
    """What moves in a frame (device frame)."""

    oem_xy_um: np.ndarray
    oem_theta_rad: np.ndarray
    free_xy_um: np.ndarray
    free_theta_rad: np.ndarray
    free_radius_um: np.ndarray
    free_is_cell: np.ndarray
    oem_damage: np.ndarray | None = None  # (n, 2): bite angle (rad, OEM frame), bite radius (um)


def _device_texture(device: DeviceMap, scratches: int, rng: np.random.Generator,
                    levels: Brightness) -> np.ndarray:
    """The device at map resolution: structures with dark edges, bright scratches."""
    obstacles = device.obstacles.astype(np.uint8)
    texture = np.where(obstacles > 0, levels.structure, levels.background).astype(np.uint8)
    edge = cv2.morphologyEx(obstacles, cv2.MORPH_GRADIENT, np.ones((3, 3), np.uint8)) > 0
    texture[edge] = levels.structure_edge
    rows, cols = obstacles.shape
    glare = np.zeros_like(texture)
    for _ in range(scratches):
        x0, y0 = rng.uniform(0, cols), rng.uniform(0, rows)
        angle = rng.uniform(0, np.pi)
        length = rng.uniform(0.05, 0.2) * max(rows, cols)
        x1, y1 = x0 + np.cos(angle) * length, y0 + np.sin(angle) * length
        cv2.line(glare, (int(x0), int(y0)), (int(x1), int(y1)), levels.scratch, 2, cv2.LINE_AA)
    if scratches:
        # Scattered light spreads a few map pixels around the scratch and saturates there.
        halo = cv2.GaussianBlur(glare, (0, 0), 2.0)
        glare = np.maximum(glare, np.clip(halo.astype(np.int16) * 6, 0, 255).astype(np.uint8))
        texture = np.maximum(texture, glare)
    return texture


def _level_products(exposure_gain: float) -> np.ndarray:
    """(256, 256) uint8: ``cv2.multiply(level, gain, scale=exposure_gain / 255)`` for every
    level and vignetting gain, by OpenCV itself (its result per pixel does not depend on where
    the pixel lies in an array: checked over row widths 1-69 and single pixels)."""
    level, gain = np.meshgrid(np.arange(256, dtype=np.uint8), np.arange(256, dtype=np.uint8),
                              indexing="ij")
    return cv2.multiply(level.reshape(1, -1), gain.reshape(1, -1),
                        scale=exposure_gain / 255.0).reshape(256, 256)


@cached_njit()
def _expose_boxes(levels: np.ndarray, gain: np.ndarray, noise_adu: np.ndarray, boxes: np.ndarray,
                  products: np.ndarray, adu_lut: np.ndarray, full_scale: int,
                  saturate_past_full: bool, out: np.ndarray) -> None:
    """``out`` in each box (x0, y0, x1, y1) := the exposure of ``levels`` there, pixel by pixel
    the integer steps of ``BrightfieldRenderer._expose_with`` (boxes may overlap)."""
    full = np.int64(full_scale)
    for b in range(boxes.shape[0]):
        for y in range(boxes[b, 1], boxes[b, 3]):
            for x in range(boxes[b, 0], boxes[b, 2]):
                level = levels[y, x]
                product = products[level, gain[y, x]]
                adu = np.int64(adu_lut[product]) + np.int64(noise_adu[y, x])
                adu = min(adu, full)  # cv2.add saturates at 65535, cv2.min at full scale below
                if level >= _GLARE_LEVEL or (saturate_past_full and product >= 255):
                    adu |= full
                out[y, x] = adu


class BrightfieldRenderer:
    """Renders uint16 frames of ``camera.width_px`` x ``camera.height_px``.

    One frame at a time: the levels buffer, the caches and the noise sequence are shared,
    so the rendering methods hold the renderer's lock (a wall-clock run may grab frames on
    a worker thread while another thread takes one)."""

    def __init__(self, device: DeviceMap, camera: CameraModel, oem: CogwheelGeometry,
                 rng: np.random.Generator, *, vignetting: float, psf_sigma_px: float,
                 bit_depth: int, full_well_e: float, read_noise_e: float,
                 background_level: float, scratches: int, noise_frames: int = 4) -> None:
        self.device = device
        self.camera = camera
        self.oem = oem
        self.psf_sigma_px = psf_sigma_px
        self.bit_depth = bit_depth
        self.levels = Brightness(background=int(round(255 * background_level)))
        self._rng = rng
        self._texture = _device_texture(device, scratches, rng, self.levels)
        self._grid = camera.undistortion_grid_px()
        h, w = camera.height_px, camera.width_px
        cx, cy = camera.principal_px
        # a column and a row, broadcast: the same float32 values as full coordinate grids
        yy = np.arange(h, dtype=np.float32)[:, None]
        xx = np.arange(w, dtype=np.float32)[None, :]
        r2 = ((xx - cx) ** 2 + (yy - cy) ** 2) / (cx**2 + cy**2)
        self._gain = np.clip(255.0 * (1.0 - vignetting * r2), 0, 255).astype(np.uint8)
        full_scale = 2**bit_depth - 1
        # Shot noise at the background level plus read noise, in ADU, one bank for the run,
        # stored with a pedestal so that adding it is one saturating uint16 addition.
        electrons = background_level * full_well_e
        sigma_adu = np.sqrt(electrons + read_noise_e**2) * full_scale / full_well_e
        self._pedestal_adu = int(np.ceil(5 * sigma_adu))
        self._noise = [np.clip(rng.normal(self._pedestal_adu, sigma_adu, (h, w)), 0, 65535
                               ).round().astype(np.uint16) for _ in range(noise_frames)]
        levels = np.arange(256, dtype=np.float64)
        self._adu_lut = np.clip(levels * full_scale / 255.0 - self._pedestal_adu, 0, 65535
                                ).round().astype(np.uint16)
        self._full_scale = full_scale
        self._cached_axis: tuple[float, float] | None = None
        self._linear_grid: np.ndarray | None = None
        self._background: np.ndarray | None = None
        # the background exposed, by (stage position, exposure, noise frame); one position
        self._exposed: dict[tuple[Any, float, int], np.ndarray] = {}
        self._products: dict[float, np.ndarray] = {}  # by exposure gain: _level_products
        # the levels of the last frame, of background _levels_of, which _levels_changed cover
        self._levels: np.ndarray | None = None
        self._levels_of: np.ndarray | None = None
        self._levels_changed: list[tuple[int, int, int, int]] = []
        self._lock = threading.RLock()
        self._body_um = oem.outer_outline_um()
        self._chamber_um = oem.chamber_outline_um()
        self._aperture_um = oem.aperture_outline_um()

    # ---------------------------------------------------------------- background
    def _texture_linear(self) -> np.ndarray:
        """The linear part of undistorted pixels -> texture pixels (the stage adds an offset)."""
        c = self.camera
        cos, sin = np.cos(c.rotation_rad), np.sin(c.rotation_rad)
        return np.array([[cos, -sin], [sin, cos]]) * c.pixel_size_um / self.device.resolution_um

    def background(self, axis_um: np.ndarray) -> np.ndarray:
        """The static device as seen with the optical axis at ``axis_um`` (uint8, before noise)."""
        key = (float(axis_um[0]), float(axis_um[1]))
        if self._cached_axis != key or self._background is None:
            linear = self._texture_linear()
            if self._linear_grid is None:  # once: the grid through the fixed linear part
                self._linear_grid = cv2.transform(self._grid, np.hstack([linear, np.zeros((2, 1))]))
            offset = (np.asarray(axis_um, float) / self.device.resolution_um - 0.5
                      - linear @ np.asarray(self.camera.principal_px))
            where = cv2.add(self._linear_grid, (float(offset[0]), float(offset[1]), 0.0, 0.0))
            frame = cv2.remap(self._texture, where, None, cv2.INTER_LINEAR,
                              borderMode=cv2.BORDER_CONSTANT, borderValue=self.levels.outside_device)
            if self.psf_sigma_px > 0:
                frame = cv2.GaussianBlur(frame, (0, 0), self.psf_sigma_px)
            self._background = frame
            self._cached_axis = key
        return self._background

    # ---------------------------------------------------------------- bodies
    def _to_pixels(self, outline_um: np.ndarray, xy_um: np.ndarray, theta_rad: float,
                   axis_um: np.ndarray) -> np.ndarray:
        c, s = np.cos(theta_rad), np.sin(theta_rad)
        device = outline_um @ np.array([[c, s], [-s, c]]) + xy_um
        return self.camera.device_to_pixel(device, axis_um)

    def _draw_oem(self, frame: np.ndarray, xy_um: np.ndarray, theta_rad: float,
                  axis_um: np.ndarray, dirty: list[tuple[int, int, int, int]],
                  bite: np.ndarray) -> None:
        if not self.camera.near_sensor(xy_um[None, :], axis_um)[0]:
            return  # far outside: the distortion model would fold it into the frame
        outlines = [self._body_um, self._chamber_um, self._aperture_um]
        if bite[1] > 0:  # a damaged OEM: a piece of its rim broken off
            angle = np.linspace(0, 2 * np.pi, 24, endpoint=False)
            centre = self.oem.outer_diameter_um / 2 * np.array([np.cos(bite[0]), np.sin(bite[0])])
            outlines.append(centre + bite[1] * np.stack([np.cos(angle), np.sin(angle)], axis=1))
        # every outline through the optics at once (row by row the same arithmetic)
        ends = np.cumsum([len(o) for o in outlines])[:-1]
        outer, *holes = np.split(self._to_pixels(np.vstack(outlines), xy_um, theta_rad, axis_um), ends)
        x0, y0 = np.floor(outer.min(axis=0)).astype(int) - 4
        x1, y1 = np.ceil(outer.max(axis=0)).astype(int) + 5
        h, w = frame.shape
        if x1 <= 0 or y1 <= 0 or x0 >= w or y0 >= h:
            return
        origin = np.array([x0, y0], float)
        mask = np.zeros((y1 - y0, x1 - x0), np.uint8)

        def poly(points: np.ndarray, value: int) -> None:
            fixed = np.round((points - origin) * _SUBPIXEL).astype(np.int32)
            cv2.fillPoly(mask, [fixed], value, cv2.LINE_8, _SUBPIXEL_BITS)

        poly(outer, 255)
        for hole in holes:  # the chamber, the aperture, a broken-off piece
            poly(hole, 0)
        rim = mask - cv2.erode(mask, np.ones((3, 3), np.uint8), iterations=2)
        bx0, by0, bx1, by1 = max(x0, 0), max(y0, 0), min(x1, w), min(y1, h)
        view = frame[by0:by1, bx0:bx1]
        m = mask[by0 - y0:by1 - y0, bx0 - x0:bx1 - x0] > 0
        r = rim[by0 - y0:by1 - y0, bx0 - x0:bx1 - x0] > 0
        np.putmask(view, m, self.levels.oem_body)
        np.putmask(view, r, self.levels.oem_rim)
        dirty.append((bx0, by0, bx1, by1))

    def _draw_free(self, frame: np.ndarray, centre: np.ndarray, fixed: tuple[int, int],
                   theta_rad: float, radius_um: float, is_cell: bool,
                   dirty: list[tuple[int, int, int, int]]) -> tuple[int, int, int, int] | None:
        """A cell or a piece of debris centred at ``centre`` (distorted pixels; ``fixed``: it
        rounded to OpenCV's fixed point); returns the box that the drawing may have changed
        (None: outside the frame)."""
        radius_px = radius_um / self.camera.pixel_size_um
        h, w = frame.shape
        if not (-radius_px <= centre[0] <= w + radius_px and -radius_px <= centre[1] <= h + radius_px):
            return None
        if is_cell:
            cv2.circle(frame, fixed, int(radius_px * _SUBPIXEL), self.levels.cell_centre, -1, cv2.LINE_AA,
                       _SUBPIXEL_BITS)
            cv2.circle(frame, fixed, int(radius_px * _SUBPIXEL), self.levels.cell_ring,
                       max(1, int(radius_px / 4)), cv2.LINE_AA, _SUBPIXEL_BITS)
        else:
            axes = (int(radius_px * _SUBPIXEL), int(radius_px * 0.65 * _SUBPIXEL))
            cv2.ellipse(frame, fixed, axes, float(np.degrees(theta_rad - self.camera.rotation_rad)), 0, 360,
                        self.levels.debris, -1, cv2.LINE_AA, _SUBPIXEL_BITS)
        pad = int(radius_px) + 4
        x, y = int(centre[0]), int(centre[1])
        dirty.append((max(x - pad, 0), max(y - pad, 0), min(x + pad + 1, w), min(y + pad + 1, h)))
        # what the drawing reached (a thick ring may reach past the blurred box)
        reach = int(radius_px + max(1, radius_px / 4)) + 3
        return max(x - reach, 0), max(y - reach, 0), min(x + reach + 1, w), min(y + reach + 1, h)

    # ---------------------------------------------------------------- frames
    def render_levels(self, axis_um: np.ndarray, scene: Scene) -> np.ndarray:
        """The noiseless uint8 frame before vignetting (radiance levels, 255 saturates)."""
        with self._lock:
            return self._render_levels(axis_um, scene)[0].copy()

    def _render_levels(self, axis_um: np.ndarray, scene: Scene
                       ) -> tuple[np.ndarray, list[tuple[int, int, int, int]]]:
        """:meth:`render_levels` in the renderer's own buffer (valid until the next call), and
        the boxes (x0, y0, x1, y1) outside which every pixel is the background's."""
        background = self.background(axis_um)
        frame = self._levels
        if frame is None or self._levels_of is not background:
            frame = self._levels = background.copy()
            self._levels_of = background
        else:  # the background again where the last frame's bodies were: a copy of a few boxes
            for x0, y0, x1, y1 in self._levels_changed:
                frame[y0:y1, x0:x1] = background[y0:y1, x0:x1]
        self._levels = None  # until the bodies are drawn: a failure leaves no stale pixels behind
        frame, changed = self._draw_bodies(frame, axis_um, scene)
        self._levels, self._levels_changed = frame, changed
        return frame, changed

    def _draw_bodies(self, frame: np.ndarray, axis_um: np.ndarray, scene: Scene
                     ) -> tuple[np.ndarray, list[tuple[int, int, int, int]]]:
        """Draw and blur the scene's bodies into ``frame`` (the background); the boxes changed."""
        dirty: list[tuple[int, int, int, int]] = []
        damage = scene.oem_damage if scene.oem_damage is not None else np.zeros((len(scene.oem_xy_um), 2))
        for xy, theta, bite in zip(scene.oem_xy_um, scene.oem_theta_rad, damage):
            self._draw_oem(frame, xy, float(theta), axis_um, dirty, bite)
        free_xy = np.asarray(scene.free_xy_um, float).reshape(-1, 2)
        # far outside the field the distortion model would fold an object into the frame
        near = self.camera.near_sensor(free_xy, axis_um)
        centres = self.camera.device_to_pixel(free_xy[near], axis_um)
        fixed = np.round(centres * _SUBPIXEL).astype(np.int64).tolist()
        drawn = []
        for centre, at, theta, radius, cell in zip(centres, fixed, scene.free_theta_rad[near],
                                                   scene.free_radius_um[near], scene.free_is_cell[near]):
            box = self._draw_free(frame, centre, tuple(at), float(theta), float(radius), bool(cell),
                                  dirty)
            if box is not None:
                drawn.append(box)
        if self.psf_sigma_px <= 0:
            return frame, dirty + drawn
        pad = int(np.ceil(3 * self.psf_sigma_px))
        h, w = frame.shape
        blurred = []
        for x0, y0, x1, y1 in dirty:
            x0, y0, x1, y1 = max(x0 - pad, 0), max(y0 - pad, 0), min(x1 + pad, w), min(y1 + pad, h)
            if x1 > x0 and y1 > y0:
                frame[y0:y1, x0:x1] = cv2.GaussianBlur(frame[y0:y1, x0:x1], (0, 0),
                                                       self.psf_sigma_px)
                blurred.append((x0, y0, x1, y1))
        return frame, blurred + drawn

    def render_exposed(self, axis_um: np.ndarray, scene: Scene, exposure_gain: float = 1.0
                       ) -> np.ndarray:
        """:meth:`expose` of :meth:`render_levels`, bit for bit, exposing only the pixels that
        the scene's bodies changed: the background's exposure with each noise frame is kept
        until the stage moves (exposure is a function of each pixel's level, gain and noise),
        and the changed boxes are exposed by :func:`_expose_boxes` with OpenCV's products."""
        with self._lock:
            return self._render_exposed(axis_um, scene, exposure_gain)

    def _render_exposed(self, axis_um: np.ndarray, scene: Scene, exposure_gain: float
                        ) -> np.ndarray:
        levels, changed = self._render_levels(axis_um, scene)
        noise = int(self._rng.integers(len(self._noise)))
        key = (self._cached_axis, exposure_gain, noise)
        base = self._exposed.get(key)
        if base is None:
            if any(k[:2] != key[:2] for k in self._exposed):
                self._exposed.clear()  # another stage position or exposure
            base = self._exposed[key] = self._expose_with(self.background(axis_um), exposure_gain,
                                                          noise)
        out = base.copy()
        products = self._products.get(exposure_gain)
        if products is None:
            if len(self._products) >= 8:
                self._products.clear()
            products = self._products[exposure_gain] = _level_products(exposure_gain)
        boxes = np.array(changed, np.int64).reshape(-1, 4)
        _expose_boxes(levels, self._gain, self._noise[noise], boxes, products, self._adu_lut,
                      self._full_scale, exposure_gain > 1.0, out)
        return out

    def render(self, axis_um: np.ndarray, scene: Scene, exposure_gain: float = 1.0,
               light: np.ndarray | None = None) -> np.ndarray:
        """A uint16 frame: exposure, vignetting, noise, bit depth and saturation applied.

        ``light`` (uint8 levels, optional) is projected light that reaches the camera
        (the calibration filter in); it adds to the scene's radiance.
        """
        with self._lock:
            if light is None:
                return self._render_exposed(axis_um, scene, exposure_gain)
            return self.expose(cv2.add(self._render_levels(axis_um, scene)[0], light),
                               exposure_gain)

    @property
    def noise_state(self) -> Mapping[str, Any]:
        """Where the sensor's noise sequence stands; assigning it back rewinds the sequence."""
        return self._rng.bit_generator.state

    @noise_state.setter
    def noise_state(self, state: Mapping[str, Any]) -> None:
        self._rng.bit_generator.state = state

    def expose(self, levels: np.ndarray, exposure_gain: float = 1.0) -> np.ndarray:
        """Radiance levels (uint8, 255 saturates) to a uint16 frame of the sensor."""
        with self._lock:
            return self._expose_with(levels, exposure_gain, int(self._rng.integers(len(self._noise))))

    def _expose_with(self, levels: np.ndarray, exposure_gain: float, noise: int) -> np.ndarray:
        """:meth:`expose` of a whole frame's ``levels`` with noise frame ``noise``."""
        gain, noise_adu = self._gain, self._noise[noise]
        frame = cv2.multiply(levels, gain, scale=exposure_gain / 255.0)
        adu = cv2.LUT(frame, self._adu_lut)  # level -> ADU, less the noise pedestal
        out = cv2.add(adu, noise_adu)
        # Glare is far brighter than the illumination: it saturates wherever the lens puts it,
        # and so does anything that the exposure pushes past full scale.
        saturated = cv2.compare(levels, _GLARE_LEVEL, cv2.CMP_GE)
        if exposure_gain > 1.0:
            saturated = cv2.bitwise_or(saturated, cv2.compare(frame, 255, cv2.CMP_GE))
        if self._full_scale < 65535:
            out = cv2.min(out, self._full_scale)
        # all ones below full scale OR full scale = full scale
        cv2.bitwise_or(out, self._full_scale, dst=out, mask=saturated)
        return out

    @property
    def undistortion_grid_px(self) -> np.ndarray:
        return self._grid
