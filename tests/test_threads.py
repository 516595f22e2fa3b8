"""simgen.threads: the native libraries' thread counts, set for a block and given back."""

import pytest

from simgen.threads import opencv_threads, single_thread_blas


def test_opencv_threads_are_set_inside_and_restored_after():
    import cv2

    before = cv2.getNumThreads()
    with opencv_threads(1):
        assert cv2.getNumThreads() == 1
    assert cv2.getNumThreads() == before
    with pytest.raises(RuntimeError), opencv_threads(1):
        raise RuntimeError("inside")
    assert cv2.getNumThreads() == before


def test_single_thread_blas_sets_every_openblas_to_one_thread_and_gives_them_back():
    import scipy.linalg  # noqa: F401 - loads scipy's OpenBLAS beside numpy's
    from threadpoolctl import threadpool_info

    def blas_threads():
        return [lib["num_threads"] for lib in threadpool_info() if lib["user_api"] == "blas"]

    before = blas_threads()
    assert before
    with single_thread_blas():
        assert blas_threads() == [1] * len(before)
    assert blas_threads() == before
