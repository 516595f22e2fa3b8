"""Registration's feature matching per pair and its per-point loops on two threads: the same
nearest features and the same features as the stacked search on one thread."""

import os
from dataclasses import replace

import numpy as np
import pytest

from simgen.errors import UserError
from simgen.options import check_options
from simgen_eval.registration import (
    PairMatches,
    RegistrationConfig,
    _stack_features,
    coarse_align,
    feature_loops,
    open3d_threads,
    prepare_object,
    stacked_matches,
)


def _object(rng: np.random.Generator, n: int, shift) -> tuple[np.ndarray, np.ndarray]:
    """A random lumpy cloud (a noisy ellipsoid shell) and its colours."""
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    points = d * np.array([0.3, 0.2, 0.25]) * (1 + 0.15 * rng.random((n, 1))) + shift
    return points, rng.random((n, 3)).astype(np.float32)


# camera -> world of the detections in _pairs: a turn of 0.4 rad about z and a shift
POSE = np.array([[np.cos(0.4), -np.sin(0.4), 0, 0.5], [np.sin(0.4), np.cos(0.4), 0, -0.3],
                 [0, 0, 1, 0.2], [0, 0, 0, 1]])


def _pairs(cfg: RegistrationConfig, n_pairs: int, seed: int = 0):
    """Memory objects (world) and their detections (2/3 of each, noisy, in the camera frame
    of POSE), spread out of line so that no symmetry of the whole aligns them."""
    rng = np.random.default_rng(seed)
    detected, memory = [], []
    to_camera = np.linalg.inv(POSE)
    for k in range(n_pairs):
        pts, col = _object(rng, 2500, np.array([k * 1.5, 0.6 * k * k, 1.0 + 0.3 * k]))
        pts = pts * (1 + 0.3 * k)  # each object its own size
        memory.append(prepare_object(pts, col, cfg))
        seen = pts[: len(pts) * 2 // 3] + rng.normal(scale=0.004, size=(len(pts) * 2 // 3, 3))
        seen = seen @ to_camera[:3, :3].T + to_camera[:3, 3]
        detected.append(prepare_object(seen, col[: len(seen)], cfg, viewpoint=np.zeros(3),
                                       dense=False))
    return detected, memory


def _feature_distances(rows: np.ndarray, src, dst) -> np.ndarray:
    s, d = np.asarray(src.data).T, np.asarray(dst.data).T
    return ((s[rows[:, 0]] - d[rows[:, 1]]) ** 2).sum(axis=1)


@pytest.mark.parametrize("n_pairs", [1, 2, 3, 5])
def test_per_pair_matches_are_the_stacked_searchs_nearest_features(n_pairs):
    import open3d as o3d

    cfg = RegistrationConfig()
    detected, memory = _pairs(cfg, n_pairs)
    ours = stacked_matches(detected, memory, PairMatches())
    src, src_f = _stack_features(detected)
    dst, dst_f = _stack_features(memory)
    theirs = np.asarray(o3d.pipelines.registration.correspondences_from_features(
        src_f, dst_f, False))
    assert ours.shape == theirs.shape == (len(src.points), 2)
    assert np.array_equal(ours[:, 0], theirs[:, 0])  # every detected point, in order
    # each match is a nearest feature of the stacked search: exactly as near as its choice
    # (ties between equal features may be broken otherwise), and always in its own pair
    assert np.array_equal(_feature_distances(ours, src_f, dst_f),
                          _feature_distances(theirs, src_f, dst_f))
    det_pair = np.repeat(np.arange(n_pairs), [len(o.points) for o in detected])
    mem_pair = np.repeat(np.arange(n_pairs), [len(o.points) for o in memory])
    assert np.array_equal(det_pair[ours[:, 0]], mem_pair[ours[:, 1]])
    assert (ours[:, 1] == theirs[:, 1]).mean() > 0.95


def test_a_pair_is_searched_once_per_matches_object(monkeypatch):
    import open3d as o3d

    reg = o3d.pipelines.registration
    searched = []
    real = reg.correspondences_from_features

    def counting(*args):
        searched.append(1)
        return real(*args)

    monkeypatch.setattr(reg, "correspondences_from_features", counting)
    cfg = RegistrationConfig()
    detected, memory = _pairs(cfg, 3)
    matches = PairMatches()
    first = stacked_matches(detected, memory, matches)
    assert len(searched) == 3
    # another assignment sharing two of the pairs: only the new pair is searched
    again = stacked_matches(detected[:2] + [detected[2]], memory[:2] + [memory[0]], matches)
    assert len(searched) == 4
    assert np.array_equal(again[: len(first) - len(detected[2].points)],
                          first[: len(first) - len(detected[2].points)])


def test_coarse_align_finds_the_pose_from_either_matching_path():
    cfg = RegistrationConfig()
    detected, memory = _pairs(cfg, 3, seed=2)
    for per_pair in (True, False):
        coarse = coarse_align(detected, memory, replace(cfg, match_per_pair=per_pair), seed=0)
        assert np.allclose(coarse.transform, POSE, atol=0.05)  # the detections' pose
        assert coarse.overlap > 0.9


def _omp_max_threads() -> int:
    import ctypes

    return ctypes.CDLL("libgomp.so.1").omp_get_max_threads()


@pytest.mark.parametrize("cpus, expected", [(1, "1"), (2, "2"), (8, "2")])
def test_feature_loops_use_feature_threads_up_to_the_cpus_and_give_them_back(monkeypatch, cpus,
                                                                               expected):
    import simgen.threads

    monkeypatch.setattr(simgen.threads, "available_cpus", lambda: cpus)
    cfg = RegistrationConfig()
    with open3d_threads(cfg.threads):
        with feature_loops(cfg):
            assert os.environ["OMP_NUM_THREADS"] == expected
            assert _omp_max_threads() == int(expected)
        assert os.environ["OMP_NUM_THREADS"] == "1"  # RANSAC and ICP: one thread again
        assert _omp_max_threads() == 1
    before = os.environ.get("OMP_NUM_THREADS")
    with feature_loops(replace(cfg, threads=None)):  # None: left as it is
        assert os.environ.get("OMP_NUM_THREADS") == before


def test_features_are_the_same_to_the_bit_on_one_or_two_threads(monkeypatch):
    import simgen.threads

    monkeypatch.setattr(simgen.threads, "available_cpus", lambda: 2)
    points, colors = _object(np.random.default_rng(4), 6000, np.zeros(3))
    one, two = (prepare_object(points, colors, RegistrationConfig(feature_threads=n),
                               viewpoint=np.zeros(3)) for n in (1, 2))
    assert np.array_equal(one.fpfh, two.fpfh) and np.array_equal(one.normals, two.normals)
    for a, b in zip(one.levels, two.levels, strict=True):
        assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))


def test_feature_threads_must_be_at_least_one():
    with pytest.raises(UserError, match=r"^feature_threads: 0 is outside \[1, inf\]$"):
        check_options(RegistrationConfig(feature_threads=0))
