"""Parking orders (``areas.parking.order``): which free slot an OEM is given."""

import numpy as np

from twin.planning.parking import keep_open_chooser
from twin.task import Box, parking_slots

RES_UM, RADIUS_UM = 10.0, 150.0


def open_device_clearance() -> np.ndarray:
    """A 3.3 mm x 2.4 mm device without obstacles, walls all round: clearance (um) a pixel."""
    rows, cols = 240, 330
    y, x = np.mgrid[:rows, :cols]
    x_um, y_um = (x + 0.5) * RES_UM, (y + 0.5) * RES_UM
    return np.minimum.reduce([x_um, y_um, cols * RES_UM - x_um, rows * RES_UM - y_um])


def fill(order: str, arrivals_um: np.ndarray) -> list[int]:
    """The slots of paper-on-device's parking area (3 x 2, 500 um apart) in the order in
    which OEMs arriving from ``arrivals_um`` (one each) are given them."""
    slots = parking_slots(Box.around((2.3, 1.65), (1.6, 0.9)), 500.0, RADIUS_UM)
    clearance = open_device_clearance()
    chooser = keep_open_chooser(lambda: clearance, RES_UM, RADIUS_UM, slots,
                                np.array([750.0, 1150.0]) if order == "deep_first" else None)
    taken = np.zeros(len(slots), bool)
    given = []
    for xy in arrivals_um:
        slot = chooser(np.flatnonzero(~taken), np.flatnonzero(taken), xy)
        taken[slot] = True
        given.append(slot)
    return given


def test_deep_first_fills_the_area_from_the_back_and_keep_open_from_the_front():
    # every OEM comes from the drop-off's side (left, below the area)
    arrivals = np.tile([[1200.0, 1100.0]], (6, 1))
    slots = parking_slots(Box.around((2.3, 1.65), (1.6, 0.9)), 500.0, RADIUS_UM)
    deep = fill("deep_first", arrivals)
    near = fill("keep_open", arrivals)
    assert sorted(deep) == sorted(near) == list(range(6))  # each fills every slot
    dropoff = np.array([750.0, 1150.0])
    depth = np.linalg.norm(slots[deep] - dropoff, axis=1)
    assert np.all(np.diff(depth) <= 0)  # the farthest from the drop-off first
    assert np.linalg.norm(slots[near[0]] - arrivals[0]) == min(
        np.linalg.norm(slots - arrivals[0], axis=1))  # keep_open: the nearest that keeps all open


def test_an_oem_beside_a_speck_of_debris_is_still_given_a_deep_slot():
    """An OEM 100 um from a speck (no OEM centre may stand there: clearance below 150 um):
    keep_open's fill starts on a closed cell, finds every slot out of reach and falls back to
    the nearest; deep_first starts from the nearest open cell and fills from the back."""
    slots = parking_slots(Box.around((2.3, 1.65), (1.6, 0.9)), 500.0, RADIUS_UM)
    clearance = open_device_clearance()
    speck_um, oem_um = np.array([1300.0, 1800.0]), np.array([1200.0, 1800.0])
    y, x = np.mgrid[:clearance.shape[0], :clearance.shape[1]]
    gap_um = np.hypot((x + 0.5) * RES_UM - speck_um[0], (y + 0.5) * RES_UM - speck_um[1]) - 20.0
    clearance = np.minimum(clearance, gap_um)
    free = np.arange(len(slots))
    nearest = int(np.argmin(np.linalg.norm(slots - oem_um, axis=1)))
    keep_open = keep_open_chooser(lambda: clearance, RES_UM, RADIUS_UM, slots)
    deep_first = keep_open_chooser(lambda: clearance, RES_UM, RADIUS_UM, slots,
                                   np.array([750.0, 1150.0]), 100.0 + 2 * RADIUS_UM)
    assert keep_open(free, np.zeros(0, np.int64), oem_um) == nearest == 3
    assert deep_first(free, np.zeros(0, np.int64), oem_um) == 5  # the far corner
