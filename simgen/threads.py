"""Thread counts of the native libraries beside ours (OpenBLAS, OpenCV), set for a block of work
and given back after.

Both libraries keep worker threads that spin-wait after each call for the next one. Where the
calls are small (generation's matrix products, one colour conversion a frame, a query's
back-projection and embedding distances) the second thread does almost no work but keeps a core
busy, and on a 2-core machine that core is the one the rest of the work needs."""

from __future__ import annotations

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
