"""The image work of a perception cycle: OEM detection (III-E2) and labeling (III-E1).

:class:`FrameAnalysis` runs both in the calling thread. :class:`ProcessFrameAnalysis`
runs them in a child process with the frame in shared memory, for wall-clock
runs: the detector's Python parts hold the GIL for tens of milliseconds a
frame, which a 500 Hz control thread in the same process cannot afford; in its
own process the analysis holds another interpreter's GIL, on the other core.
Both give the same detections and the same labeled frame for the same image.
"""

from __future__ import annotations

import multiprocessing
import traceback
from multiprocessing.connection import Connection
from multiprocessing.shared_memory import SharedMemory
from typing import Any

import numpy as np

from scenarios.oem_geometry import CogwheelGeometry
from twin.perception.detection import Detection, Envelope, OemDetector
from twin.perception.labeling import LabelingSettings, label_obstacles


class FrameAnalysis:
    """Detection and labeling of one frame, in the calling thread."""

    def __init__(self, geometry: CogwheelGeometry, pixel_size_um: float, bit_depth: int,
                 labeling: LabelingSettings) -> None:
        self.detector = OemDetector(geometry, pixel_size_um, bit_depth=bit_depth)
        self.pixel_size_um = pixel_size_um
        self.bit_depth = bit_depth
        self.labeling = labeling
        self._envelope: Envelope | None = None  # of the last whole frame

    def analyse(self, image: np.ndarray, windows_px: np.ndarray | None = None
                ) -> tuple[list[Detection], np.ndarray | None]:
        """(the OEMs found, best first; the labeled frame at ``labeling.scale``, uint8 0/1).

        With ``windows_px`` ((k, 2) full-resolution pixels: predicted OEM centres) only
        windows around them are searched, against the background envelope of the last
        whole frame analysed (the caller makes sure that the stage has not moved since),
        and the frame is not labeled (None). Without, or before any whole frame, the
        whole frame is detected and labeled.
        """
        if windows_px is not None and self._envelope is not None:
            return self.detector.detect_in_windows(image, windows_px, self._envelope), None
        detections, self._envelope = self.detector.detect_with_envelope(image)
        return detections, label_obstacles(image, self.bit_depth, self.pixel_size_um, self.labeling)

    def close(self) -> None:
        return None


def _serve(connection: Connection, memory_name: str, shape: tuple[int, int], dtype: str,
           arguments: tuple[Any, ...]) -> None:
    """The child: analyse each frame that the parent puts into shared memory."""
    memory = SharedMemory(name=memory_name)
    try:
        image = np.ndarray(shape, dtype=dtype, buffer=memory.buf)
        analysis = FrameAnalysis(*arguments)
        connection.send(("ready", None))
        while True:
            try:
                request = connection.recv()
            except EOFError:  # the parent has gone
                return
            if not (isinstance(request, tuple) and request[0] == "frame"):
                return
            try:
                connection.send(("done", analysis.analyse(image, request[1])))
            except Exception:  # noqa: BLE001 - reported to the parent, which faults the run
                connection.send(("error", traceback.format_exc(limit=3)))
    finally:
        del image
        memory.close()


class ProcessFrameAnalysis:
    """:class:`FrameAnalysis` in a child process; frames of ``shape`` through shared memory.

    One frame at a time (the perception module never overlaps its cycles). A child
    that fails or dies raises RuntimeError in :meth:`analyse`.
    """

    def __init__(self, geometry: CogwheelGeometry, pixel_size_um: float, bit_depth: int,
                 labeling: LabelingSettings, shape: tuple[int, int], dtype: str = "uint16") -> None:
        self._closed = False
        self._memory = SharedMemory(create=True, size=int(np.prod(shape)) * np.dtype(dtype).itemsize)
        self._image = np.ndarray(shape, dtype=dtype, buffer=self._memory.buf)
        context = multiprocessing.get_context("spawn")
        self._connection, child = context.Pipe()
        self._process = context.Process(
            target=_serve, name="oemtwin-perception", daemon=True,
            args=(child, self._memory.name, tuple(shape), dtype,
                  (geometry, pixel_size_um, bit_depth, labeling)))
        try:
            self._process.start()
            child.close()
            self._expect("ready")
        except BaseException:
            self.close()
            raise

    def _expect(self, what: str) -> Any:
        try:
            kind, value = self._connection.recv()
        except EOFError:
            raise RuntimeError("the perception process has died") from None
        if kind != what:
            raise RuntimeError(f"the perception process failed: {value}")
        return value

    def analyse(self, image: np.ndarray, windows_px: np.ndarray | None = None
                ) -> tuple[list[Detection], np.ndarray | None]:
        """:meth:`FrameAnalysis.analyse` in the child process."""
        if image.shape != self._image.shape or image.dtype != self._image.dtype:
            raise ValueError(f"frames of {self._image.shape} {self._image.dtype} expected, got "
                             f"{image.shape} {image.dtype}")
        self._image[...] = image
        self._connection.send(("frame", windows_px))
        return self._expect("done")

    def close(self) -> None:
        """Stop the child and free the shared memory (idempotent)."""
        if self._closed:
            return
        self._closed = True
        if self._process.is_alive():
            try:
                self._connection.send("stop")
            except (BrokenPipeError, OSError):
                pass
            self._process.join(timeout=5.0)
            if self._process.is_alive():
                self._process.kill()
                self._process.join()
        self._connection.close()
        del self._image
        try:
            self._memory.close()
            self._memory.unlink()
        except FileNotFoundError:
            pass
