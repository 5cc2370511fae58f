"""Ring light patterns as DMD images, and back.

    image = rasterise_rings((height, width), uv_px, theta_rad, radius_px)
    uv_px, theta_rad = find_rings(image, radius_px)

A pattern is a lit ring of radius ``radius_px`` (its outer edge) and a lit spoke from
the ring toward the centre that points along ``theta_rad`` (u toward v, as the DMD's
axes run): the ring holds the OEM, the spoke its orientation. ``rasterise_rings`` is
what a DMD backend sends; ``find_rings`` is how the twin, served as a Micro-Manager
SLM, learns from the image alone which traps the light makes. Rings may overlap (the
paper's patterns do, by design); a ring cut by the DMD's edge is not found.
"""

from __future__ import annotations

import cv2
import numpy as np

LIT = 255
_SHIFT = 4  # cv2's fractional bits: centres to 1/16 px
_RING_WIDTH = 0.12  # of the radius
_SPOKE = (0.3, 0.88)  # the spoke runs over these shares of the radius
_MIN_MATCH = 0.9  # share of a ring's pixels lit
_NEW_LIGHT = 0.25  # share of a ring's pixels that no ring found before explains
_MAX_RINGS_A_BLOB = 64  # matches tried in one blob of overlapping rings


def _ring_width_px(radius_px: float) -> int:
    return max(2, int(round(_RING_WIDTH * radius_px)))


def rasterise_rings(shape_px: tuple[int, int], uv_px: np.ndarray, theta_rad: np.ndarray,
                    radius_px: float, out: np.ndarray | None = None) -> np.ndarray:
    """A uint8 (height, width) image, LIT on the patterns, 0 elsewhere (``out`` is reused)."""
    image = np.zeros(shape_px, np.uint8) if out is None else out
    image.fill(0)
    width = _ring_width_px(radius_px)
    scale = 1 << _SHIFT
    mid_radius = radius_px - width / 2
    for (u, v), theta in zip(np.asarray(uv_px, float), np.asarray(theta_rad, float)):
        centre = (int(round(u * scale)), int(round(v * scale)))
        cv2.circle(image, centre, int(round(mid_radius * scale)), LIT, width, cv2.LINE_8, _SHIFT)
        direction = np.array([np.cos(theta), np.sin(theta)])
        inner = (np.array([u, v]) + _SPOKE[0] * radius_px * direction) * scale
        outer = (np.array([u, v]) + _SPOKE[1] * radius_px * direction) * scale
        cv2.line(image, (int(round(inner[0])), int(round(inner[1]))),
                 (int(round(outer[0])), int(round(outer[1]))), LIT, width, cv2.LINE_8, _SHIFT)
    return image


def _ring_template(radius_px: float) -> np.ndarray:
    size = 2 * int(np.ceil(radius_px)) + 3
    template = np.zeros((size, size), np.uint8)
    c = (size - 1) / 2
    width = _ring_width_px(radius_px)
    cv2.circle(template, (int(c * 16), int(c * 16)), int(round((radius_px - width / 2) * 16)), 1,
               width, cv2.LINE_8, _SHIFT)
    return template.astype(np.float32)


def _matches(window: np.ndarray, x0: int, y0: int, radius_px: float, template: np.ndarray,
             found: list[tuple[float, float]]) -> list[tuple[float, float]]:
    """Rings in a blob of several: the best match of a ring (the share of its pixels that
    are lit, 1 on a ring whatever else is lit), then the best outside half a radius of it
    (the score has plateaus a few pixels wide), and so on. A match whose ring is mostly
    light of rings already found is a phantom (three overlapping rings can outline a
    fourth); one within half a radius of ``found`` is a ring found before."""
    score = cv2.matchTemplate(window.astype(np.float32), template, cv2.TM_CCORR) / template.sum()
    ring = template > 0
    size = template.shape[0]
    half = (size - 1) / 2
    suppress = int(radius_px / 2)
    explained = np.zeros_like(window)
    matched: list[tuple[float, float]] = []
    for _ in range(_MAX_RINGS_A_BLOB):
        _low, best, _low_at, (c0, r0) = cv2.minMaxLoc(score)
        if best < _MIN_MATCH:
            break
        score[max(r0 - suppress, 0):r0 + suppress + 1, max(c0 - suppress, 0):c0 + suppress + 1] = 0.0
        centre = (x0 + c0 + half, y0 + r0 + half)
        if any(np.hypot(centre[0] - fx, centre[1] - fy) < radius_px / 2 for fx, fy in found + matched):
            continue
        patch = explained[r0:r0 + size, c0:c0 + size]
        if patch[ring].mean() > 1 - _NEW_LIGHT:
            continue
        patch[ring] = 1
        matched.append(centre)
    return matched


def _centres(lit: np.ndarray, radius_px: float) -> list[tuple[float, float]]:
    """Ring centres in a binary image: each lit blob that is one whole ring by its bounding
    box, and inside blobs of several rings the peaks of a match against a ring."""
    height, width = lit.shape
    # blobs on a half-size image (a quarter of the time), bounding boxes at full size
    half_size = cv2.resize(lit, (width // 2, height // 2), interpolation=cv2.INTER_NEAREST)
    count, _labels, stats, _centroids = cv2.connectedComponentsWithStats(half_size, connectivity=8)
    diameter = 2 * radius_px
    template = None
    whole: list[tuple[float, float]] = []  # blobs of one ring: the exact centre
    found: list[tuple[float, float]] = []  # matches inside blobs of several
    for k in range(1, count):
        hx, hy, hw, hh, _area = stats[k]
        cx0, cy0 = max(2 * hx - 3, 0), max(2 * hy - 3, 0)
        bx, by, w, h = cv2.boundingRect(lit[cy0:min(2 * (hy + hh) + 3, height),
                                            cx0:min(2 * (hx + hw) + 3, width)])
        x, y = cx0 + bx, cy0 + by
        if abs(w - diameter) <= 2.5 and abs(h - diameter) <= 2.5:
            whole.append((x + (w - 1) / 2, y + (h - 1) / 2))
            continue
        if w < diameter - 2.5 or h < diameter - 2.5:
            continue  # not a ring: a spot, a spoke cut loose by the edge
        if template is None:
            template = _ring_template(radius_px)
        pad = template.shape[0]
        x0, y0 = max(x - pad, 0), max(y - pad, 0)
        x1, y1 = min(x + w + pad, width), min(y + h + pad, height)
        window = lit[y0:y1, x0:x1]
        if window.shape[0] < template.shape[0] or window.shape[1] < template.shape[1]:
            continue
        found += _matches(window, x0, y0, radius_px, template, found)
    # a window reaches past its blob: a match on a whole ring nearby is that ring
    return whole + [c for c in found
                    if all(np.hypot(c[0] - wx, c[1] - wy) >= radius_px / 2 for wx, wy in whole)]


def ring_radius_px(lit: np.ndarray, radius_hint_px: float) -> float:
    """The rings' radius: from the bounding boxes of the blobs that are one ring (within 10 %
    of the hint), else the hint."""
    count, _labels, stats, _centroids = cv2.connectedComponentsWithStats(lit, connectivity=8)
    sizes = [(w - 1) / 2 for _x, _y, w, h, _a in stats[1:count]
             if abs(w - h) <= 2 and abs((w - 1) / 2 - radius_hint_px) <= 0.1 * radius_hint_px]
    return float(np.median(sizes)) if sizes else radius_hint_px


def find_rings(image: np.ndarray, radius_px: float) -> tuple[np.ndarray, np.ndarray]:
    """(uv (n, 2) DMD px, theta (n,) rad) of the whole ring patterns of radius ``radius_px``
    in a DMD image, ordered by v then u. Centres come to within a pixel, orientations to
    about 1/radius rad."""
    lit = (np.asarray(image) > 0).astype(np.uint8)  # 0 or 1
    centres = _centres(lit, radius_px)
    if not centres:
        return np.zeros((0, 2)), np.zeros(0)
    uv = np.array(sorted(centres, key=lambda c: (round(c[1]), round(c[0]))), float)
    # the spoke: the direction whose radial segment is lit all along, once every ring's band
    # is taken away (another ring's arc can run radially across this one)
    bands = np.zeros_like(lit)
    width_px = _ring_width_px(radius_px)
    for u, v in uv:
        cv2.circle(bands, (int(round(u * 16)), int(round(v * 16))),
                   int(round((radius_px - width_px / 2) * 16)), 1, width_px + 2, cv2.LINE_8, _SHIFT)
    spokes = lit & (1 - bands)
    angles = np.linspace(-np.pi, np.pi, 720, endpoint=False)
    radii = np.linspace(_SPOKE[0] + 0.05, _SPOKE[1] - 0.2, 12) * radius_px
    du = np.cos(angles)[:, None] * radii[None, :]
    dv = np.sin(angles)[:, None] * radii[None, :]
    height, width = lit.shape
    theta = np.zeros(len(uv))
    for k, (u, v) in enumerate(uv):
        cols = np.clip(np.round(u + du).astype(int), 0, width - 1)
        rows = np.clip(np.round(v + dv).astype(int), 0, height - 1)
        along = spokes[rows, cols].mean(axis=1)
        best = angles[np.argmax(along)]
        # the spoke spans several samples: their circular mean, around the best one
        near = (along >= along.max() - 1e-9) & (np.abs(np.angle(np.exp(1j * (angles - best)))) < 0.5)
        theta[k] = float(np.angle(np.exp(1j * angles[near]).sum()))
    return uv, theta
