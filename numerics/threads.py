"""Thread counts that the last bits of a result follow, fixed so that any machine computes
the same bytes.

Two library calls on a run's path split their work by their library's thread count, and
their results' last bits follow the split; both counts default to the machine's cores.
Each runs on a fixed count here (2: the count that this project's recorded results were
measured with, on a 2-core machine), whatever the machine or the process's own setting:

* OpenCV's ``calibrateCamera`` solves with the LAPACK that opencv-python bundles (OpenBLAS):
  the distortion coefficients k1 and k2 differ by about 1e-12 between 1, 2 and 4 threads.
* OpenCV's ``matchTemplate`` on a whole frame (the stage calibration's ZNCC): the stage's
  scale and rotation differ in their tenth digit between one and two OpenCV threads (seed
  5 of ``paper-on-device``).

Everything after a calibration follows it, so without these a run's record depended on
the cores of the machine that ran it.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager

from threadpoolctl import threadpool_limits

LAPACK_THREADS = 2
OPENCV_MATCH_THREADS = 2


def blas_on_one_thread_by_default() -> None:
    """BLAS on one thread in this process and the processes that it starts, unless
    ``OPENBLAS_NUM_THREADS`` says otherwise (then nothing changes). The products on a run's
    path are small (a few hundred rows): a second thread gains no wall time, and its idle
    spinning took 13 to 18 % more CPU time in a DEP run, which side-by-side runs (a sweep, the
    tests) then lack. Records are the same bits at any count (``tests/test_determinism.py``
    compares runs on one and two); the calls whose bits follow it keep their own
    (:func:`fixed_lapack_threads`). The variable also holds for the libraries that load
    later, the limit for those that have."""
    if "OPENBLAS_NUM_THREADS" in os.environ:
        return
    os.environ["OPENBLAS_NUM_THREADS"] = "1"
    threadpool_limits(limits=1, user_api="blas")


def fixed_lapack_threads() -> threadpool_limits:
    """Within: every loaded BLAS and LAPACK (numpy's and OpenCV's) on LAPACK_THREADS threads."""
    return threadpool_limits(limits=LAPACK_THREADS, user_api="blas")


@contextmanager
def fixed_opencv_threads() -> Iterator[None]:
    """Within: OpenCV on OPENCV_MATCH_THREADS threads (its count before is restored after)."""
    import cv2  # here: the command line sets BLAS's threads without loading OpenCV

    before = cv2.getNumThreads()
    cv2.setNumThreads(OPENCV_MATCH_THREADS)
    try:
        yield
    finally:
        cv2.setNumThreads(before)
