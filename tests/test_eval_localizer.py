"""Perception, embedders, memory consolidation, registration and the localizer on ray-cast boxes."""

import dataclasses

import numpy as np
import pytest

from simgen.errors import UserError
from simgen.export.reid import ReidExportConfig
from simgen.export.reid_crops import CROP_MARGIN
from simgen.geometry import transform_points
from simgen.io.dataset import CameraModel
from simgen.options import check_options
from simgen_eval.cloud import aabb_iou_matrix
from simgen_eval.embedders import KNOWN, make_embedder
from simgen_eval.localizer import (
    Candidate,
    LocalizerConfig,
    enumerate_candidates,
    localize,
    select_candidates,
)
from simgen_eval.memory import MemoryConfig, MemoryObject, consolidate, object_from_observation
from simgen_eval.perception import PerceptionNoise, extract_objects
from simgen_eval.pose_metrics import pose_errors
from simgen_eval.registration import RegistrationConfig, prepare_object, register
from simgen_eval.synthetic import default_boxes, orbit_poses, render_boxes

CAM = CameraModel.from_fov(240, 180, 70.0)


@pytest.fixture(scope="module")
def scene():
    """Map observations (world) from 10 orbit views, and one query view (camera frame)."""
    boxes = default_boxes()
    map_obs = []
    for i, pose in enumerate(orbit_poses(10)):
        map_obs += extract_objects(*render_boxes(boxes, CAM, pose), CAM.k, pose, frame=i)
    q_pose = orbit_poses(1, radius=3.6, height=1.3, phase=0.45)[0]
    query = extract_objects(*render_boxes(boxes, CAM, q_pose), CAM.k, None, frame=100)
    return boxes, map_obs, q_pose, query


def _memory(map_obs, embedder="oracle"):
    from simgen_eval.memory import Memory

    emb = make_embedder(embedder).embed(map_obs)
    objs = [object_from_observation(o, e, 0.01) for o, e in zip(map_obs, emb, strict=True)]
    return Memory(consolidate(objs), MemoryConfig())


# ---------------------------------------------------------------- perception


def test_observations_are_consistent_with_the_pose(scene):
    boxes, _, q_pose, query = scene
    rgb, depth, inst = render_boxes(boxes, CAM, q_pose)
    world = extract_objects(rgb, depth, inst, CAM.k, q_pose)
    assert [o.instance_id for o in query] == sorted(o.instance_id for o in query)
    assert 0 not in [o.instance_id for o in query]
    for oc, ow in zip(query, world, strict=True):
        assert np.allclose(transform_points(q_pose, oc.points), ow.points, atol=1e-9)
        assert oc.mask.sum() == oc.pixel_count and oc.rgb.shape[:2] == oc.mask.shape
        assert len(oc.points) == len(oc.colors)
        # every world point lies on (inside a mm of) its own box
        box = next(b for b in boxes if b.instance_id == oc.instance_id)
        local = transform_points(np.linalg.inv(box.pose), ow.points)
        assert (np.abs(local) <= np.asarray(box.size) / 2 + 1e-3).all()
    big = extract_objects(rgb, depth, inst, CAM.k, min_pixels=10**6)
    assert big == []


def _full_image_objects(rgb, depth, inst, k, pose, min_pixels, min_points=50):
    """extract_objects by its definition: one full-image mask per instance."""
    from simgen.export.reid_crops import Box, padded_box
    from simgen.geometry import backproject

    out = []
    for iid in sorted(int(i) for i in np.unique(inst) if i != 0):
        mask = inst == iid
        if mask.sum() < max(min_pixels, 1) or (mask & (depth > 0)).sum() < min_points:
            continue
        ys, xs = np.nonzero(mask)
        crop = padded_box(Box(int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1),
                          CROP_MARGIN, depth.shape[1], depth.shape[0])
        rows, cols = slice(crop.y0, crop.y1), slice(crop.x0, crop.x1)
        out.append((iid, (int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1),
                    backproject(depth, mask, k, pose), rgb[mask & (depth > 0)] / 255.0,
                    mask[rows, cols], rgb[rows, cols], depth[rows, cols], int(mask.sum())))
    return out


@pytest.mark.parametrize("min_pixels", [0, 1, 200])
def test_per_object_windows_give_what_full_image_masks_give(min_pixels):
    """The one-pass windows of extract_objects: the same points (same order), colours, boxes,
    crops and masks as comparing the whole image per instance, for objects cut by the image
    border, with holes in the depth and ids that are missing."""
    rng = np.random.default_rng(3)
    h, w = 120, 160
    inst = np.zeros((h, w), np.uint16)
    inst[0:40, 0:50] = 3  # in the corner: the crop is clipped
    inst[30:90, 100:160] = 7  # on the right border, overlapping 3's rows
    inst[60:120, 20:70] = 12  # on the bottom border
    inst[50:58, 75:80] = 9  # small: 40 pixels
    blob = rng.random((h, w)) < 0.3
    inst[blob & (inst == 12)] = 5  # scattered pixels of another id inside 12's box
    depth = rng.uniform(0.5, 4.0, (h, w)).astype(np.float32)
    depth[rng.random((h, w)) < 0.1] = 0.0  # holes
    rgb = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    pose = np.eye(4)
    pose[:3, 3] = (1.0, 2.0, 0.5)
    got = extract_objects(rgb, depth, inst, CAM.k, pose, min_pixels=min_pixels, min_points=1)
    want = _full_image_objects(rgb, depth, inst, CAM.k, pose, min_pixels, min_points=1)
    assert [o.instance_id for o in got] == [w_[0] for w_ in want]
    assert {o.instance_id for o in got} >= ({3, 7, 12} if min_pixels == 200 else {3, 5, 7, 9, 12})
    for o, (_, bbox, points, colors, mask, crop_rgb, crop_depth, n_pix) in zip(got, want,
                                                                                 strict=True):
        assert o.bbox == bbox and o.pixel_count == n_pix
        np.testing.assert_array_equal(o.points, points)
        np.testing.assert_array_equal(o.colors, colors.astype(np.float32))
        np.testing.assert_array_equal(o.mask, mask)
        np.testing.assert_array_equal(o.rgb, crop_rgb)
        np.testing.assert_array_equal(o.depth, crop_depth)


def test_crops_are_framed_like_the_reid_export(scene):
    boxes, _, q_pose, _ = scene
    rgb, depth, inst = render_boxes(boxes, CAM, q_pose)
    tight = extract_objects(rgb, depth, inst, CAM.k, crop_margin=0.0)
    padded = extract_objects(rgb, depth, inst, CAM.k)  # CROP_MARGIN, the export's default
    assert CROP_MARGIN == ReidExportConfig().margin
    for t, o in zip(tight, padded, strict=True):
        x0, y0, x1, y1 = t.bbox
        assert t.rgb.shape[:2] == (y1 - y0, x1 - x0) and o.bbox == t.bbox
        ys, xs = np.nonzero(inst == o.instance_id)
        assert (xs.min(), ys.min(), xs.max() + 1, ys.max() + 1) == (x0, y0, x1, y1)
        pad_x, pad_y = int(0.1 * (x1 - x0) + 0.5), int(0.1 * (y1 - y0) + 0.5)
        cx0, cy0 = max(0, x0 - pad_x), max(0, y0 - pad_y)
        cx1, cy1 = min(CAM.width, x1 + pad_x), min(CAM.height, y1 + pad_y)
        assert o.rgb.shape[:2] == o.depth.shape == o.mask.shape == (cy1 - cy0, cx1 - cx0)
        assert np.array_equal(o.rgb, rgb[cy0:cy1, cx0:cx1])
        assert np.array_equal(o.mask, inst[cy0:cy1, cx0:cx1] == o.instance_id)
        assert o.mask.sum() == o.pixel_count == t.pixel_count
        assert np.array_equal(o.points, t.points)  # the crop frames the object, nothing else


def test_noise_model(scene):
    boxes, _, q_pose, query = scene
    frame = render_boxes(boxes, CAM, q_pose)
    rng = np.random.default_rng(0)
    assert extract_objects(*frame, CAM.k, noise=PerceptionNoise(drop_prob=1.0), rng=rng) == []
    eroded = extract_objects(*frame, CAM.k, noise=PerceptionNoise(erode_px=2), rng=rng,
                             min_pixels=1)
    by_id = {o.instance_id: o.pixel_count for o in query}
    assert all(o.pixel_count < by_id[o.instance_id] for o in eroded)
    # Boxes 1 and 6 overlap in this view: with merge_prob 1 every touching pair is merged.
    merged = extract_objects(*frame, CAM.k, noise=PerceptionNoise(merge_prob=1.0), rng=rng)
    assert len(merged) < len(query)
    assert sum(o.pixel_count for o in merged) == sum(o.pixel_count for o in query)
    with pytest.raises(UserError, match="needs an rng"):
        extract_objects(*frame, CAM.k, noise=PerceptionNoise(drop_prob=0.5))
    assert PerceptionNoise.parse("drop=0.1,erode=2") == PerceptionNoise(drop_prob=0.1, erode_px=2)
    assert PerceptionNoise.parse("none").is_noiseless
    with pytest.raises(UserError, match="noise drop_prob must be in"):
        PerceptionNoise.parse("drop=1.5")
    with pytest.raises(UserError, match="bad --noise item"):
        PerceptionNoise.parse("blur=3")


# ---------------------------------------------------------------- embedders


def test_embedders(scene):
    _, map_obs, _, query = scene
    for name in ("oracle", "random", "colorhist"):
        e = make_embedder(name).embed(query)
        assert e.dtype == np.float32 and e.shape[0] == len(query)
        assert np.allclose(np.linalg.norm(e, axis=1), 1.0, atol=1e-5)
        assert make_embedder(name).embed([]).shape[0] == 0
    ids = np.array([o.instance_id for o in map_obs])
    oracle = make_embedder("oracle").embed(map_obs)
    d = np.linalg.norm(oracle[:, None] - oracle[None], axis=-1)
    same = ids[:, None] == ids[None]
    assert d[same].max() < 1e-6 and d[~same].min() > 1.2
    rnd = make_embedder("random", seed=1).embed(map_obs)
    assert np.allclose(rnd, make_embedder("random", seed=1).embed(map_obs))
    assert not np.allclose(rnd, make_embedder("random", seed=2).embed(map_obs))
    # colorhist: boxes 1 and 7 are identical copies, box 2 another colour
    hist = make_embedder("colorhist").embed(map_obs)
    i1, i7, i2 = (int(np.flatnonzero(ids == k)[0]) for k in (1, 7, 2))
    assert np.linalg.norm(hist[i1] - hist[i7]) < 0.5 < np.linalg.norm(hist[i1] - hist[i2])
    with pytest.raises(UserError, match="unknown embedder 'clip'.*oracle, random, colorhist"):
        make_embedder("clip")
    assert "dator:CKPT" in KNOWN
    with pytest.raises(UserError, match="checkpoint not found"):
        make_embedder("dator:/nonexistent/model.pt")


@pytest.mark.slow  # two ViT-S initialisations, ~10 s each on our CPUs
def test_random_vit_is_seeded_and_leaves_global_rng(scene):
    torch = pytest.importorskip("torch")
    pytest.importorskip("simgen_dator.vit")
    _, _, _, query = scene
    state = torch.random.get_rng_state()
    a = make_embedder("random-vit", seed=3).embed(query[:2])
    assert torch.equal(state, torch.random.get_rng_state())
    from simgen_eval.embedders import _random_vit

    _random_vit.cache_clear()  # rebuild from the seed, not from the cache
    b = make_embedder("random-vit", seed=3).embed(query[:2])
    assert a.shape == (2, 384) and np.allclose(a, b, atol=1e-5)
    c = make_embedder("random-vit", seed=4).embed(query[:2])
    assert not np.allclose(a, c, atol=1e-3)
    assert np.allclose(np.linalg.norm(a, axis=1), 1.0, atol=1e-5)


# ---------------------------------------------------------------- memory


def test_one_instance_from_several_frames_is_one_memory_object(scene):
    _, map_obs, _, _ = scene
    mem = _memory(map_obs)
    seen = {o.instance_id for o in map_obs}
    assert len(map_obs) > 3 * len(seen)  # many observations per instance
    assert len(mem) == len(seen)
    assert sorted(o.majority_id for o in mem.objects) == sorted(seen)
    for o in mem.objects:
        assert len(set(o.instance_ids)) == 1  # never two instances in one object
        assert len(o.embeddings) == len(o.instance_ids)  # all embeddings kept


def _blob(center, emb, iid, rng):
    pts = np.asarray(center) + rng.uniform(-0.2, 0.2, size=(500, 3))
    return MemoryObject(pts, np.full((500, 3), 0.5, np.float32), emb[None].astype(np.float32),
                        (iid,), (0,))


def test_identical_instances_in_different_places_stay_two():
    rng = np.random.default_rng(0)
    e = np.zeros(8)
    e[0] = 1.0
    objs = [_blob((0, 0, 0), e, 1, rng), _blob((0.02, 0, 0), e, 1, rng),  # one object, twice
            _blob((3, 0, 0), e, 2, rng)]  # an identical copy elsewhere
    out = consolidate(objs)
    assert sorted(len(o.instance_ids) for o in out) == [1, 2]
    assert sorted(o.majority_id for o in out) == [1, 2]


def test_clustering_distance_sense():
    # Far-apart objects with different embeddings must never merge (clustering on IoU instead
    # of 1 - IoU, the reference code's double inversion, merges exactly these).
    rng = np.random.default_rng(1)
    embs = np.eye(4)
    objs = [_blob((3.0 * i, 0, 0), embs[i], i + 1, rng) for i in range(4)]
    assert len(consolidate(objs)) == 4
    # Overlapping boxes, different embeddings (e.g. a chair under a table): stage 1 merges
    # boxes with IoU > 0.25 whatever they look like, as Algorithm 1 does (1 - IoU < 0.75).
    a = _blob((0, 0, 0), embs[0], 1, rng)
    for shift, iou, merged in ((0.0, 1.0, True), (0.2, 1 / 3, True), (0.25, 0.23, False)):
        b = _blob((shift, 0, 0), embs[1], 2, rng)  # boxes of about 0.4 m, shifted along x
        assert abs(aabb_iou_matrix(np.stack([a.box, b.box]))[0, 1] - iou) < 0.03
        assert len(consolidate([a, b])) == (1 if merged else 2), shift
    with pytest.raises(UserError, match=r"iou_eps: 1.0 is out of range \(0 < iou_eps < 1\)"):
        check_options(MemoryConfig(iou_eps=1.0))
    with pytest.raises(UserError, match="linkage"):
        check_options(MemoryConfig(linkage="ward"))


# ---------------------------------------------------------------- registration


def test_registration_recovers_known_transform(scene):
    _, _, q_pose, query = scene
    mem = _memory(scene[1])
    by_id = {o.majority_id: o for o in mem.objects}
    cfg = RegistrationConfig()
    det = [prepare_object(o.points, o.colors, cfg, viewpoint=np.zeros(3)) for o in query]
    tgt = [prepare_object(by_id[o.instance_id].points, by_id[o.instance_id].colors, cfg)
           for o in query]
    res = register(det, tgt, cfg, seed=0)
    te, re = pose_errors(res.transform, q_pose)
    assert te < 0.01 and np.degrees(re) < 1.0
    assert res.fitness > 0.9
    again = register(det, tgt, cfg, seed=0)
    assert np.allclose(again.transform, res.transform)


# ---------------------------------------------------------------- localizer


def test_enumerate_candidates_by_hand():
    dist = np.array([[0.15, 0.9, 0.8, 1.0],
                     [0.9, 0.2, 0.7, 1.0],
                     [0.8, 0.9, 0.3, 1.0],
                     [0.1, 1.0, 1.0, 1.0]])  # detection 3 looks like memory 0 too
    cfg = LocalizerConfig(top_m=2, max_subset_size=4)
    cands = enumerate_candidates(dist, cfg)
    best = cands[0]
    # best: detections 1, 2, 3 -> memory 1, 2, 0 (geometric mean of 0.2, 0.3, 0.1, below
    # 0.15, 0.2, 0.3 of detections 0, 1, 2 -> memory 0, 1, 2)
    assert best.detections == (1, 2, 3) and best.memory == (1, 2, 0)
    assert best.score == pytest.approx(np.log([0.2, 0.3, 0.1]).mean())
    for c in cands:
        assert len(set(c.memory)) == len(c.memory)  # injective
        assert len(c.detections) >= 3
        for d, m in zip(c.detections, c.memory, strict=True):
            assert m in np.argsort(dist[d], kind="stable")[:2]  # top-m pruning
    scores = [c.score for c in cands]
    assert scores == sorted(scores)
    # 4 subsets of 3 with 2^3 choices, 1 of 4 with 2^4, minus the non-injective ones
    assert len(cands) < 4 * 8 + 16
    gated = enumerate_candidates(dist, LocalizerConfig(top_m=2, max_distance=0.5))
    # only the pairs under 0.5 survive: (0,0) (1,1) (2,2) (3,0)
    assert {(c.detections, c.memory) for c in gated} == {((0, 1, 2), (0, 1, 2)),
                                                         ((1, 2, 3), (1, 2, 0))}
    assert enumerate_candidates(dist, LocalizerConfig(max_distance=0.05)) == []
    capped = enumerate_candidates(dist, LocalizerConfig(top_m=2, max_candidates=5))
    assert len(capped) == 5
    sel = select_candidates([Candidate(0.0, (0, 1, 2, 3), (0, 1, 2, 3)),
                             Candidate(0.1, (0, 1, 2), (0, 1, 2)),
                             Candidate(0.2, (0, 1, 3), (0, 1, 2))], 5)
    assert [c.score for c in sel] == [0.0, 0.2]  # the sub-assignment is skipped


def test_localize_oracle_and_failure_statuses(scene):
    _, map_obs, q_pose, query = scene
    mem = _memory(map_obs)
    emb = make_embedder("oracle")
    res = localize(query, emb.embed(query), mem, LocalizerConfig())
    assert res.status == "ok"
    te, re = pose_errors(res.pose, q_pose)
    assert te < 0.02 and re < 0.01
    assert res.num_refined == 1  # the correct assignment overlaps best and is accepted
    assert res.num_pairs == len(res.candidate.detections) >= 3
    assert res.num_correct_pairs == res.num_pairs  # the oracle's assignment is all right
    few = localize(query[:2], emb.embed(query[:2]), mem)
    assert few.status == "too_few_objects" and few.pose is None
    from simgen_eval.memory import Memory

    small = Memory(mem.objects[:2], mem.config)  # a map of two objects cannot give 3 pairs
    none = localize(query, emb.embed(query), small)
    assert none.status == "no_candidates" and none.pose is None
    with pytest.raises(UserError, match=r"^localizer: min_objects: 2 is outside \[3, inf\]$"):
        localize(query, emb.embed(query), mem, LocalizerConfig(min_objects=2))
    with pytest.raises(UserError, match=r"max_subset_size: 2 is below min_objects = 3"):
        check_options(LocalizerConfig(max_subset_size=2))


def test_dator_embedder_delegates(scene, tmp_path, monkeypatch):
    import simgen_dator

    calls = {}

    class Fake:
        needs_focal = False

        def embed(self, rgb, depth, focal_px=None):
            calls["n"] = (len(rgb), len(depth), rgb[0].dtype, depth[0].dtype)
            calls["focal"] = focal_px
            return np.arange(len(rgb) * 4, dtype=np.float64).reshape(len(rgb), 4) + 1.0

    ckpt = tmp_path / "model.pt"
    ckpt.write_bytes(b"x")
    monkeypatch.setattr(simgen_dator, "load", lambda path: calls.setdefault("path", path) and Fake())
    _, _, _, query = scene
    e = make_embedder(f"dator:{ckpt}").embed(query)
    assert calls["path"] == str(ckpt)
    assert calls["n"] == (len(query), len(query), np.uint8, np.float32)
    assert calls["focal"] is None
    assert e.shape == (len(query), 4) and e.dtype == np.float32
    assert np.allclose(np.linalg.norm(e, axis=1), 1.0)
    # A model with the "xyz" depth encoding gets each crop's focal length from its frame.
    Fake.needs_focal = True
    make_embedder(f"dator:{ckpt}").embed(query)
    assert calls["focal"] == [(CAM.k[0, 0], CAM.k[1, 1])] * len(query)
    with pytest.raises(UserError, match="needs each object's camera focal length"):
        make_embedder(f"dator:{ckpt}").embed([dataclasses.replace(query[0], focal_px=None)])


def test_localize_is_deterministic(scene):
    # The random embedder makes the localizer try (and mostly fail) several assignments: the
    # seeded, single-threaded RANSAC must still give the same pose twice.
    _, map_obs, _, query = scene
    mem = _memory(map_obs, "random")
    emb = make_embedder("random").embed(query)
    cfg = LocalizerConfig(k_best=3)
    a, b = localize(query, emb, mem, cfg, seed=5), localize(query, emb, mem, cfg, seed=5)
    assert a.num_registered == 3
    assert np.array_equal(a.pose, b.pose) and a.fitness == b.fitness
    # The right pairs of the chosen assignment, counted from the ground truth after the fact.
    by_id = {o.majority_id: i for i, o in enumerate(mem.objects)}
    kept = [o for o in query if o.pixel_count >= cfg.min_pixels]
    right = sum(by_id.get(kept[d].instance_id) == m
                for d, m in zip(a.candidate.detections, a.candidate.memory, strict=True))
    assert a.num_correct_pairs == right and a.num_pairs == len(a.candidate.detections)


def test_a_query_searches_each_pair_once(scene, monkeypatch):
    # The random embedder's assignments share pairs: each (detection, memory object) pair is
    # matched once per query, and the result is that of the former stacked search here.
    import open3d as o3d

    reg = o3d.pipelines.registration
    real, searched = reg.correspondences_from_features, []
    monkeypatch.setattr(reg, "correspondences_from_features",
                        lambda *a: searched.append(1) or real(*a))
    _, map_obs, _, query = scene
    mem = _memory(map_obs, "random")
    emb = make_embedder("random").embed(query)
    cfg = LocalizerConfig(k_best=3)
    res = localize(query, emb, mem, cfg, seed=5)
    pairs = {(d, m) for t in res.tried for d, m in zip(t["detections"], t["memory"], strict=True)}
    assert res.num_registered == 3 and len(searched) == len(pairs)
    assert len(pairs) < sum(len(t["detections"]) for t in res.tried)  # shared pairs
    stacked = dataclasses.replace(cfg, registration=RegistrationConfig(match_per_pair=False))
    former = localize(query, emb, mem, stacked, seed=5)
    assert np.array_equal(res.pose, former.pose) and res.fitness == former.fitness


# ---------------------------------------------------------------- time split


def test_time_split_and_memory_features_once(scene):
    from simgen_eval.localizer import TIME_STEPS, prepare_memory

    _, map_obs, _, query = scene
    emb = make_embedder("random").embed(query)
    cfg = LocalizerConfig(k_best=3)
    lazy = _memory(map_obs, "random")
    a = localize(query, emb, lazy, cfg, seed=5)
    prepared = _memory(map_obs, "random")
    prepare_memory(prepared, cfg.registration)
    cache = prepared.cache[("prepared", cfg.registration)]
    assert sorted(cache) == list(range(len(prepared)))  # every object, before any query
    before = dict(cache)
    b = localize(query, emb, prepared, cfg, seed=5)
    assert all(cache[k] is before[k] for k in before) and len(cache) == len(before)
    assert np.array_equal(a.pose, b.pose) and a.fitness == b.fitness  # same result
    for res in (a, b):
        assert tuple(res.timings) == TIME_STEPS
        assert all(v >= 0 for v in res.timings.values())
        assert res.num_registered == 3 and res.timings["ransac"] > 0 and res.timings["icp"] > 0
        assert sum(res.timings.values()) <= res.time_s
    few = localize(query[:2], emb[:2], prepared, cfg)
    assert few.status == "too_few_objects"
    assert few.timings["candidates"] > 0
    assert few.timings["fpfh"] == few.timings["ransac"] == few.timings["icp"] == 0.0


def test_results_json_has_the_time_split(tmp_path):
    import json

    from simgen_eval.localize_cmd import LocalizeOptions, localize_dataset
    from simgen_eval.synthetic import write_box_dataset

    data = write_box_dataset(tmp_path / "scene", frames=12,
                             camera=CameraModel.from_fov(160, 120, 70.0))
    options = LocalizeOptions(embedders=("oracle",), protocols=("same",), map_every=4,
                              query_every=8, query_offset=2, k_best=2)
    localize_dataset(data, options, tmp_path / "loc", progress=False, echo=False)
    queries = json.loads((tmp_path / "loc" / "results.json").read_text())["queries"]
    assert len(queries) == 2
    for q in queries:
        split = q["time_split_s"]
        assert list(split) == ["perception", "embedding", "candidates", "fpfh", "ransac", "icp"]
        assert split["embedding"] == q["time_embed_s"]
        assert split["perception"] + split["embedding"] + q["time_localize_s"] == pytest.approx(
            q["time_s"])
        assert sum(split.values()) <= q["time_s"] + 1e-9
        assert q["status"] == "ok" and split["ransac"] > 0


def test_memory_overrides_reach_the_map(tmp_path):
    """localize_dataset's memory_overrides (bench/localizer_fixes.py's ablation) change the
    memory's configuration, recorded in results.json, and nothing else."""
    import json

    from simgen_eval.localize_cmd import LocalizeOptions, localize_dataset
    from simgen_eval.synthetic import write_box_dataset

    data = write_box_dataset(tmp_path / "scene", frames=12,
                             camera=CameraModel.from_fov(160, 120, 70.0))
    options = LocalizeOptions(embedders=("oracle",), protocols=("same",), map_every=4,
                              query_every=8, query_offset=2, k_best=2)
    docs = [localize_dataset(data, options, tmp_path / f"loc{k}", progress=False, echo=False,
                             memory_overrides=over)
            for k, over in enumerate((None, {"iou_eps": 0.75}))]
    memories = [json.loads((tmp_path / f"loc{k}" / "results.json").read_text())["config"]
                ["localizer"]["memory"] for k in range(2)]
    assert memories[0]["iou_eps"] == 0.25 and memories[1]["iou_eps"] == 0.75
    assert {k: v for k, v in memories[0].items() if k != "iou_eps"} == \
        {k: v for k, v in memories[1].items() if k != "iou_eps"}
    assert [q["success"] for q in docs[0]["queries"]] == [q["success"] for q in docs[1]["queries"]]


def test_rigid_pruning_keeps_right_assignments_and_is_deterministic(scene):
    # Oracle assignments are right: the centroid check never drops their pairs, so the result
    # is the unpruned one. With random embeddings (mostly wrong pairs) it is seeded like the rest.
    _, map_obs, _, query = scene
    mem = _memory(map_obs)
    emb = make_embedder("oracle").embed(query)
    plain = localize(query, emb, mem, LocalizerConfig(), seed=0)
    pruned = localize(query, emb, mem, LocalizerConfig(rigid_tolerance=0.1), seed=0)
    assert pruned.num_pruned == 0 and pruned.candidate == plain.candidate
    assert np.array_equal(pruned.pose, plain.pose)
    rmem = _memory(map_obs, "random")
    remb = make_embedder("random").embed(query)
    cfg = LocalizerConfig(k_best=3, rigid_tolerance=0.1)
    a, b = localize(query, remb, rmem, cfg, seed=5), localize(query, remb, rmem, cfg, seed=5)
    assert a.status == b.status and a.num_pruned == b.num_pruned
    assert (a.pose is None and b.pose is None) or np.array_equal(a.pose, b.pose)


def test_queries_run_blas_and_opencv_on_one_thread_and_give_the_threads_back(tmp_path,
                                                                            monkeypatch):
    import cv2
    from threadpoolctl import threadpool_info

    import simgen_eval.embedders
    from simgen_eval.localize_cmd import LocalizeOptions, localize_dataset
    from simgen_eval.synthetic import write_box_dataset

    def threads():
        return ([lib["num_threads"] for lib in threadpool_info() if lib["user_api"] == "blas"],
                cv2.getNumThreads())

    seen = []
    real = simgen_eval.embedders.make_embedder

    def recording(spec, **kw):
        emb = real(spec, **kw)
        embed = emb.embed

        def embed_and_record(objects):
            seen.append(threads())
            return embed(objects)

        emb.embed = embed_and_record
        return emb

    monkeypatch.setattr(simgen_eval.embedders, "make_embedder", recording)
    data = write_box_dataset(tmp_path / "scene", frames=12,
                             camera=CameraModel.from_fov(160, 120, 70.0))
    cv2.setNumThreads(2)
    before = threads()
    options = LocalizeOptions(embedders=("oracle",), protocols=("same",), map_every=4,
                              query_every=8, query_offset=2, k_best=2)
    localize_dataset(data, options, tmp_path / "loc", progress=False, echo=False)
    assert seen and all(blas == [1] * len(before[0]) and cv == 1 for blas, cv in seen)
    assert threads() == before and before[1] == 2
