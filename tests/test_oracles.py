"""The ReID ceilings (simgen_eval.oracles) and the metric's seeded random tie-break (simgen_dator.metrics)."""

from __future__ import annotations

import numpy as np
import pytest

from simgen.errors import UserError
from simgen_dator.metrics import evaluate, pairwise_distance, tie_priorities
from simgen_eval.embedders import embedder_info, make_embedder
from simgen_eval.oracles import CODE_DIM
from simgen_eval.perception import CropLabels, ObjectObservation

LEVELS = ("class-oracle", "model-oracle", "appearance-oracle")


# ---------------------------------------------------------------------------- the tie-break


def _one_query_three_tied(tie_seed):
    """1 query (pid 1, camera 0) and gallery [pid 2, pid 1, pid 3] from camera 1, all at the
    same distance."""
    return evaluate(np.full((1, 3), 0.5), [1], [2, 1, 3], [0], [1, 1, 1], tie_seed=tie_seed)


def test_gallery_order_ranks_the_match_second():
    result = _one_query_three_tied(None)
    assert result["mAP"] == pytest.approx(50.0) and result["rank1"] == 0.0


def test_random_order_ranks_the_match_by_its_seeded_priority():
    """Each seed: AP = 100 / (1 + tied non-matches ranked ahead of the match in that seed's
    order); over seeds the match's rank is uniform in 1..3, so the mean AP is
    100 * (1 + 1/2 + 1/3) / 3 = 61.1 %, not the gallery order's 50 %."""
    maps = []
    for seed in range(600):
        prio = tie_priorities(seed, range(1), 3)[0]
        rank = 1 + int((prio[[0, 2]] < prio[1]).sum())
        result = _one_query_three_tied(seed)
        assert result["mAP"] == pytest.approx(100.0 / rank)
        assert result["rank1"] == (100.0 if rank == 1 else 0.0)
        maps.append(result["mAP"])
    assert set(np.round(maps, 6)) == {100.0, 50.0, round(100 / 3, 6)}
    assert np.mean(maps) == pytest.approx(100 * 11 / 18, abs=2.5)
    assert abs(np.mean(maps) - 50.0) > 8


def test_two_matches_and_a_tied_non_match_average_29_36():
    """The non-match at rank 1, 2 or 3: AP 7/12, 5/6 or 1; their mean 29/36."""
    maps = [evaluate(np.zeros((1, 3)), [1], [1, 9, 1], [0], [1, 1, 1], tie_seed=s)["mAP"]
            for s in range(600)]
    assert set(np.round(maps, 6)) == {round(100 * 7 / 12, 6), round(100 * 5 / 6, 6), 100.0}
    assert np.mean(maps) == pytest.approx(100 * 29 / 36, abs=2.5)


def _reference_map(dist, q_pids, g_pids, q_cams, g_cams, tie_seed):
    """mAP by sorting each row on (distance, priority), the definition of the random tie rule."""
    aps = []
    prio = tie_priorities(tie_seed, range(len(q_pids)), len(g_pids))
    for i in range(len(q_pids)):
        keep = ~((g_pids == q_pids[i]) & (g_cams == q_cams[i]))
        order = np.lexsort((prio[i], dist[i]))
        hits = (g_pids[order] == q_pids[i])[keep[order]]
        if hits.any():
            ranks = np.flatnonzero(hits) + 1
            aps.append(np.mean(np.arange(1, len(ranks) + 1) / ranks))
    return 100.0 * np.mean(aps)


@pytest.mark.parametrize("views", [3, 80])  # 80 > 64 views of a pid: the sorting path
def test_random_ties_match_the_reference_on_both_paths(views):
    rng = np.random.default_rng(7)
    g_pids = np.repeat(np.arange(4), views)
    g_cams = rng.integers(0, 3, len(g_pids))
    q_pids, q_cams = np.arange(4).repeat(2), np.zeros(8, int)
    dist = rng.integers(0, 3, (8, len(g_pids))).astype(np.float32)  # three values: many ties
    for seed in (0, 5):
        result = evaluate(dist, q_pids, g_pids, q_cams, g_cams, tie_seed=seed)
        assert result["mAP"] == pytest.approx(_reference_map(dist, q_pids, g_pids, q_cams,
                                                             g_cams, seed))


def test_without_ties_the_random_order_changes_nothing(monkeypatch):
    import simgen_dator.metrics as metrics

    rng = np.random.default_rng(3)
    q, g = rng.normal(size=(40, 16)), rng.normal(size=(300, 16))
    q_pids, g_pids = rng.integers(0, 5, 40), rng.integers(0, 5, 300)  # ~60 views a pid
    q_cams, g_cams = np.zeros(40, int), rng.integers(0, 3, 300)
    dist = pairwise_distance(q, g)
    plain = evaluate(dist, q_pids, g_pids, q_cams, g_cams)
    for seed in (0, 1, 99):
        assert evaluate(dist, q_pids, g_pids, q_cams, g_cams, tie_seed=seed) == plain
    monkeypatch.setattr(metrics, "CHUNK", 7)  # the orders are per query, not per block
    tied = np.round(dist, 1)
    assert evaluate(tied, q_pids, g_pids, q_cams, g_cams, tie_seed=4) == \
        _evaluate_in_one_block(tied, q_pids, g_pids, q_cams, g_cams, 4)


def _evaluate_in_one_block(dist, q_pids, g_pids, q_cams, g_cams, seed):
    import simgen_dator.metrics as metrics

    chunk, metrics.CHUNK = metrics.CHUNK, 10_000
    try:
        return evaluate(dist, q_pids, g_pids, q_cams, g_cams, tie_seed=seed)
    finally:
        metrics.CHUNK = chunk


# ---------------------------------------------------------------------------- the oracles


def _obs(labels: CropLabels | None, pid: int = 1, shade: int = 0) -> ObjectObservation:
    rgb = np.full((6, 4, 3), shade, np.uint8)
    return ObjectObservation(instance_id=pid, frame=0, sequence="seq_00", bbox=(0, 0, 4, 6),
                             rgb=rgb, depth=np.ones((6, 4), np.float32),
                             mask=np.ones((6, 4), bool), points=np.zeros((0, 3)),
                             colors=np.zeros((0, 3), np.float32), pixel_count=24,
                             labels=labels)


DESK_GREY = CropLabels("desk", "desk/pedestal", "grey")
DESK_OAK = CropLabels("desk", "desk/pedestal", "oak")
DESK_CORNER = CropLabels("desk", "desk/corner", "grey")
MUG = CropLabels("mug", "mug/plain", "grey")


@pytest.mark.parametrize("name, equal_to_first", [
    ("class-oracle", [True, True, True, False]),
    ("model-oracle", [True, True, False, False]),
    ("appearance-oracle", [True, False, False, False]),
])
def test_equal_labels_give_equal_codes_and_others_far(name, equal_to_first):
    """Pixels and instance differ; only the oracle's label decides: distance exactly 0 between
    equal labels, about 1 (cosine) otherwise; rows of exactly unit norm."""
    crops = [_obs(DESK_GREY, 1, 0), _obs(DESK_GREY, 2, 255), _obs(DESK_OAK, 3, 9),
             _obs(DESK_CORNER, 4, 30), _obs(MUG, 5, 60)]
    rows = make_embedder(name, seed=4).embed(crops)
    assert rows.shape == (5, CODE_DIM) and rows.dtype == np.float32
    assert (np.linalg.norm(rows, axis=1) == 1.0).all()
    dist = pairwise_distance(rows[:1], rows[1:])[0]
    for d, equal in zip(dist, equal_to_first, strict=True):
        assert d == 0.0 if equal else 0.8 < d < 1.2


def test_codes_depend_on_the_seed_and_level_not_on_call_order():
    a = make_embedder("class-oracle", seed=1).embed([_obs(MUG), _obs(DESK_GREY)])
    b = make_embedder("class-oracle", seed=1).embed([_obs(DESK_GREY), _obs(MUG)])
    assert np.array_equal(a, b[::-1])
    c = make_embedder("class-oracle", seed=2).embed([_obs(MUG)])
    d = make_embedder("model-oracle", seed=1).embed([_obs(MUG)])
    assert not np.array_equal(a[0], c[0]) and not np.array_equal(a[0], d[0])


def test_oracles_are_registered_as_ground_truth_and_need_labels():
    for name in LEVELS:
        assert embedder_info(name).ground_truth and not embedder_info(name).table_baseline
        assert make_embedder(name).embed([]).shape == (0, CODE_DIM)
        with pytest.raises(UserError, match=f"^{name} needs each crop's class, model and "
                                            "material .*seq_00 frame 0 has none$"):
            make_embedder(name).embed([_obs(None)])


def test_ceilings_order_on_crafted_labels():
    """Two queries (pids 1, 2: both grey pedestal desks, twins) against a gallery of one view
    each of pids 1, 2 (the twin), 3 (oak pedestal desk), 4 (corner desk): every seed gives
    class <= model <= appearance <= oracle = 100 (each tie group holds the next one, and all
    levels share a seed's orders); on average over seeds the match ties with 4, 3, 2 and 1 crops,
    an AP of (1 + 1/2 + ... + 1/n) / n."""
    queries = [_obs(DESK_GREY, 1), _obs(DESK_GREY, 2)]
    gallery = [_obs(DESK_GREY, 1), _obs(DESK_GREY, 2), _obs(DESK_OAK, 3), _obs(DESK_CORNER, 4)]
    dists = {}
    for name in (*LEVELS, "oracle"):
        emb = make_embedder(name)
        dists[name] = pairwise_distance(emb.embed(queries), emb.embed(gallery))
    per_seed = np.array([[evaluate(d, [1, 2], [1, 2, 3, 4], [0, 0], [1, 1, 1, 1],
                                   tie_seed=seed)["mAP"] for d in dists.values()]
                         for seed in range(300)])
    assert (np.diff(per_seed, axis=1) >= 0).all() and (per_seed[:, 3] == 100.0).all()
    expected = [100 * sum(1 / r for r in range(1, n + 1)) / n for n in (4, 3, 2, 1)]
    assert per_seed.mean(axis=0) == pytest.approx(expected, abs=3.0)


# ---------------------------------------------------------------------------- in the localizer

ORACLE_SUITE = """
description = "the ceilings in a suite"
[scenes]
preset = "default"
rooms = 1
seeds = [0]
sequences = 2
frames = 40
size = "160x120"
[reid]
evaluate = ["colorhist", "class-oracle", "model-oracle", "appearance-oracle", "oracle"]
[localize]
embedders = ["oracle", "class-oracle", "model-oracle", "appearance-oracle"]
protocols = ["same", "cross"]
map_every = 5
query_every = 5
query_offset = 2
[tolerance]
success_rate = 10.0
median_te = 0.05
median_re = 0.03
mAP = 3.0
"""


@pytest.fixture(scope="module")
def oracle_suite(tmp_path_factory):
    """A suite naming the three ceilings in [reid] evaluate and [localize] embedders, run from
    scratch on a one-room build: (its run, its scene folder)."""
    import tomllib

    from simgen_eval.regression import parse_suite, run_suite

    root = tmp_path_factory.mktemp("oracle_suite")
    suite = parse_suite(tomllib.loads(ORACLE_SUITE), "oracles")
    run = run_suite(suite, root / "cache", progress=False, log=lambda line: None)
    (scene,) = [r.folder for r in run.stages if r.name == "scene-s0"]
    return run, scene


def test_a_suite_gives_the_ceilings_reid_and_localize_figures(oracle_suite):
    run, _ = oracle_suite
    figures = run.figures
    maps = [figures[f"reid.{name}.mAP"] for name in (*LEVELS, "oracle")]
    assert all(value is not None for value in maps) and maps[-1] == 100.0
    assert maps == sorted(maps) and maps[0] < 100.0  # a one-room scene has same-class objects
    assert {r["embedder"]: r["note"] for r in run.reid}["class-oracle"].startswith("ground truth")
    for protocol in ("same", "cross"):
        for name in LEVELS:
            for metric in ("success_rate", "median_te", "median_re"):
                assert f"localize.{protocol}.{name}.{metric}" in figures
            assert figures[f"localize.{protocol}.{name}.success_rate"] <= \
                figures[f"localize.{protocol}.oracle.success_rate"]
    counts = {s["embedder"]: s["count"] for s in run.localize[0]["summaries"]}
    assert counts["class-oracle"] == counts["oracle"] > 0  # every query ran


def test_frame_observations_carry_their_instances_labels(oracle_suite):
    """Every observation of a build's frames has its instance's class, model and material, as
    scene.json records them."""
    import json

    from simgen.io.dataset import open_scene
    from simgen_eval.perception import sequence_frame_objects

    _, scene = oracle_suite
    instances = {i["id"]: i for i in json.loads((scene / "scene.json").read_text())["instances"]}
    seq = open_scene(scene).sequence("seq_00")
    seen = set()
    for frame in (0, 20, 39):
        for obs in sequence_frame_objects(seq, frame, world=False):
            inst = instances[obs.instance_id]
            assert obs.labels == CropLabels(inst["class"], inst["model"], inst["material"])
            seen.add(inst["class"])
    assert len(seen) >= 3


def test_a_frame_without_scene_json_has_no_labels_and_the_oracles_refuse_it(tmp_path):
    import shutil

    from simgen.io.dataset import open_scene, open_sequence
    from simgen_eval.perception import sequence_frame_objects
    from simgen_eval.synthetic import write_box_dataset

    data = write_box_dataset(tmp_path / "scene", frames=2, sequences=1)
    labelled = sequence_frame_objects(open_scene(data).sequence("seq_00"), 0, world=True)
    assert labelled and all(o.labels is not None and o.labels.object_class == "box"
                            and o.labels.material == "paint" for o in labelled)
    shutil.copytree(data / "seq_00", tmp_path / "bare" / "seq_00")
    bare = sequence_frame_objects(open_sequence(tmp_path / "bare" / "seq_00"), 0, world=True)
    assert [o.instance_id for o in bare] == [o.instance_id for o in labelled]
    assert all(o.labels is None for o in bare)
    assert np.array_equal(make_embedder("oracle").embed(bare),
                          make_embedder("oracle").embed(labelled))
    with pytest.raises(UserError, match=r"class-oracle needs each crop's class, model and "
                                        r"material .* seq_00 frame 0 has none$"):
        make_embedder("class-oracle").embed(bare)
