"""Registration features: the coarse ICP level reuses the feature level's cloud exactly."""

import numpy as np
import pytest

from eval.cloud import voxel_down
from eval.registration import RegistrationConfig, _normals, prepare_object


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
    from eval.registration import coarse_align, densify, refine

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

    from eval.registration import open3d_threads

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
