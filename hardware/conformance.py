"""The conformance checker that every device backend must pass, simulated or real.

    failures = check_devices(camera, stage, projector, field, wait_s=time.sleep,
                             light_filter=calibration_filter)

``wait_s(seconds)`` lets time pass: ``time.sleep`` on a real rig, a clock
advance on a simulated one. Each check names the device and the promise that
it broke; an empty list means the backends keep every promise that the control
loop relies on. Checks move the stage (back to where it was) and toggle the
field (back to off), so run them with nothing precious on the device.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from hardware.interfaces import CalibrationFilter, Camera, FieldGenerator, Projector, XYStage

_POSITION_TOLERANCE_UM = 0.5


def _expect_value_error(action: Callable[[], object]) -> bool:
    try:
        action()
    except ValueError:
        return True
    return False


def check_camera(camera: Camera) -> list[str]:
    failures = []
    height, width = camera.get_shape_px()
    bits = camera.get_bit_depth()
    if not (8 <= bits <= 16):
        failures.append(f"camera: bit depth {bits} is outside 8..16")
    first = camera.snap()
    second = camera.snap()
    for frame in (first, second):
        image = frame.image
        if image.dtype != np.uint16 or image.shape != (height, width):
            failures.append(f"camera: snap gave {image.dtype} {image.shape}, "
                            f"expected uint16 {(height, width)}")
            break
        if int(image.max()) > 2**bits - 1:
            failures.append(f"camera: pixel value {int(image.max())} exceeds {bits}-bit full scale")
            break
    if second.timestamp_s < first.timestamp_s:
        failures.append("camera: frame timestamps go backwards")
    exposure = camera.get_exposure_ms()
    camera.set_exposure_ms(exposure * 0.5)
    if abs(camera.get_exposure_ms() - exposure * 0.5) > 1e-9 * exposure:
        failures.append("camera: exposure does not read back what was set")
    camera.set_exposure_ms(exposure)
    if not _expect_value_error(lambda: camera.set_exposure_ms(0.0)):
        failures.append("camera: a zero exposure is accepted")
    return failures


def check_stage(stage: XYStage, wait_s: Callable[[float], None], step_um: float | None = None
                ) -> list[str]:
    """``step_um``: move only this far from where the stage is (inside its limits), as on a
    rig with a sample; else to near the middle of the limits."""
    failures = []
    x0, y0, x1, y1 = stage.get_limits_um()
    if not (x0 < x1 and y0 < y1):
        failures.append(f"stage: limits {(x0, y0, x1, y1)} are empty")
        return failures
    home = stage.get_position_um()
    if step_um is None:
        target = ((x0 + x1) / 2 + 0.1 * (x1 - x0) * 0.5, (y0 + y1) / 2)
    else:
        step = step_um if home[0] + step_um <= x1 else -step_um
        target = (float(np.clip(home[0] + step, x0, x1)), float(np.clip(home[1], y0, y1)))
    for goal in (target, home):
        duration = stage.set_position_um(*goal)
        if not duration >= 0:
            failures.append(f"stage: move duration {duration} s is negative")
        wait_s(max(duration, 0.0))
        for _ in range(1000):
            if not stage.is_busy():
                break
            wait_s(0.01)
        else:
            failures.append("stage: still busy 10 s after the expected end of a move")
        reached = np.asarray(stage.get_position_um())
        if np.linalg.norm(reached - goal) > _POSITION_TOLERANCE_UM:
            failures.append(f"stage: reached {tuple(reached)} instead of {goal}")
    if not _expect_value_error(lambda: stage.set_position_um(x1 + (x1 - x0), y0)):
        failures.append("stage: a target outside its limits is accepted")
    if np.linalg.norm(np.asarray(stage.get_position_um()) - home) > _POSITION_TOLERANCE_UM:
        failures.append("stage: a refused move still moved the stage")
    return failures


def check_projector(projector: Projector, show_light: bool = True) -> list[str]:
    """``show_light`` False: only blank images are shown (the refusals show nothing)."""
    failures = []
    width, height = projector.get_resolution_px()
    if not (width > 0 and height > 0):
        failures.append(f"projector: resolution {(width, height)} is empty")
        return failures
    projector.show_patterns_px(np.zeros((0, 2)), np.zeros(0), 10.0)
    if show_light:
        projector.show_patterns_px(np.array([[width / 2, height / 2]]), np.zeros(1), 10.0)
    if not _expect_value_error(lambda: projector.show_patterns_px(np.zeros((2, 3)), np.zeros(2), 10.0)):
        failures.append("projector: patterns of the wrong shape are accepted")
    if not _expect_value_error(lambda: projector.show_patterns_px(np.zeros((1, 2)), np.zeros(1), -1.0)):
        failures.append("projector: a negative pattern radius is accepted")
    projector.show_patterns_px(np.zeros((0, 2)), np.zeros(0), 10.0)
    if show_light:
        mask = np.zeros((height, width), bool)
        mask[height // 2, width // 2] = True
        projector.show_image(mask)
    if not _expect_value_error(lambda: projector.show_image(np.zeros((height + 1, width), bool))):
        failures.append("projector: an image of the wrong size is accepted")
    projector.show_image(np.zeros((height, width), bool))
    projector.show_patterns_px(np.zeros((0, 2)), np.zeros(0), 10.0)
    return failures


def check_calibration_filter(light_filter: CalibrationFilter) -> list[str]:
    failures = []
    for inserted in (True, False):
        light_filter.set_in(inserted)
        if light_filter.is_in() is not inserted:
            failures.append(f"calibration filter: position does not read back {inserted}")
    return failures


def check_field_generator(field: FieldGenerator, switch_on: bool = True) -> list[str]:
    """``switch_on`` False: the output is only switched off (a rig with a sample)."""
    failures = []
    for on in (True, False) if switch_on else (False,):
        field.set_output(on)
        if field.get_output() is not on:
            failures.append(f"field generator: output does not read back {on}")
    if switch_on:
        field.set_output(True)
    field.emergency_off()
    if field.get_output() is not False:
        failures.append("field generator: emergency_off leaves the output on")
    if not _expect_value_error(lambda: field.set_frequency_hz(-1.0)):
        failures.append("field generator: a negative frequency is accepted")
    if not _expect_value_error(lambda: field.set_amplitude_vpp(-1.0)):
        failures.append("field generator: a negative amplitude is accepted")
    return failures


def check_devices(camera: Camera, stage: XYStage, projector: Projector, field: FieldGenerator,
                  wait_s: Callable[[float], None],
                  light_filter: CalibrationFilter | None = None) -> list[str]:
    """Every promise of :mod:`hardware.interfaces` that one set of backends breaks.

    The field is checked last and left off: the projector's images are shown with it off.
    """
    field.set_output(False)
    failures = check_camera(camera) + check_stage(stage, wait_s) + check_projector(projector)
    if light_filter is not None:
        failures += check_calibration_filter(light_filter)
    return failures + check_field_generator(field)
