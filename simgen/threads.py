"""Thread counts of the native libraries beside ours (OpenBLAS, OpenCV), set for a block of work
and given back after.

Both libraries keep worker threads that spin-wait after each call for the next one. Where the
calls are small (generation's matrix products, one colour conversion a frame, a query's
back-projection and embedding distances) the second thread does almost no work but keeps a core
busy, and on a 2-core machine that core is the one the rest of the work needs."""

from __future__ import annotations

import os
from contextlib import contextmanager


def single_thread_blas():
    """A context in which numpy's and scipy's OpenBLAS run on one thread (threadpoolctl)."""
    from threadpoolctl import threadpool_limits

    return threadpool_limits(limits=1, user_api="blas")


@contextmanager
def opencv_threads(n: int):
    """OpenCV's thread count for the calls inside (restored after, also on an exception)."""
    import cv2

    before = cv2.getNumThreads()
    cv2.setNumThreads(n)
    try:
        yield
    finally:
        cv2.setNumThreads(before)


@contextmanager
def one_library_thread():
    """OpenBLAS and OpenCV both on one thread inside (single_thread_blas, opencv_threads(1)):
    for work made of many small calls to both."""
    with single_thread_blas(), opencv_threads(1):
        yield


def available_cpus() -> int:
    """The CPUs this process may run on (its affinity mask where the platform has one)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1
