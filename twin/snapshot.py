"""Camera frames with their ground truth: ``oemtwin snap`` (and the frames of ``twin.dataset``)."""

from __future__ import annotations

import gc
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from hardware.simulated import SimulatedRig
from scenarios import Scenario, scenario_sha256
from twin.control import Controller
from twin.engine import Scheduler
from twin.records import dumps_json, write_record
from twin.run import assemble


def encode_image(image: np.ndarray, extension: str = ".tif") -> bytes:
    """The frame as the bytes of an image file (".tif" keeps 16 bits, ".png" 8 or 16)."""
    ok, buffer = cv2.imencode(extension, image)
    if not ok:
        raise RuntimeError(f"OpenCV could not encode the frame as {extension}")
    return buffer.tobytes()


def frame_at(scenario: Scenario, seed: int, time_s: float) -> tuple[np.ndarray, dict[str, Any]]:
    """Run the loop to ``time_s`` (simulated s), snap the rig's camera; (frame, truth).

    At time 0 nothing has moved yet: the rig alone is built (no loop, no calibration).
    """
    scheduler: Scheduler | None = None
    controller: Controller | None = None
    if time_s > 0:
        scheduler, rig, controller, _, _ = assemble(scenario, seed)
        end_s = scheduler.run(time_s)
        assert rig is not None
    else:
        rig, end_s = SimulatedRig(scenario, seed, clock_s=lambda: 0.0), 0.0
    frame = rig.camera.snap()
    truth = rig.frame_truth()
    truth.update({"scenario": scenario.name, "scenario_sha256": scenario_sha256(scenario),
                  "seed": seed, "t_s": round(end_s, 6), "exposure_ms": frame.exposure_ms,
                  "bit_depth": rig.camera.get_bit_depth()})
    del scheduler, rig, controller
    gc.collect()
    return frame.image, truth


def snap(scenario: Scenario, seed: int, time_s: float, out_dir: Path) -> dict[str, Any]:
    """Write ``frame.tif`` (16-bit) and ``truth.json`` to ``out_dir``, atomically."""
    image, truth = frame_at(scenario, seed, time_s)
    write_record(Path(out_dir), {"frame.tif": encode_image(image), "truth.json": dumps_json(truth)})
    return truth
