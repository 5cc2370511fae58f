"""The cogwheel OEM's outline (Fig. 1c, 2a): shared by the renderer and the detector's template.

Units: um, around the OEM's centre, the aperture along +x (theta = 0).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from scenarios.schema import OemConfig


@dataclass(frozen=True)
class CogwheelGeometry:
    """An OEM's outline (um): teeth on the outer rim, a circular chamber and an aperture slot."""

    outer_diameter_um: float
    teeth: int
    tooth_depth_um: float
    chamber_diameter_um: float
    aperture_width_um: float

    @staticmethod
    def from_config(oems: OemConfig) -> CogwheelGeometry:
        return CogwheelGeometry(oems.outer_diameter_um, oems.teeth, oems.tooth_depth_um,
                                oems.chamber_diameter_um, oems.aperture_width_um)

    def outer_outline_um(self, samples_per_tooth: int = 8) -> np.ndarray:
        """Outer rim (k, 2) around (0, 0), teeth as a square wave of half duty."""
        r_out = self.outer_diameter_um / 2
        if self.teeth == 0 or self.tooth_depth_um == 0:
            angle = np.linspace(0, 2 * np.pi, 96, endpoint=False)
            return np.stack([np.cos(angle), np.sin(angle)], axis=1) * r_out
        n = self.teeth * samples_per_tooth
        angle = np.linspace(0, 2 * np.pi, n, endpoint=False) + np.pi / (2 * self.teeth)
        phase = (angle * self.teeth / (2 * np.pi)) % 1.0
        radius = np.where(phase < 0.5, r_out, r_out - self.tooth_depth_um)
        return np.stack([np.cos(angle) * radius, np.sin(angle) * radius], axis=1)

    def chamber_outline_um(self) -> np.ndarray:
        angle = np.linspace(0, 2 * np.pi, 64, endpoint=False)
        return np.stack([np.cos(angle), np.sin(angle)], axis=1) * self.chamber_diameter_um / 2

    def aperture_outline_um(self) -> np.ndarray:
        """The slot from the chamber's centre out through the rim along +x."""
        half = self.aperture_width_um / 2
        reach = self.outer_diameter_um / 2 + 2.0
        return np.array([[0.0, -half], [reach, -half], [reach, half], [0.0, half]])

    def body_mask(self, px_per_um: float, theta_rad: float = 0.0, margin_px: int = 2) -> np.ndarray:
        """The OEM's body (SU-8, without chamber and aperture) as a square uint8 0/1 mask.

        The OEM's centre is the centre of the mask, which is odd-sized.
        """
        import cv2  # local: the scenario package needs OpenCV only for this raster

        half = int(np.ceil(self.outer_diameter_um / 2 * px_per_um)) + margin_px
        size = 2 * half + 1
        mask = np.zeros((size, size), np.uint8)
        c, s = np.cos(theta_rad), np.sin(theta_rad)
        turn = np.array([[c, s], [-s, c]])
        shift = 16  # sub-pixel vertices

        def fill(outline_um: np.ndarray, value: int) -> None:
            points = (outline_um @ turn) * px_per_um + half
            cv2.fillPoly(mask, [np.round(points * shift).astype(np.int32)], value, cv2.LINE_8, 4)

        fill(self.outer_outline_um(), 1)
        fill(self.chamber_outline_um(), 0)
        fill(self.aperture_outline_um(), 0)
        return mask
