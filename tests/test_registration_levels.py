"""Registration features: the coarse ICP level reuses the feature level's cloud exactly."""

import itertools
from dataclasses import replace

import numpy as np
import pytest

from simgen_eval.cloud import voxel_down
from simgen_eval.registration import RegistrationConfig, _normals, prepare_object


def _box_cloud(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Points on the faces of a 0.6 x 0.4 x 0.5 m box, with colours."""
    faces = []
    size = np.array([0.6, 0.4, 0.5])
    for axis in range(3):
        for side in (0.0, 1.0):
            p = rng.random((1500, 3)) * size
            p[:, axis] = side * size[axis]
            faces.append(p)
    points = np.concatenate(faces) + np.array([1.0, 2.0, 0.3])
    return points, rng.random((len(points), 3)).astype(np.float32)


def test_feature_level_is_the_coarse_icp_level():
    points, colors = _box_cloud(np.random.default_rng(0))
    cfg = RegistrationConfig()
    assert cfg.icp_voxels[0] == cfg.feature_voxel
    for viewpoint in (None, np.zeros(3)):
        prepared = prepare_object(points, colors, cfg, viewpoint=viewpoint)
        for k, voxel in enumerate(cfg.icp_voxels):  # what each level is, computed afresh
            p, c = voxel_down(points, colors, voxel)
            n = _normals(p, cfg.normal_radius_factor * voxel, viewpoint)
            got = prepared.levels[k]
            assert np.array_equal(got[0], p) and np.array_equal(got[1], c)
            assert np.array_equal(got[2], n)
        assert np.array_equal(prepared.points, prepared.levels[0][0])
        assert len(prepared.levels[1][0]) > len(prepared.levels[0][0])  # the denser level
        # normals point away from the box centre (memory) or towards the camera (detection)
        ref = (prepared.points - points.mean(0)) if viewpoint is None else -prepared.points
        assert np.mean((prepared.normals * ref).sum(1) > 0) > 0.99


def test_sparse_preparation_then_densify_equals_dense():
    from simgen_eval.registration import coarse_align, densify, refine

    points, colors = _box_cloud(np.random.default_rng(1))
    cfg = RegistrationConfig()
    dense = prepare_object(points, colors, cfg, viewpoint=np.zeros(3))
    sparse = prepare_object(points, colors, cfg, viewpoint=np.zeros(3), dense=False)
    assert dense.dense and not sparse.dense
    assert sparse.levels[0] is not None and all(lv is None for lv in sparse.levels[1:])
    assert np.array_equal(sparse.fpfh, dense.fpfh)
    full = densify(sparse, points, colors, cfg, viewpoint=np.zeros(3))
    assert full.dense and densify(full, points, colors, cfg) is full
    for got, want in zip(full.levels, dense.levels, strict=True):
        assert all(np.array_equal(g, w) for g, w in zip(got, want, strict=True))
    memory = prepare_object(points, colors, cfg)
    coarse = coarse_align([sparse], [memory], cfg, init=np.eye(4))  # the first level suffices
    with pytest.raises(ValueError, match="densify"):
        refine([sparse], [memory], coarse, cfg)
    assert refine([full], [memory], coarse, cfg).fitness > 0.9


@pytest.mark.parametrize("before", [None, "3"])
def test_open3d_threads_sets_the_variable_for_the_block_only(monkeypatch, before):
    import os

    from simgen_eval.registration import open3d_threads

    if before is None:
        monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    else:
        monkeypatch.setenv("OMP_NUM_THREADS", before)
    with open3d_threads(1):
        assert os.environ["OMP_NUM_THREADS"] == "1"
        points, colors = _box_cloud(np.random.default_rng(2))
        inside = prepare_object(points, colors, RegistrationConfig(threads=None))
    assert os.environ.get("OMP_NUM_THREADS") == before
    with open3d_threads(None):
        assert os.environ.get("OMP_NUM_THREADS") == before
    outside = prepare_object(points, colors, RegistrationConfig(threads=None))
    assert np.array_equal(inside.fpfh, outside.fpfh)  # one thread or two: the same features
    assert np.array_equal(inside.normals, outside.normals)


def _shifted(transform_x: float) -> np.ndarray:
    t = np.eye(4)
    t[0, 3] = transform_x
    return t


def test_icp_starts_only_from_poses_that_overlap_the_memory_enough():
    from dataclasses import replace

    from simgen_eval.registration import coarse_align, refine

    points, colors = _box_cloud(np.random.default_rng(2))
    cfg = RegistrationConfig()
    assert cfg.icp_min_overlap == 0.2
    detected = prepare_object(points, colors, cfg, viewpoint=np.zeros(3))
    memory = prepare_object(points, colors, cfg)
    near = coarse_align([detected], [memory], cfg, init=_shifted(0.03))
    # 0.65 m along the 0.6 m side: one face lies on the far face (0.17 of the points), which
    # the former minimum (0.05) would have refined
    far = coarse_align([detected], [memory], cfg, init=_shifted(0.65))
    assert near.overlap > 0.9 and 0.05 < far.overlap < cfg.icp_min_overlap
    refined = refine([detected], [memory], near, cfg)  # ICP pulls the 3 cm offset back
    assert abs(refined.transform[0, 3]) < 0.01 and refined.fitness > 0.9
    kept = refine([detected], [memory], far, cfg)  # too far off: the coarse pose, evaluated
    assert np.array_equal(kept.transform, far.transform)
    moved = refine([detected], [memory], far, replace(cfg, icp_min_overlap=0.0))
    assert not np.array_equal(moved.transform, far.transform)


def test_ransac_runs_one_stage_of_ten_thousand_iterations_by_default(monkeypatch):
    import open3d as o3d

    from simgen_eval.registration import coarse_align

    reg = o3d.pipelines.registration
    asked = []
    for name in ("registration_ransac_based_on_correspondence",
                 "registration_ransac_based_on_feature_matching"):
        def recording(*args, real=getattr(reg, name)):
            asked.append(args[-1].max_iteration)
            return real(*args)

        monkeypatch.setattr(reg, name, recording)
    rng = np.random.default_rng(3)
    points, colors = _box_cloud(rng)
    cfg = RegistrationConfig()
    detected = prepare_object(points, colors, cfg, viewpoint=np.zeros(3), dense=False)
    box = prepare_object(points, colors, cfg)
    noise = prepare_object(rng.random((3000, 3)) * 2.0, colors[:3000], cfg)  # no box at all
    for memory, per_pair in itertools.product((box, noise), (True, False)):
        asked.clear()
        coarse_align([detected], [memory], replace(cfg, match_per_pair=per_pair), seed=1)
        assert asked == [10_000]
