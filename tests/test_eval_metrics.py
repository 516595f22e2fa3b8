"""Hand-computed cases for simgen_dator.metrics and simgen_eval.pose_metrics."""

import time

import numpy as np
import pytest

from simgen.errors import UserError
from simgen.geometry import make_pose
from simgen_dator.metrics import evaluate, evaluate_embeddings
from simgen_eval.pose_metrics import (
    SuccessThresholds,
    is_success,
    plot_error_cdf,
    pose_errors,
    rotation_error,
    summarize,
)


def rot_x(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


# ---------------------------------------------------------------- ReID


def test_exclusion_rule_and_hand_computed_ap_inp():
    # Query pid 1 in camera 0. Gallery, by distance:
    #   0: pid 1 cam 0  -> removed (same pid and same camera)
    #   1: pid 2 cam 1  -> rank 1, wrong
    #   2: pid 1 cam 1  -> rank 2, match
    #   3: pid 3 cam 0  -> rank 3, wrong (same camera but another pid: kept)
    #   4: pid 1 cam 2  -> rank 4, match
    dist = np.array([[0.0, 0.1, 0.2, 0.3, 0.4]])
    r = evaluate(dist, [1], [1, 2, 1, 3, 1], [0], [0, 1, 1, 0, 2])
    assert r["num_valid_queries"] == 1
    assert r["mAP"] == pytest.approx(100 * (1 / 2 + 2 / 4) / 2)
    assert r["rank1"] == 0.0 and r["rank5"] == 100.0 and r["rank10"] == 100.0
    assert r["mINP"] == pytest.approx(100 * 2 / 4)
    assert r["cmc"][:4] == [0.0, 100.0, 100.0, 100.0]


def test_ties_keep_gallery_order():
    # Equal distances: the stable sort keeps gallery order, so the wrong item listed first wins.
    dist = np.array([[0.5, 0.5]])
    first_wrong = evaluate(dist, [1], [2, 1], [0], [1, 1])
    assert first_wrong["rank1"] == 0.0 and first_wrong["mAP"] == pytest.approx(50.0)
    first_right = evaluate(dist, [1], [1, 2], [0], [1, 1])
    assert first_right["rank1"] == 100.0 and first_right["mAP"] == pytest.approx(100.0)


def test_queries_without_valid_match_are_skipped():
    # Query 0 (pid 1) has a match in camera 1; query 1 (pid 7) has none; query 2 (pid 2) has only
    # a same-camera view of itself, which the exclusion rule removes.
    dist = np.array([[0.3, 0.1, 0.2], [0.1, 0.2, 0.3], [0.3, 0.2, 0.1]])
    r = evaluate(dist, [1, 7, 2], [1, 3, 2], [0, 0, 0], [1, 1, 0])
    assert r["num_valid_queries"] == 1
    # Query 0 ranking: pid 3 (d 0.1), pid 2 (0.2), pid 1 (0.3): first match at rank 3.
    assert r["rank1"] == 0.0 and r["rank5"] == 100.0
    assert r["mAP"] == pytest.approx(100 / 3) and r["mINP"] == pytest.approx(100 / 3)


def test_two_queries_average():
    dist = np.array([[0.1, 0.9], [0.9, 0.1]])
    r = evaluate(dist, [1, 2], [1, 2], [0, 0], [1, 1])
    assert r["mAP"] == 100.0 and r["rank1"] == 100.0 and r["mINP"] == 100.0
    r = evaluate(dist, [2, 1], [1, 2], [0, 0], [1, 1])
    assert r["mAP"] == pytest.approx(50.0) and r["rank1"] == 0.0 and r["mINP"] == 50.0


def test_no_valid_query_is_user_error():
    with pytest.raises(UserError, match="no query has a valid gallery match"):
        evaluate(np.zeros((1, 2)), [1], [1, 2], [0], [0, 1])
    with pytest.raises(UserError, match="q_pids"):
        evaluate(np.zeros((2, 2)), [1], [1, 2], [0, 0], [0, 1])


def _reference(dist, q_pids, g_pids, q_cams, g_cams):
    """Plain per-query loops, straight from the definitions."""
    aps, inps, first = [], [], []
    for i in range(dist.shape[0]):
        order = sorted(range(dist.shape[1]), key=lambda j: (dist[i, j], j))
        kept = [j for j in order if not (g_pids[j] == q_pids[i] and g_cams[j] == q_cams[i])]
        hits = [r + 1 for r, j in enumerate(kept) if g_pids[j] == q_pids[i]]
        if not hits:
            continue
        aps.append(np.mean([(n + 1) / r for n, r in enumerate(hits)]))
        inps.append(len(hits) / hits[-1])
        first.append(hits[0])
    first = np.array(first)
    return {"mAP": 100 * np.mean(aps), "mINP": 100 * np.mean(inps),
            "rank1": 100 * np.mean(first <= 1), "rank5": 100 * np.mean(first <= 5),
            "num_valid_queries": len(aps)}


@pytest.mark.parametrize("n_pids", [40, 2])  # small pid groups (counting) and big ones (sort)
def test_matches_reference_with_ties(n_pids):
    rng = np.random.default_rng(n_pids)
    nq, ng = 30, 200
    dist = rng.integers(0, 8, size=(nq, ng)).astype(np.float32) / 8  # many exact ties
    q_pids, g_pids = rng.integers(0, n_pids, nq), rng.integers(0, n_pids, ng)
    q_cams, g_cams = rng.integers(0, 2, nq), rng.integers(0, 3, ng)
    got = evaluate(dist, q_pids, g_pids, q_cams, g_cams)
    want = _reference(dist, q_pids, g_pids, q_cams, g_cams)
    for key, value in want.items():
        assert got[key] == pytest.approx(value), key


def test_nan_distance_is_user_error():
    with pytest.raises(UserError, match="NaN"):
        evaluate(np.array([[np.nan, 0.1]]), [1], [1, 1], [0], [1, 1])


def test_embeddings_match_distmat_and_are_fast():
    rng = np.random.default_rng(0)
    nq, ng, e = 2000, 3000, 64
    g_pids = rng.integers(0, 300, ng)
    q_pids = rng.integers(0, 300, nq)
    centers = rng.normal(size=(300, e))
    q = centers[q_pids] + 0.8 * rng.normal(size=(nq, e))
    g = centers[g_pids] + 0.8 * rng.normal(size=(ng, e))
    q_cam, g_cam = rng.integers(0, 2, nq), rng.integers(0, 3, ng)
    t0 = time.perf_counter()
    r_emb = evaluate_embeddings(q, g, q_pids, g_pids, q_cam, g_cam, metric="euclidean")
    elapsed = time.perf_counter() - t0
    from scipy.spatial.distance import cdist

    dist = cdist(q, g)
    r_mat = evaluate(dist, q_pids, g_pids, q_cam, g_cam)
    for key in ("mAP", "rank1", "rank5", "mINP", "num_valid_queries"):
        assert r_emb[key] == pytest.approx(r_mat[key], abs=1e-6)
    assert 30 < r_emb["mAP"] < 100  # neither trivial nor broken
    assert elapsed < 5.0
    cos = evaluate_embeddings(q, g, q_pids, g_pids, q_cam, g_cam, metric="cosine")
    assert cos["rank1"] > 50
    with pytest.raises(UserError, match="unknown distance metric"):
        evaluate_embeddings(q, g, q_pids, g_pids, q_cam, g_cam, metric="manhattan")


# ---------------------------------------------------------------- poses


def test_translation_and_rotation_errors():
    gt = make_pose(np.eye(3), np.array([1.0, 2.0, 3.0]))
    est = make_pose(np.eye(3), np.array([4.0, 6.0, 3.0]))
    assert pose_errors(est, gt) == (pytest.approx(5.0), pytest.approx(0.0))
    # Identity with rounding noise must not produce NaN (trace slightly above 3).
    assert rotation_error(np.eye(3) * (1 + 1e-12), np.eye(3)) == 0.0


def test_180_degree_rotation():
    r180 = np.diag([-1.0, -1.0, 1.0])
    assert rotation_error(r180, np.eye(3)) == pytest.approx(np.pi)
    # Slightly beyond -1 through rounding: clipped, still pi.
    assert rotation_error(r180 * (1 + 1e-12), np.eye(3)) == pytest.approx(np.pi)


def test_full_angle_not_half_angle():
    # A 0.4 rad error: the reference code's half-angle (0.2 rad) would call it a success.
    gt = make_pose(rot_x(0.3), np.zeros(3))
    est = make_pose(rot_x(0.3) @ rot_x(0.4), np.zeros(3))
    te, re = pose_errors(est, gt)
    assert re == pytest.approx(0.4)
    assert not is_success(te, re)
    assert is_success(te, re / 2)  # what the half-angle formula would have reported
    assert is_success(0.59, 0.29) and not is_success(0.6, 0.1)
    assert is_success(0.7, 0.1, SuccessThresholds(te_m=1.0, re_rad=0.3))
    with pytest.raises(UserError, match="thresholds"):
        SuccessThresholds(te_m=0.0)


def test_summary_counts_failures_by_reason(tmp_path):
    records = [
        {"status": "ok", "te": 0.1, "re": 0.01, "time_s": 0.5},
        {"status": "ok", "te": 0.3, "re": 0.05, "time_s": 0.7},
        {"status": "ok", "te": 2.0, "re": 1.0, "time_s": 0.9},
        {"status": "too_few_objects", "te": None, "re": None, "time_s": 0.1},
    ]
    s = summarize(records)
    assert s["count"] == 4 and s["count_with_pose"] == 3 and s["success_count"] == 2
    assert s["success_rate"] == 50.0
    assert s["count_localizable"] == 3 and s["success_rate_localizable"] == pytest.approx(200 / 3)
    assert s["te_mean"] == pytest.approx(0.8) and s["te_median"] == pytest.approx(0.3)
    assert s["re_median"] == pytest.approx(0.05)
    assert s["failures_by_reason"] == {"pose_error": 1, "too_few_objects": 1}
    assert s["time_median_s"] == pytest.approx(0.6)
    out = tmp_path / "cdf.png"
    plot_error_cdf({"a": records, "b": records[:2]}, out)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_cdf_plot_of_queries_that_all_failed_warns_nothing(tmp_path):
    import warnings

    failed = [{"status": "too_few_objects", "te": None, "re": None, "time_s": 0.1},
              {"status": "no_pose", "te": float("nan"), "re": 0.1, "time_s": 0.2}]
    ok = [{"status": "ok", "te": 0.1, "re": 0.01, "time_s": 0.5}]
    for n, series in enumerate(({"oracle": failed, "random": failed}, {}, {"a": failed, "b": ok})):
        out = tmp_path / f"cdf{n}.png"
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            plot_error_cdf(series, out)
        assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cdf0.png", "cdf1.png", "cdf2.png"]
