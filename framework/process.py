"""Process-wide settings that make posekit's per-frame work cheaper: glibc's allocator, OpenCV's pool.

Called by the CLI at start and by every bench worker (:func:`posekit.worker.tune_worker_process`);
a program that runs pipelines in its own process can call :func:`keep_freed_memory` itself.
"""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Iterator

__all__ = ["keep_freed_memory", "opencv_threads"]

#: glibc ``mallopt`` parameters: the size from which a block gets its own mmap, and the free heap
#: top kept before it is given back to the kernel.
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3


def keep_freed_memory(*, mmap_threshold_bytes: int = 32 << 20, trim_threshold_bytes: int = 256 << 20) -> bool:
    """Let glibc's allocator reuse freed frame-sized arrays instead of returning them to the kernel.

    By default a block above 128 KiB is mmapped and unmapped on free, so every image-sized
    temporary of every frame page-faults its memory in again: 4 100 faults and 8 ms of a 35 ms
    ``depth_clusters`` frame here. With these thresholds (glibc's largest dynamic mmap threshold,
    and a quarter GiB of free heap kept) the faults drop to ~50 per frame. Returns whether the
    allocator took the setting (False off glibc, where it does nothing).
    """
    if not sys.platform.startswith("linux"):
        return False
    import ctypes

    mallopt = getattr(ctypes.CDLL(None), "mallopt", None)
    if mallopt is None:
        return False
    return bool(mallopt(_M_MMAP_THRESHOLD, mmap_threshold_bytes)) and bool(
        mallopt(_M_TRIM_THRESHOLD, trim_threshold_bytes)
    )


@contextlib.contextmanager
def opencv_threads(n: int) -> Iterator[None]:
    """OpenCV's thread pool at ``n`` threads inside the block, restored after it.

    For work that is parallel already (a renderer with a writer thread, worker processes), where
    OpenCV's pool only adds CPU: 9 ms of a 121 ms synthetic frame here (median of 3 interleaved runs).
    """
    import cv2

    before = cv2.getNumThreads()
    cv2.setNumThreads(n)
    try:
        yield
    finally:
        cv2.setNumThreads(before)
