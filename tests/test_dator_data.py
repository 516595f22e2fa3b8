"""DATOR data pipeline: PK sampling, augmentations, modality dropout, depth normalisation."""

from __future__ import annotations

import json
import shutil

import cv2
import numpy as np
import pytest

from simgen.errors import UserError
from simgen.export.reid_format import list_split
from simgen_dator.config import DataConfig, get_config
from simgen_dator.data import (
    _scale_jitter,
    augment_sample,
    draw_modality_keep,
    encode_depth,
    load_split,
    make_train_batch,
    normalize_depth,
    normalize_rgb,
    pk_epoch_batches,
    prepare_inputs,
    ray_step,
    sample_rng,
    shard_batch,
)
from simgen_dator.toyset import TOY_FOCAL_PX, make_toy_reid_set, toy_config


@pytest.fixture(scope="module")
def toy_root(tmp_path_factory):
    return make_toy_reid_set(tmp_path_factory.mktemp("toy_reid"))


def test_load_split_caches_resized_crops(toy_root):
    data = toy_config().data
    crops = load_split(toy_root, "bounding_box_train", data)
    assert crops.rgb.shape == (48, data.height, data.width, 3) and crops.rgb.dtype == np.uint8
    assert crops.depth.shape == (48, data.height, data.width) and crops.depth.dtype == np.uint16
    assert sorted(set(crops.pids.tolist())) == list(range(1, 9))
    metres = crops.depth_metres(np.arange(3))
    assert 0.5 < np.median(metres[metres > 0]) < 3.5


def test_load_split_errors(tmp_path):
    with pytest.raises(UserError, match="not a ReID set"):
        load_split(tmp_path, "bounding_box_train", DataConfig())
    (tmp_path / "bounding_box_train").mkdir()
    (tmp_path / "meta.json").write_text("{}")
    with pytest.raises(UserError, match="no crops in bounding_box_train"):
        load_split(tmp_path, "bounding_box_train", DataConfig())


def test_pk_batches_are_deterministic_and_well_formed():
    pids = np.repeat(np.arange(10), [1, 2, 3, 4, 5, 6, 7, 8, 9, 10])
    batches = pk_epoch_batches(pids, ids_per_batch=4, views_per_id=3, seed=7, epoch=2)
    again = pk_epoch_batches(pids, ids_per_batch=4, views_per_id=3, seed=7, epoch=2)
    other = pk_epoch_batches(pids, ids_per_batch=4, views_per_id=3, seed=7, epoch=3)
    assert len(batches) >= 3
    assert all(np.array_equal(a, b) for a, b in zip(batches, again, strict=True))
    assert not all(np.array_equal(a, b) for a, b in zip(batches, other, strict=False))
    for batch in batches:
        runs = pids[batch].reshape(4, 3)
        assert (runs == runs[:, :1]).all()  # K consecutive views of one identity
        assert len(set(runs[:, 0].tolist())) == 4  # P distinct identities
    # An identity with a single crop is sampled with replacement up to K.
    single = [b.reshape(4, 3) for b in batches if 0 in pids[b]]
    assert all((run == np.flatnonzero(pids == 0)[0]).all() for b in single for run in b
               if pids[run[0]] == 0)


def test_shard_batch_splits_whole_identities():
    batch = np.arange(16)  # 4 identities x 4 views
    shards = [shard_batch(batch, 4, rank, 2) for rank in range(2)]
    assert np.array_equal(np.concatenate(shards), batch)
    assert np.array_equal(shards[1], np.arange(8, 16))
    with pytest.raises(ValueError):
        shard_batch(batch, 4, 0, 3)


def test_modality_dropout_statistics():
    # The paper's names: p_rgb is the probability of (f_RGB, 0), colour only; p_depth of
    # (0, f_depth), depth only.
    p_rgb, p_depth, n = 0.2, 0.3, 20000
    rng = np.random.default_rng(0)
    draws = np.array([draw_modality_keep(rng, p_rgb, p_depth) for _ in range(n)])
    keep_rgb, keep_depth = draws[:, 0], draws[:, 1]
    assert (keep_rgb | keep_depth).all()  # never both zeroed
    assert abs((keep_rgb & ~keep_depth).mean() - p_rgb) < 0.015
    assert abs((~keep_rgb & keep_depth).mean() - p_depth) < 0.015


def test_modality_dropout_in_training_batches(toy_root):
    config = toy_config().replace(train={"p_rgb": 0.25, "p_depth": 0.25})
    crops = load_split(toy_root, "bounding_box_train", config.data)
    labels = crops.pids - 1
    indices = np.arange(len(crops))
    keep_rgb, keep_depth = [], []
    for step in range(12):
        batch = make_train_batch(crops, indices, indices, labels, data=config.data,
                                 train=config.train, seed=0, epoch=0, step=step)
        keep_rgb.append(batch.keep_rgb)
        keep_depth.append(batch.keep_depth)
    keep_rgb, keep_depth = np.concatenate(keep_rgb), np.concatenate(keep_depth)
    assert (keep_rgb | keep_depth).all()
    assert abs((~keep_rgb).mean() - 0.25) < 0.07  # 576 samples: 3.5 standard deviations
    assert abs((~keep_depth).mean() - 0.25) < 0.07


def _plain(**changes) -> DataConfig:
    values = dict(height=16, width=8, flip_p=0.0, pad=0, erase_p=0.0, brightness=0.0,
                  contrast=0.0, saturation=0.0, depth_noise_m=0.0, depth_holes_p=0.0)
    values.update(changes)
    return DataConfig(**values)


def _pattern():
    rgb = np.zeros((16, 8, 3), np.uint8)
    rgb[:, :3] = (200, 30, 30)
    depth = np.full((16, 8), 2.0, np.float32)
    depth[:, :3] = 1.5
    return rgb, depth


def test_flip_is_shared_by_both_modalities():
    rgb, depth = _pattern()
    plain_rgb, plain_depth = augment_sample(rgb, depth, _plain(), np.random.default_rng(0))
    assert np.allclose(plain_rgb, normalize_rgb(rgb / 255.0, _plain()))
    assert np.allclose(plain_depth[0], normalize_depth(depth, _plain()))
    flip_rgb, flip_depth = augment_sample(rgb, depth, _plain(flip_p=1.0), np.random.default_rng(0))
    assert np.allclose(flip_rgb, plain_rgb[:, :, ::-1])
    assert np.allclose(flip_depth, plain_depth[:, :, ::-1])


def test_colour_jitter_leaves_depth_and_depth_noise_leaves_colour():
    rgb, depth = _pattern()
    plain_rgb, plain_depth = augment_sample(rgb, depth, _plain(), np.random.default_rng(0))
    jit_rgb, jit_depth = augment_sample(rgb, depth, _plain(brightness=0.5, contrast=0.5),
                                        np.random.default_rng(1))
    assert not np.allclose(jit_rgb, plain_rgb) and np.allclose(jit_depth, plain_depth)
    noisy_rgb, noisy_depth = augment_sample(
        rgb, depth, _plain(depth_noise_m=0.05, depth_holes_p=1.0), np.random.default_rng(1)
    )
    assert np.allclose(noisy_rgb, plain_rgb) and not np.allclose(noisy_depth, plain_depth)


def test_lighting_augmentation_changes_colour_only():
    rgb, depth = _pattern()
    plain_rgb, plain_depth = augment_sample(rgb, depth, _plain(), np.random.default_rng(0))
    for changes in ({"channel_gain": 0.3}, {"gamma": 0.4}):
        lit_rgb, lit_depth = augment_sample(rgb, depth, _plain(**changes), np.random.default_rng(1))
        assert not np.allclose(lit_rgb, plain_rgb) and np.allclose(lit_depth, plain_depth)
        assert np.isfinite(lit_rgb).all()
    with pytest.raises(UserError, match=r"^data.channel_gain: 1.0 must be below 1$"):
        get_config("tiny").replace(data={"channel_gain": 1.0})
    with pytest.raises(UserError, match=r"^data.gamma: -0.1 is outside \[0.0, 1.0\]$"):
        get_config("tiny").replace(data={"gamma": -0.1})


def test_crop_colour_normalisation_cancels_the_light():
    rgb = np.random.default_rng(0).uniform(0.1, 0.6, size=(2, 16, 8, 3)).astype(np.float32)
    dimmer, tinted = rgb * 0.5, rgb * np.array([1.1, 1.0, 0.8], np.float32)
    imagenet = _plain()
    mean, std = np.array(imagenet.rgb_mean), np.array(imagenet.rgb_std)
    assert np.allclose(normalize_rgb(rgb, imagenet), np.moveaxis((rgb - mean) / std, -1, -3),
                       atol=1e-6)
    exposure, grey_world = _plain(rgb_norm="exposure"), _plain(rgb_norm="grey_world")
    assert np.allclose(normalize_rgb(dimmer, exposure), normalize_rgb(rgb, exposure), atol=1e-5)
    assert not np.allclose(normalize_rgb(tinted, exposure), normalize_rgb(rgb, exposure))
    assert np.allclose(normalize_rgb(tinted, grey_world), normalize_rgb(rgb, grey_world),
                       atol=1e-5)
    # Per crop: each crop of a batch gets its own factors, as it would alone.
    assert np.allclose(normalize_rgb(rgb, grey_world)[1], normalize_rgb(rgb[1], grey_world))
    with pytest.raises(UserError, match=r"^data.rgb_norm: unknown colour normalisation 'lab'"):
        get_config("tiny").replace(data={"rgb_norm": "lab"})


def test_training_augmentation_is_applied_and_reproducible(toy_root):
    config = toy_config()
    crops = load_split(toy_root, "bounding_box_train", config.data)
    labels = crops.pids - 1
    indices = np.arange(8)

    def batch(step, seed=0):
        return make_train_batch(crops, indices, indices, labels, data=config.data,
                                train=config.train, seed=seed, epoch=0, step=step)

    a, b, c = batch(0), batch(0), batch(1)
    assert np.array_equal(a.rgb, b.rgb) and np.array_equal(a.depth, b.depth)
    assert not np.allclose(a.rgb, c.rgb)
    plain_rgb, _ = prepare_inputs(list(crops.rgb[indices]), list(crops.depth_metres(indices)),
                                  config.data, focal_px=TOY_FOCAL_PX)
    assert not np.allclose(a.rgb, plain_rgb)
    assert a.rgb.dtype == np.float32 and a.rgb.shape == (8, 3, config.data.height,
                                                         config.data.width)
    assert a.depth.shape == (8, config.data.depth_channels, config.data.height, config.data.width)
    assert np.array_equal(a.labels, labels[indices])
    assert sample_rng(0, 1, 2, 3).random() == sample_rng(0, 1, 2, 3).random()


def test_depth_normalisation_is_per_crop_median_and_scale():
    data = DataConfig(depth_scale_m=0.5, depth_clip=4.0)
    depth = np.array([[0.0, 1.0, 1.5], [2.0, 2.5, 9.0]], np.float32)
    out = normalize_depth(depth, data)
    assert out[0, 0] == 0.0  # no reading
    assert np.allclose(out[0, 1:], [(1.0 - 2.0) / 0.5, (1.5 - 2.0) / 0.5])
    assert out[1, 2] == 4.0  # clipped
    shifted = normalize_depth(np.where(depth > 0, depth + 3.0, 0), data)
    assert np.allclose(out[:, :2], shifted[:, :2])  # distance to the camera is removed
    assert not normalize_depth(np.zeros((4, 4), np.float32), data).any()


def test_xyz_depth_encoding_is_metric_geometry():
    # A wall 2 m away seen in a 200 x 100 px crop by a camera with fx = fy = 500 px: the crop
    # spans 200 * 2 / 500 = 0.8 m across and 0.4 m down, whatever size the input is.
    data = _plain(depth_encoding="xyz", depth_scale_m=0.5, height=16, width=8)
    step = ray_step(100, 200, (500.0, 500.0), data)
    assert np.allclose(step, (100 / (8 * 500), 200 / (16 * 500)))
    depth = np.full((16, 8), 2.0, np.float32)
    depth[0, 0] = 0.0  # no reading
    out = encode_depth(depth, data, step)
    assert out.shape == (3, 16, 8)
    x_m, y_m = out[0] * 0.5, out[1] * 0.5
    assert np.isclose(x_m[5, -1] - x_m[5, 0], 0.4 * 7 / 8)  # outer pixel centres, metres
    assert np.isclose(y_m[-1, 3] - y_m[0, 3], 0.8 * 15 / 16)
    assert np.isclose(x_m[5, 3], -x_m[5, 4])  # centred on the crop's middle
    assert np.allclose(out[2][depth > 0], 0.0)  # a flat wall: every pixel at the median
    assert (out[:, 0, 0] == 0).all()
    assert np.allclose(out[2], normalize_depth(depth, data))
    # twice as far, half the pixels: the same metres
    assert np.allclose(encode_depth(depth * 2, data, ray_step(50, 100, (500.0, 500.0), data))[:2],
                       out[:2])
    with pytest.raises(UserError, match="needs the crop's focal length"):
        encode_depth(depth, data)


def test_xyz_flip_mirrors_the_lateral_channel():
    rgb, depth = _pattern()
    data = _plain(depth_encoding="xyz")
    step = (0.004, 0.004)
    _, plain = augment_sample(rgb, depth, data, np.random.default_rng(0), step)
    _, flipped = augment_sample(rgb, depth, _plain(depth_encoding="xyz", flip_p=1.0),
                                np.random.default_rng(0), step)
    assert plain.shape == (3, 16, 8)
    assert np.allclose(flipped[0], -plain[0][:, ::-1])  # X changes sign with the mirror image
    assert np.allclose(flipped[1:], plain[1:, :, ::-1])


def _marker_crop(height=32, width=16, depth_m=2.0):
    """A red bar in columns 6-9 in front of a grey wall 1 m behind it."""
    rgb = np.full((height, width, 3), 120, np.uint8)
    rgb[:, 6:10] = (220, 20, 20)
    depth = np.full((height, width), depth_m + 1.0, np.float32)
    depth[:, 6:10] = depth_m
    return rgb, depth


def test_scale_jitter_zooms_both_modalities_and_keeps_metres():
    rgb, depth = _marker_crop()
    rgb01 = rgb.astype(np.float32) / 255.0
    step = (0.01, 0.01)  # per input pixel and metre of depth: the bar is 4 * 0.01 * 2 = 0.08 m
    data = _plain(height=32, width=16, scale=0.4)
    widths = set()
    for seed in range(8):
        out_rgb, out_depth, out_step = _scale_jitter(rgb01, depth, step, data,
                                                     np.random.default_rng(seed))
        assert out_rgb.shape == (32, 16, 3) and out_depth.shape == (32, 16)
        red, near = out_rgb[16, :, 0] > 0.7, out_depth[16] == 2.0
        # Colour and depth share the zoom (linear and nearest resampling differ at an edge).
        assert np.abs(np.flatnonzero(red)[[0, -1]] - np.flatnonzero(near)[[0, -1]]).max() <= 1
        width_m = red.sum() * out_step[0] * 2.0
        assert abs(width_m - 0.08) <= out_step[0] * 2.0 + 1e-9  # within one pixel
        widths.add(int(red.sum()))
    assert len(widths) > 1  # the bar's width in pixels changed from draw to draw
    assert _scale_jitter(rgb01, depth, None, data, np.random.default_rng(0))[2] is None


def test_resolution_jitter_blurs_colour_and_keeps_depth_values():
    rgb01 = np.zeros((32, 16, 3), np.float32)
    rgb01[::2] = 1.0  # one-pixel stripes: detail a far object's crop does not have
    depth = np.where(np.arange(32)[:, None] % 2 == 0, 1.0, 3.0).astype(np.float32) * np.ones(
        (1, 16), np.float32)
    data = _plain(height=32, width=16, resolution=4.0)
    outs = [_scale_jitter(rgb01, depth, None, data, np.random.default_rng(seed))
            for seed in range(8)]
    contrast = [np.abs(np.diff(r[..., 0], axis=0)).mean() for r, _, _ in outs]
    assert min(contrast) < 0.5 and max(contrast) == 1.0  # some blurred, some (p = 0.5) not
    for _, d, _ in outs:  # nearest-neighbour resampling: no depth between the stripes
        assert set(np.unique(d)) <= {1.0, 3.0}
    with pytest.raises(UserError, match=r"^data.resolution: 0.5 is outside \[1.0, 16.0\]$"):
        get_config("tiny").replace(data={"resolution": 0.5})


def test_xyz_ray_steps_come_from_meta_cameras(toy_root, tmp_path):
    data = toy_config().replace(data={"depth_encoding": "xyz"}).data
    crops = load_split(toy_root, "query", data)
    assert crops.ray_steps is not None and crops.ray_steps.shape == (len(crops), 2)
    records = list_split(toy_root, "query")
    width = cv2.imread(str(records[0].rgb_path)).shape[1]
    assert np.isclose(crops.ray_steps[0, 0], width / (data.width * TOY_FOCAL_PX))
    # a set without intrinsics (exported before they were recorded): a one-line error
    for split in ("query",):
        shutil.copytree(toy_root / split, tmp_path / split)
    meta = json.loads((toy_root / "meta.json").read_text())
    del meta["sources"]
    (tmp_path / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(UserError, match="no camera intrinsics in meta.json"):
        load_split(tmp_path, "query", data)
    relative = toy_config().replace(data={"depth_encoding": "relative"}).data
    assert load_split(tmp_path, "query", relative).ray_steps is None
    meta["sources"] = [{"scene": 0, "cameras": {"seq_01": {"fx": 300.0}}}]  # no fy
    (tmp_path / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(UserError, match="malformed camera entry 'seq_01' in meta.json"):
        load_split(tmp_path, "query", data)
    meta["sources"] = [{"scene": 0, "cameras": {"seq_07": {"fx": 300.0, "fy": 300.0}}}]
    (tmp_path / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(UserError, match="no camera for scene 0 sequence 1"):
        load_split(tmp_path, "query", data)


def test_prepare_inputs_needs_focal_for_xyz():
    data = _plain(depth_encoding="xyz")
    rgb, depth = _pattern()
    with pytest.raises(UserError, match="pass focal_px"):
        prepare_inputs([rgb], [depth], data)
    with pytest.raises(UserError, match="focal_px must be"):
        prepare_inputs([rgb], [depth], data, focal_px=[(500.0, 500.0)] * 2)
    _, one = prepare_inputs([rgb], [depth], data, focal_px=500.0)
    _, pair = prepare_inputs([rgb], [depth], data, focal_px=[(500.0, 500.0)])
    assert one.shape == (1, 3, 16, 8) and np.array_equal(one, pair)
    assert np.allclose(one[0], encode_depth(depth, data, ray_step(8, 16, (500.0, 500.0), data)))
    _, relative = prepare_inputs([rgb], [depth], _plain())
    assert relative.shape == (1, 1, 16, 8)
