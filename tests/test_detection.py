"""The OEM detector on rendered frames it was not tuned on, touching and damaged OEMs included."""

from __future__ import annotations

import numpy as np
import pytest

from analysis.detection import detection_scores, match_detections, summarise
from hardware.simulated import SimulatedRig
from scenarios import load_scenario
from scenarios.oem_geometry import CogwheelGeometry
from twin.perception.detection import OemDetector

# Tuned on seeds 20-31 of paper-on-device; these were not looked at.
UNSEEN_SEEDS = range(100, 110)


def detector_for(rig: SimulatedRig) -> OemDetector:
    """The detector at the rig's pixel size (each seed of paper-on-device draws its own; the
    loop is given the measured one, within 0.01 %)."""
    scenario = rig.scenario
    return OemDetector(CogwheelGeometry.from_config(scenario.oems), rig.optics.camera.pixel_size_um,
                       bit_depth=scenario.optics.bit_depth)


def gate_px(rig: SimulatedRig) -> float:
    return rig.scenario.oems.outer_diameter_um / 2 / rig.optics.camera.pixel_size_um


def score_frame(rig: SimulatedRig, detector: OemDetector, gate: float) -> dict:
    image = rig.camera.snap().image
    found = [d.as_dict() for d in detector.detect(image)]
    return detection_scores(found, rig.frame_truth()["oems"], gate)


@pytest.fixture(scope="module")
def unseen_summary():
    scenario = load_scenario("paper-on-device")
    rigs = [SimulatedRig(scenario, seed, clock_s=lambda: 0.0) for seed in UNSEEN_SEEDS]
    frames = [score_frame(rig, detector_for(rig), gate_px(rig)) for rig in rigs]
    return summarise(frames)


def test_recall_and_precision_on_unseen_frames(unseen_summary):
    assert unseen_summary["oems"] == 60
    assert unseen_summary["recall"] >= 98.0
    assert unseen_summary["precision"] >= 98.0


def test_pose_errors_on_unseen_frames(unseen_summary):
    assert unseen_summary["median_position_error_px"] <= 2.0
    assert unseen_summary["median_orientation_error_deg"] <= 5.0


def _pairs_rig(damaged_share: float) -> tuple[SimulatedRig, object]:
    """Touching pairs of OEMs (teeth against teeth) across the field, on a clean device."""
    base = load_scenario("paper-on-device")
    scenario = base.model_copy(update={
        "physics": "kinematic",
        "map": base.map.model_copy(update={"width_mm": 6.0, "height_mm": 6.0, "static_blobs": 0}),
        "oems": base.oems.model_copy(update={"count": 12, "damaged_share": damaged_share}),
        "areas": base.areas.model_copy(update={
            "dropoff": base.areas.dropoff.model_copy(update={"center_mm": (0.5, 0.5)}),
            "parking": base.areas.parking.model_copy(update={"center_mm": (5.0, 5.4)})}),
    })
    clock = [0.0]
    rig = SimulatedRig(scenario, 4, clock_s=lambda: clock[0])
    rig.stage.set_position_um(3000.0, 3000.0)
    clock[0] = 60.0
    rng = np.random.default_rng(12)
    xy = []
    for k in range(6):
        centre = np.array([1900.0 + 1100 * (k % 3), 2300.0 + 1300 * (k // 3)])
        angle = rng.uniform(0, np.pi)
        offset = 100.5 * np.array([np.cos(angle), np.sin(angle)])  # 201 um apart: touching
        xy += [centre - offset, centre + offset]
    rig.world.oem_xy_um = np.array(xy)
    rig.world.oem_theta_rad = rng.uniform(-np.pi, np.pi, 12)
    return rig, scenario


def test_touching_pairs_are_all_found():
    rig, _scenario = _pairs_rig(damaged_share=0.0)
    scores = score_frame(rig, detector_for(rig), gate_px(rig))
    assert scores["true_positives"] == 12 and scores["false_positives"] == 0
    assert max(scores["position_errors_px"]) <= 2.0


def test_touching_and_damaged_oems_are_found():
    rig, _scenario = _pairs_rig(damaged_share=0.5)
    assert (rig.oem_damage[:, 1] > 0).sum() >= 3
    scores = score_frame(rig, detector_for(rig), gate_px(rig))
    assert scores["true_positives"] >= 11 and scores["false_positives"] == 0


def test_a_frame_without_oems_gives_no_detections():
    scenario = load_scenario("paper-on-device")
    rig = SimulatedRig(scenario, 101, clock_s=lambda: 0.0)
    rig.world.oem_xy_um = np.full((scenario.oems.count, 2), -5000.0)  # off the device
    assert detector_for(rig).detect(rig.camera.snap().image) == []


def test_the_detector_refuses_a_colour_image():
    rig = SimulatedRig(load_scenario("paper-on-device"), 0, clock_s=lambda: 0.0)
    with pytest.raises(ValueError, match="single-channel"):
        detector_for(rig).detect(np.zeros((64, 64, 3), np.uint16))


def test_matching_is_one_to_one_within_the_gate():
    pairs = match_detections(np.array([[0, 0], [10, 0], [100, 100]]), np.array([[1, 0], [9, 0]]), 5.0)
    assert sorted(pairs) == [(0, 0), (1, 1)]


@pytest.mark.parametrize("seed", [103, 107])
def test_oems_are_found_when_half_the_frame_is_off_the_device(seed):
    scenario = load_scenario("paper-on-device")
    clock = [0.0]
    rig = SimulatedRig(scenario, seed, clock_s=lambda: clock[0])
    x0, _y0, _x1, y1 = rig.stage.get_limits_um()
    rig.stage.set_position_um(x0 + 300.0, y1 - 300.0)  # the field hangs over a corner
    clock[0] = 30.0
    scores = score_frame(rig, detector_for(rig), gate_px(rig))
    assert scores["true_positives"] + scores["false_negatives"] >= 1
    assert scores["false_negatives"] == 0 and scores["false_positives"] == 0


# Drawn rigs whose pixel sizes lie 8 %, 3.5 % and 3 % from the nominal 1.65 um (seeds not looked
# at while the search was written: it was tried on seeds 500-502 and 3000-3009)
OFF_SCALE_SEEDS = (6003, 6000, 6001)


def test_without_a_calibration_the_detector_finds_the_pixel_size_and_every_oem():
    from scenarios.schema import central
    from twin.perception.scale_search import detect_at_unknown_scale

    scenario = load_scenario("paper-on-device")
    geometry = CogwheelGeometry.from_config(scenario.oems)
    nominal_um = central(scenario.optics.pixel_size_um)
    frames = []
    for seed in OFF_SCALE_SEEDS:
        rig = SimulatedRig(scenario, seed, clock_s=lambda: 0.0)
        true_um = rig.optics.camera.pixel_size_um
        image = rig.camera.snap().image
        plain = OemDetector(geometry, nominal_um, bit_depth=16).detect(image)
        search = detect_at_unknown_scale(image, geometry, nominal_um, bit_depth=16)
        assert abs(search.pixel_size_um / true_um - 1) < 0.015, seed
        low, high = search.searched_um
        assert low < 0.9 * nominal_um and high > 1.1 * nominal_um
        scores = detection_scores([d.as_dict() for d in search.detections],
                                  rig.frame_truth()["oems"], gate_px(rig))
        assert scores["false_negatives"] == scores["false_positives"] == 0, seed
        assert scores["true_positives"] == len(rig.frame_truth()["oems"]) > 0, seed
        if seed == 6003:  # 8 % off: at the nominal pixel size the detector misses OEMs
            assert len(plain) < len(search.detections)
        frames.append(scores)
    assert summarise(frames)["median_position_error_px"] <= 2.0


def test_the_scale_search_refuses_a_span_out_of_range():
    from twin.perception.scale_search import detect_at_unknown_scale

    geometry = CogwheelGeometry.from_config(load_scenario("paper-on-device").oems)
    with pytest.raises(ValueError, match="span must lie in"):
        detect_at_unknown_scale(np.zeros((64, 64), np.uint16), geometry, 1.65, span=0.6)


def test_search_near_finds_an_oem_whose_blob_merged_with_an_edge_band():
    """Track-guided re-detection: a dark band drawn against an OEM's rim merges their blobs
    and the full-frame detector loses the OEM; a search around a prediction 25 px off
    finds it, at its true pose, and finds nothing where there is no OEM."""
    rig = SimulatedRig(load_scenario("paper-on-device"), 7100, clock_s=lambda: 0.0)
    detector, radius_px = detector_for(rig), gate_px(rig)
    image = rig.camera.snap().image.copy()
    truth = rig.frame_truth()["oems"]
    x, y = truth[0]["x_px"], truth[0]["y_px"]
    r = int(radius_px)
    body_level = int(np.percentile(image[int(y) - r:int(y) + r, int(x) - r:int(x) + r], 10))
    image[:, int(x + 0.98 * radius_px):int(x + 3 * radius_px)] = body_level  # the band
    found = detector.detect(image)
    assert all(np.hypot(d.x_px - x, d.y_px - y) > radius_px for d in found)  # lost
    others = np.array([[d.x_px, d.y_px] for d in found])
    near = detector.search_near(image, x + 20, y - 15, 2 * radius_px, others)
    assert near is not None
    assert np.hypot(near.x_px - x, near.y_px - y) <= 2.0
    assert abs(np.angle(np.exp(1j * (near.theta_rad - truth[0]["theta_rad"])))) <= np.radians(5)
    # avoiding the OEM itself, or searching empty background, finds nothing
    assert detector.search_near(image, x, y, 2 * radius_px, np.array([[x, y]])) is None
    empty = (x - 6 * radius_px, y) if x > 8 * radius_px else (x + 6 * radius_px, y)
    assert all(np.hypot(t["x_px"] - empty[0], t["y_px"] - empty[1]) > 4 * radius_px for t in truth)
    assert detector.search_near(image, *empty, 2 * radius_px) is None


def test_windows_around_the_oems_find_them_as_the_whole_frame_does():
    """detect_in_windows against an earlier frame's envelope (the same stage position) finds
    the OEMs that the whole-frame detector finds in this frame, at the same poses; a window
    where there is no OEM finds nothing, and an OEM whose centre lies near a window's inner
    edge (its blob may be cut) is not reported."""
    clock = [0.0]
    rig = SimulatedRig(load_scenario("paper-on-device"), 104, clock_s=lambda: clock[0])
    detector = detector_for(rig)
    _first, envelope = detector.detect_with_envelope(rig.camera.snap().image)
    clock[0] = 0.125  # the next frame: other noise, the OEMs where they were
    image = rig.camera.snap().image
    whole = detector.detect(image)
    assert len(whole) >= 4
    centres = np.array([[d.x_px + 9.0, d.y_px - 7.0] for d in whole])  # predictions a little off
    windowed = detector.detect_in_windows(image, centres, envelope)
    assert len(windowed) == len(whole)
    for d in whole:
        match = min(windowed, key=lambda w: np.hypot(w.x_px - d.x_px, w.y_px - d.y_px))
        assert np.hypot(match.x_px - d.x_px, match.y_px - d.y_px) <= 0.5
        assert abs(np.angle(np.exp(1j * (match.theta_rad - d.theta_rad)))) <= np.radians(2)
    one = detector.detect_in_windows(image, centres[:1], envelope)  # its window only
    assert min(np.hypot(w.x_px - whole[0].x_px, w.y_px - whole[0].y_px) for w in one) <= 0.5
    # no OEM within a window: nothing; one at a window's edge (a diameter off): dropped
    far = np.array([[t["x_px"], t["y_px"]] for t in rig.frame_truth()["oems"]])
    empty = next((u, v) for u in range(200, 1900, 100) for v in range(200, 1900, 100)
                 if np.min(np.hypot(*(far - (u, v)).T)) > 8 * gate_px(rig))
    assert detector.detect_in_windows(image, np.array([empty]), envelope) == []
    edge = centres[:1] + [[2 * gate_px(rig) * 0.9, 0.0]]
    assert all(np.hypot(w.x_px - whole[0].x_px, w.y_px - whole[0].y_px) > 1.0
               for w in detector.detect_in_windows(image, edge, envelope))


def test_windowed_detection_refuses_an_envelope_of_another_frame_size():
    rig = SimulatedRig(load_scenario("paper-on-device"), 0, clock_s=lambda: 0.0)
    detector = detector_for(rig)
    image = rig.camera.snap().image
    _found, envelope = detector.detect_with_envelope(image[:1024, :1024])
    with pytest.raises(ValueError, match="envelope"):
        detector.detect_in_windows(image, np.array([[500.0, 500.0]]), envelope)


def _orientation_over_the_whole_crop(detector: OemDetector, crop: np.ndarray,
                                     origin: tuple[int, int], x: float, y: float) -> float:
    """The aperture's direction computed over every pixel of the crop (the reference)."""
    import cv2

    distance = cv2.distanceTransform(np.ascontiguousarray((crop <= 0).astype(np.uint8)),
                                     cv2.DIST_L2, 3)
    yy, xx = np.mgrid[0:crop.shape[0], 0:crop.shape[1]]
    rel_x, rel_y = xx + origin[0] - x, yy + origin[1] - y
    r = np.hypot(rel_x, rel_y)
    ring = (r >= detector.ring_inner_px) & (r <= detector.ring_outer_px)
    if not ring.any():
        return 0.0
    near_peak = ring & (distance >= 0.8 * np.where(ring, distance, -1.0).max())
    return float(np.arctan2(rel_y[near_peak].mean(), rel_x[near_peak].mean()))


def test_the_orientation_looks_only_at_the_ring_and_gives_the_whole_crops_bits():
    detector = OemDetector(CogwheelGeometry.from_config(load_scenario("paper-on-device").oems), 1.65)
    rng = np.random.default_rng(11)
    for _ in range(400):  # crops smaller and larger than the ring, centres on and off them
        h, w = (int(v) for v in rng.integers(5, 220, 2))
        crop = (rng.random((h, w)) < rng.uniform(0, 0.5)).astype(np.float32)
        origin = (int(rng.integers(-40, 200)), int(rng.integers(-40, 200)))
        x, y = origin[0] + rng.uniform(-60, w + 60), origin[1] + rng.uniform(-60, h + 60)
        if rng.random() < 0.2:
            x, y = float(round(x)), float(round(y))
        assert detector._orientation(crop, origin, x, y) == \
            _orientation_over_the_whole_crop(detector, crop, origin, x, y)
