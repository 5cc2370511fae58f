"""The synthetic camera against its own truth, checked by an independent simple detector."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hardware.simulated import SimulatedRig
from scenarios import load_scenario


def simple_oem_detector(image: np.ndarray, radius_px: float) -> np.ndarray:
    """Threshold-and-contours OEM finder, independent of oemtwin's code: (k, 2) centres (px).

    Flat-field the denoised frame by a median background (a window about five
    OEM diameters wide at 1/4 scale, so bodies hardly move it), keep pixels
    clearly darker than the background, close small gaps, and take the
    enclosing circle of every contour the size of an OEM.
    """
    frame = cv2.GaussianBlur(image.astype(np.float32), (0, 0), 2.0)
    small = cv2.resize((image >> 8).astype(np.uint8), None, fx=0.25, fy=0.25,
                       interpolation=cv2.INTER_AREA)
    window = int(radius_px * 10 / 4) | 1
    background = cv2.medianBlur(small, min(window, 255)).astype(np.float32) * 256.0
    background = cv2.resize(background, (image.shape[1], image.shape[0]),
                            interpolation=cv2.INTER_LINEAR)
    ratio = frame / np.maximum(background, 1.0)
    dark = cv2.morphologyEx((ratio < 0.92).astype(np.uint8), cv2.MORPH_CLOSE, np.ones((5, 5), np.uint8))
    contours, _ = cv2.findContours(dark, cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE)
    centres = []
    for contour in contours:
        (x, y), r = cv2.minEnclosingCircle(contour)
        if 0.85 * radius_px < r < 1.15 * radius_px:
            centres.append((x, y))
    return np.array(centres).reshape(-1, 2)


def match(found: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Distance from each true centre to the nearest found centre."""
    if len(found) == 0:
        return np.full(len(truth), np.inf)
    return np.linalg.norm(truth[:, None, :] - found[None, :, :], axis=2).min(axis=1)


@pytest.mark.parametrize("seed", [11, 23, 37])
def test_every_oem_of_a_rendered_frame_is_found_within_2_px(seed):
    # Without scratches: an OEM crossed by glare is meant to be hard to see (issue 4).
    base = load_scenario("paper-on-device")
    scenario = base.model_copy(update={"optics": base.optics.model_copy(update={"scratches": 0})})
    rig = SimulatedRig(scenario, seed, clock_s=lambda: 0.0)
    image = rig.camera.snap().image
    truth = rig.frame_truth()
    assert len(truth["oems"]) == scenario.oems.count  # the camera sees the whole small device
    centres = np.array([[o["x_px"], o["y_px"]] for o in truth["oems"]])
    radius_px = scenario.oems.outer_diameter_um / 2 / rig.optics.camera.pixel_size_um
    errors = match(simple_oem_detector(image, radius_px), centres)
    assert errors.max() <= 2.0, errors


def _grid_rig(distortion_k1: float) -> tuple[SimulatedRig, np.ndarray]:
    """A clean device with OEMs on a grid that spans the camera field, corners included."""
    base = load_scenario("paper-on-device")
    scenario = base.model_copy(update={
        "physics": "kinematic",
        "map": base.map.model_copy(update={"width_mm": 6.0, "height_mm": 6.0, "static_blobs": 0}),
        "oems": base.oems.model_copy(update={"count": 16, "damaged_share": 0.0}),
        "optics": base.optics.model_copy(update={"distortion_k1": distortion_k1, "scratches": 0,
                                                 "camera_rotation_rad": 0.05}),
        "areas": base.areas.model_copy(update={
            "dropoff": base.areas.dropoff.model_copy(update={"center_mm": (0.5, 0.5)}),
            "parking": base.areas.parking.model_copy(update={"center_mm": (5.0, 5.5)})}),
    })
    clock = [0.0]
    rig = SimulatedRig(scenario, 0, clock_s=lambda: clock[0])
    rig.stage.set_position_um(3000.0, 3000.0)  # the field well inside the clean device
    clock[0] = 60.0
    axis = rig.optics.axis_um()
    offsets = np.linspace(-1350, 1350, 4)
    grid = np.array([[axis[0] + dx, axis[1] + dy] for dy in offsets for dx in offsets])
    rig.world.oem_xy_um = grid
    rig.world.oem_theta_rad = np.linspace(-3, 3, len(grid))
    return rig, grid


def test_distorted_geometry_matches_the_camera_model():
    rig, grid = _grid_rig(distortion_k1=-0.04)
    image = rig.camera.snap().image
    camera, axis = rig.optics.camera, rig.optics.axis_um()
    distorted = camera.device_to_pixel(grid, axis)
    undistorted = camera.device_to_undistorted_px(grid, axis)
    radius_px = 100.0 / camera.pixel_size_um
    found = simple_oem_detector(image, radius_px)
    assert match(found, distorted).max() <= 2.0
    # The test can tell: at the field's corners the undistorted model is off by several px.
    assert match(found, undistorted).max() > 8.0


def test_the_aperture_direction_in_truth_points_at_the_slot():
    rig, _grid = _grid_rig(distortion_k1=0.0)
    image = rig.camera.snap().image.astype(np.float32)
    truth = rig.frame_truth()
    for oem in truth["oems"]:
        # Along the aperture the ring is open (background); opposite it, the body is dark.
        c = np.array([oem["x_px"], oem["y_px"]])
        u = np.array([np.cos(oem["theta_rad"]), np.sin(oem["theta_rad"])])
        probe = 85.0 / rig.optics.camera.pixel_size_um  # between chamber and rim
        open_side = image[int(round((c + probe * u)[1])), int(round((c + probe * u)[0]))]
        body_side = image[int(round((c - probe * u)[1])), int(round((c - probe * u)[0]))]
        assert open_side > body_side * 1.1


def test_frames_are_16_bit_saturate_at_scratches_and_vary_with_exposure():
    scenario = load_scenario("paper-on-device")
    rig = SimulatedRig(scenario, 3, clock_s=lambda: 0.0)
    camera = rig.camera
    frame = camera.snap()
    assert frame.image.dtype == np.uint16 and frame.image.shape == camera.get_shape_px()
    assert frame.image.max() == 2**16 - 1  # the scratches overexpose the sensor
    median = float(np.median(frame.image))
    camera.set_exposure_ms(frame.exposure_ms / 2)
    darker = float(np.median(camera.snap().image))
    assert 0.4 < darker / median < 0.6
    with pytest.raises(ValueError, match="exposure"):
        camera.set_exposure_ms(0)


def test_the_same_seed_renders_the_same_bytes():
    scenario = load_scenario("paper-on-device")
    a = SimulatedRig(scenario, 5, clock_s=lambda: 0.0).camera.snap().image
    b = SimulatedRig(scenario, 5, clock_s=lambda: 0.0).camera.snap().image
    assert a.tobytes() == b.tobytes()


def test_a_12_bit_camera_reads_out_12_bit_values():
    base = load_scenario("paper-on-device")
    scenario = base.model_copy(update={"optics": base.optics.model_copy(update={"bit_depth": 12})})
    image = SimulatedRig(scenario, 3, clock_s=lambda: 0.0).camera.snap().image
    assert image.max() == 4095  # full scale at the scratches, never above
    assert 0.4 * 4095 < float(np.median(image)) < 0.7 * 4095


def test_the_projector_inverse_gives_the_bits_of_every_fixed_point_step_on_whole_arrays():
    """camera_um_to_dmd stops a point's iteration once a step changes nothing: the result is
    still that of all 20 steps of ProjectorGeometry._distort on whole arrays, bit for bit."""
    from scenarios.rig import ProjectorGeometry

    rng = np.random.default_rng(11)
    for k1 in (-0.03, -0.0154, 0.0, 0.0058, 0.03):
        geometry = ProjectorGeometry((1920, 1080), (3000.0, 1700.0), rotation_rad=0.02,
                                     offset_um=(12.0, -7.0), scale=(1.01, 0.99), shear=0.003,
                                     k1=k1)
        rel_um = rng.uniform(-1.3, 1.3, (20000, 2)) * np.array([1500.0, 850.0])
        undone = np.linalg.solve(geometry.linear, (rel_um - np.array(geometry.offset_um)).T).T
        steps = undone.copy()
        for _ in range(20):
            steps = undone - (geometry._distort(steps) - steps)
        expected = steps / geometry.um_per_px + geometry.centre_px
        assert np.array_equal(geometry.camera_um_to_dmd(rel_um), expected), k1


def test_the_projector_s_derived_constants_are_computed_once_and_cannot_be_changed():
    """The simulated projector reads them at every pattern show: kept, so read-only."""
    from scenarios.rig import ProjectorGeometry, _rotation

    g = ProjectorGeometry((1920, 1080), (3000.0, 1700.0), rotation_rad=0.02, scale=(1.01, 0.99),
                          shear=0.003, k1=0.004)
    assert g.linear is g.linear and g.um_per_px is g.um_per_px
    assert np.array_equal(g.linear, _rotation(0.02) @ np.array([[1.01, 0.003], [0.0, 0.99]]))
    assert np.array_equal(g.um_per_px, [3000.0 / 1920, 1700.0 / 1080])
    assert g.um_per_px_mean == float(np.mean([3000.0 / 1920, 1700.0 / 1080]))
    assert g.mean_scale == float(np.sqrt(abs(np.linalg.det(g.linear))))
    for constant in (g.linear, g.um_per_px, g.centre_px):
        with pytest.raises(ValueError, match="read-only"):
            constant[0] = 0.0


def test_the_camera_model_s_matrices_are_computed_once_and_cannot_be_changed():
    """The renderer maps every body through them each frame: kept, so read-only."""
    from physics.optics import CameraModel, rotation

    camera = CameraModel(1.65, 0.03, 2048, 2048, k1=-0.01, k2=0.002, p1=1e-4, p2=-2e-4)
    assert camera.camera_matrix is camera.camera_matrix
    assert np.array_equal(camera.camera_matrix, [[2048.0, 0.0, 1023.5], [0.0, 2048.0, 1023.5],
                                                 [0.0, 0.0, 1.0]])
    assert np.array_equal(camera.dist_coeffs, [-0.01, 0.002, 1e-4, -2e-4, 0.0])
    xy = np.array([[10.0, -20.0], [300.0, 40.0]])
    axis = np.array([5.0, 7.0])
    expected = (xy - axis) @ rotation(0.03) / 1.65 + np.array([1023.5, 1023.5])
    assert np.array_equal(camera.device_to_undistorted_px(xy, axis), expected)
    for constant in (camera.camera_matrix, camera.dist_coeffs):
        with pytest.raises(ValueError, match="read-only"):
            constant[0] = 0.0


@pytest.mark.parametrize(("exposure_ms", "bit_depth"), [(10.0, 16), (25.0, 16), (25.0, 12)])
def test_exposing_only_what_the_bodies_changed_gives_the_whole_frames_bits(exposure_ms, bit_depth):
    """render_exposed keeps the background's exposure per noise frame while the stage stays
    and exposes only the boxes that moving bodies changed: every frame, with OEMs, cells and
    debris moving between them and the stage moving away and back, has the bits of exposing
    the whole rendered frame (the noise sequence rewound for each), and its levels, drawn in
    the renderer's buffer over the last frame's, are those drawn on the background afresh."""
    base = load_scenario("paper-on-device")
    scenario = base.model_copy(update={"optics": base.optics.model_copy(update={"bit_depth": bit_depth})})
    rig = SimulatedRig(scenario, 5, clock_s=lambda: 0.0)
    rig.camera.warm_up()
    renderer = rig.camera._renderer
    gain = exposure_ms / 10.0  # of the scenario's exposure
    x0, y0, x1, y1 = rig.stage.get_limits_um()
    free = np.asarray(rig.world.free_xy_um)
    for k, (fx, fy) in enumerate([(0.5, 0.5)] * 6 + [(0.2, 0.8)] * 2 + [(0.5, 0.5)] * 4):
        rig.stage.set_position_um(x0 + fx * (x1 - x0), y0 + fy * (y1 - y0))
        scene = rig.camera.scene()
        scene.oem_xy_um[k % len(scene.oem_xy_um)] += [9.0 * k, -4.0]
        scene.free_xy_um = free + [[3.0 * k, 2.0 * k]]
        if k >= 9:  # cells so large that their drawn ring reaches past the blurred box
            scene.free_is_cell = np.ones(len(free), bool)
            scene.free_radius_um = np.full(len(free), 150.0)
        axis = rig.camera._optics.axis_um()
        state = renderer.noise_state
        levels = renderer.render_levels(axis, scene)
        # drawn over the last frame's bodies (their boxes restored): a fresh background's bits
        fresh = renderer._draw_bodies(renderer.background(axis).copy(), axis, scene)[0]
        assert np.array_equal(levels, fresh), k
        whole = renderer.expose(levels, gain)
        renderer.noise_state = state
        assert np.array_equal(renderer.render_exposed(axis, scene, gain), whole), k


@pytest.mark.parametrize("exposure_gain", [1.0, 2.5, 0.37, 1.7])
def test_the_products_table_holds_opencvs_product_of_every_pixel_wherever_it_lies(exposure_gain):
    """render_exposed looks the level x vignetting products up: each is cv2.multiply's for
    that pixel in a frame, in crops of any width and offset (SIMD body or scalar tail)."""
    from physics.render import _level_products

    products = _level_products(exposure_gain)
    rng = np.random.default_rng(7)
    levels = rng.integers(0, 256, (64, 301), dtype=np.uint8)
    gain = rng.integers(0, 256, (64, 301), dtype=np.uint8)
    for x0, x1 in ((0, 301), (3, 4), (5, 22), (17, 80), (290, 301)):
        crop = cv2.multiply(levels[:, x0:x1], gain[:, x0:x1], scale=exposure_gain / 255.0)
        assert np.array_equal(products[levels[:, x0:x1], gain[:, x0:x1]], crop), (x0, x1)


def _opencv_undistorted_grid(width: int, height: int, camera_matrix: np.ndarray,
                             dist_coeffs: np.ndarray) -> np.ndarray:
    u, v = np.meshgrid(np.arange(width, dtype=np.float32), np.arange(height, dtype=np.float32))
    grid = np.stack([u, v], axis=2).reshape(-1, 1, 2)
    return cv2.undistortPoints(grid, camera_matrix, dist_coeffs, P=camera_matrix).reshape(
        height, width, 2)


@settings(max_examples=60, deadline=None)
@given(width=st.integers(1, 97), height=st.integers(1, 61),
       focal=st.floats(0.3, 3.0), centre=st.tuples(st.floats(-0.2, 1.2), st.floats(-0.2, 1.2)),
       radial=st.tuples(st.floats(-4.0, 4.0), st.floats(-4.0, 4.0), st.floats(-4.0, 4.0)),
       tangential=st.tuples(st.floats(-0.05, 0.05), st.floats(-0.05, 0.05)))
def test_the_undistortion_grid_is_opencvs_bit_for_bit(width, height, focal, centre, radial,
                                                      tangential):
    """Any sensor, any five coefficients: strong ones fold the polynomial (a negative radial
    factor, where OpenCV puts the point back where it started) and overflow to inf or nan."""
    from scenarios.lens import undistorted_pixel_grid

    matrix = np.array([[focal * width, 0.0, centre[0] * width],
                       [0.0, focal * width, centre[1] * height], [0.0, 0.0, 1.0]])
    k1, k2, k3 = radial
    coefficients = np.array([k1, k2, *tangential, k3])
    ours = undistorted_pixel_grid(width, height, matrix, coefficients)
    theirs = _opencv_undistorted_grid(width, height, matrix, coefficients)
    assert ours.dtype == np.float32 and ours.shape == (height, width, 2)
    assert ours.tobytes() == theirs.tobytes()


def test_a_drawn_rigs_undistortion_grid_is_opencvs_over_the_whole_sensor():
    """The simulated camera's grid of paper-on-device's rig (2048 x 2048, k1, k2, p1, p2)."""
    camera = SimulatedRig(load_scenario("paper-on-device"), 3, clock_s=lambda: 0.0).optics.camera
    assert np.any(camera.dist_coeffs[:4])
    grid = camera.undistortion_grid_px()
    theirs = _opencv_undistorted_grid(camera.width_px, camera.height_px, camera.camera_matrix,
                                      camera.dist_coeffs)
    assert grid.tobytes() == theirs.tobytes() and not grid.flags.writeable
