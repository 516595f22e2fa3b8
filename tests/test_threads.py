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


def _library_threads() -> tuple[list[int], int]:
    import cv2
    from threadpoolctl import threadpool_info

    return ([lib["num_threads"] for lib in threadpool_info() if lib["user_api"] == "blas"],
            cv2.getNumThreads())


@pytest.mark.parametrize("sensor", [None, "kinect_v1"])
def test_an_ideal_build_sets_up_and_renders_on_one_library_thread(tmp_path, monkeypatch, sensor):
    """Ideal frames: OpenBLAS and OpenCV on one thread from the renderer's set-up to the last
    frame, given back after; a sensor stage keeps the threads it had."""
    import cv2

    import simgen.pipeline.build as build_mod
    from simgen.api import with_sensor
    from simgen.config import BuildOptions, load_preset

    seen = []
    real = build_mod.make_renderer

    def recording(scene, camera, antialias=None, **kwargs):
        seen.append(("set-up", _library_threads()))
        renderer = real(scene, camera, antialias, **kwargs)
        render = renderer.render

        def render_and_record(pose, lighting, **kwargs):
            seen.append(("frame", _library_threads()))
            return render(pose, lighting, **kwargs)

        renderer.render = render_and_record
        return renderer

    monkeypatch.setattr(build_mod, "make_renderer", recording)
    cv2.setNumThreads(2)
    before = _library_threads()
    opts = BuildOptions(rooms=1, seed=2, sequences=1, frames=3, width=64, height=48, workers=1)
    build_mod.build(with_sensor(load_preset("default"), sensor), opts, tmp_path / "scene",
                    progress=False, log=lambda s: None, second_process=False)
    assert [kind for kind, _ in seen] == ["set-up", "frame", "frame", "frame"]
    ideal = sensor is None
    for _, (blas, opencv) in seen:
        assert (blas == [1] * len(before[0]) and opencv == 1) == ideal
    assert _library_threads() == before
