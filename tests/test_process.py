"""posekit.process and the worker set-up: the allocator keeps freed arrays, one thread per pool."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import pytest

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt")

FAULTS = textwrap.dedent(
    """
    import json, resource, sys
    import numpy as np
    if sys.argv[1] == "tuned":
        from posekit.process import keep_freed_memory
        assert keep_freed_memory()
    def faults():
        return resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    np.ones(1 << 20)  # warm numpy's own allocations
    before = faults()
    for _ in range(50):  # a frame's temporaries: a few image-sized arrays, freed together
        arrays = [np.ones(1 << 19) for _ in range(4)]  # 4 MiB each
        del arrays
    print(json.dumps(faults() - before))
    """
)


def _faults(mode: str) -> int:
    out = subprocess.run([sys.executable, "-c", FAULTS, mode], capture_output=True, text=True, check=True)
    return int(json.loads(out.stdout))


def test_keep_freed_memory_stops_refaulting_freed_arrays() -> None:
    default, tuned = _faults("default"), _faults("tuned")
    assert default > 50 * 1000  # glibc trims the freed heap top, so each round faults its pages in again
    assert tuned < default / 10


def test_tune_worker_process_pins_blas_and_opencv() -> None:
    code = textwrap.dedent(
        """
        import json
        import numpy as np, cv2
        from threadpoolctl import threadpool_info
        from posekit.worker import tune_worker_process
        tune_worker_process()
        blas = [p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"]
        print(json.dumps({"blas": blas, "cv2": cv2.getNumThreads()}))
        """
    )
    out = json.loads(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout)
    assert out["blas"] and set(out["blas"]) == {1}
    assert out["cv2"] == 1


def test_opencv_threads_sets_and_restores_the_pool() -> None:
    cv2 = pytest.importorskip("cv2")
    from posekit.process import opencv_threads

    before = cv2.getNumThreads()
    cv2.setNumThreads(2)
    try:
        with opencv_threads(1):
            assert cv2.getNumThreads() == 1
        assert cv2.getNumThreads() == 2
    finally:
        cv2.setNumThreads(before)
