"""Market-1501 style ReID evaluation: mAP, CMC (rank-k) and mINP, in percent.

Protocol (as in fast-reid / torchreid):

- each query ranks the whole gallery by distance, smallest first;
- gallery items with the same pid AND the same camid as the query are removed from its ranking
  (camid = sequence: a view from the query's own sequence of the same object is "too easy");
  items with the same camid but another pid stay (they are valid distractors);
- a query with no remaining true match is skipped; if no query is valid a UserError is raised.

Ties: the gallery is sorted with a stable sort, so items at equal distance keep their gallery
order (lower gallery index first). The result is therefore deterministic, and a tie between a
match and a non-match is resolved by gallery order, not in the query's favour. Callers who want a
pessimistic tie rule can order their gallery accordingly.

Definitions, per valid query, over the filtered ranking (ranks 1-based):
    AP  = mean over true matches j of (matches within ranks <= r_j) / r_j
    CMC@k = 1 if the first true match has rank <= k
    INP = (number of true matches) / (rank of the last true match)
and the reported numbers are their means over valid queries, times 100.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from simgen.errors import UserError

CHUNK = 512  # queries per block: 512 x 10,000 floats is 20 MB (the stable sort dominates)


def _check_ids(name: str, ids, n: int) -> np.ndarray:
    arr = np.asarray(ids)
    if arr.ndim != 1 or arr.shape[0] != n:
        raise UserError(f"{name} must be a 1-D array of length {n}, got shape {arr.shape}")
    return arr


def _evaluate_blocks(block_dist: Callable[[int, int], np.ndarray], nq: int, ng: int,
                     q_pids, g_pids, q_camids, g_camids, max_rank: int) -> dict:
    if nq == 0 or ng == 0:
        raise UserError(f"ReID evaluation needs queries and a gallery (got {nq} x {ng})")
    if max_rank < 1:
        raise UserError(f"max_rank must be >= 1, got {max_rank}")
    q_pids = _check_ids("q_pids", q_pids, nq)
    g_pids = _check_ids("g_pids", g_pids, ng)
    q_camids = _check_ids("q_camids", q_camids, nq)
    g_camids = _check_ids("g_camids", g_camids, ng)

    ranks_out = sorted({1, 5, 10, max_rank})
    cmc_hits = np.zeros(max(ranks_out), dtype=np.int64)
    ap_sum = inp_sum = 0.0
    n_valid = 0
    for start in range(0, nq, CHUNK):
        stop = min(start + CHUNK, nq)
        dist = np.asarray(block_dist(start, stop))  # float32 sorts ~20% faster than float64
        order = np.argsort(dist, axis=1, kind="stable")
        same_pid = g_pids[order] == q_pids[start:stop, None]
        same_cam = g_camids[order] == q_camids[start:stop, None]
        keep = ~(same_pid & same_cam)
        match = same_pid & keep
        # 1-based rank among kept items (at kept positions), and matches seen so far.
        kept_rank = np.cumsum(keep, axis=1, dtype=np.int32)
        cum_match = np.cumsum(match, axis=1, dtype=np.int32)
        n_rel = cum_match[:, -1]
        valid = n_rel > 0
        if not valid.any():
            continue
        match, kept_rank = match[valid], kept_rank[valid]
        cum_match, n_rel = cum_match[valid], n_rel[valid]
        rows = np.arange(match.shape[0])
        n_valid += match.shape[0]
        # AP: precision at each true match, averaged over the true matches.
        precision = np.where(match, cum_match / np.maximum(kept_rank, 1), 0.0)
        ap_sum += float((precision.sum(axis=1) / n_rel).sum())
        # CMC: rank of the first true match.
        first = kept_rank[rows, np.argmax(match, axis=1)]
        for k in range(cmc_hits.shape[0]):
            cmc_hits[k] += int((first <= k + 1).sum())
        # INP: the hardest (last) true match.
        last_pos = match.shape[1] - 1 - np.argmax(match[:, ::-1], axis=1)
        inp_sum += float((n_rel / kept_rank[rows, last_pos]).sum())
    if n_valid == 0:
        raise UserError("no query has a valid gallery match (same pid in another sequence)")
    cmc = 100.0 * cmc_hits / n_valid
    out = {
        "mAP": 100.0 * ap_sum / n_valid,
        "mINP": 100.0 * inp_sum / n_valid,
        "num_valid_queries": n_valid,
        "cmc": cmc[:max_rank].tolist(),
    }
    for k in (1, 5, 10):
        out[f"rank{k}"] = float(cmc[k - 1])
    return out


def evaluate(distmat: np.ndarray, q_pids, g_pids, q_camids, g_camids, max_rank: int = 10
             ) -> dict:
    """Metrics of a (num_query, num_gallery) distance matrix; see the module doc.

    Returns mAP, rank1, rank5, rank10, mINP (percent), num_valid_queries and cmc (the CMC curve
    up to max_rank, percent)."""
    distmat = np.asarray(distmat)
    if distmat.ndim != 2:
        raise UserError(f"distmat must be 2-D (queries x gallery), got shape {distmat.shape}")
    nq, ng = distmat.shape
    return _evaluate_blocks(lambda a, b: distmat[a:b], nq, ng, q_pids, g_pids, q_camids,
                            g_camids, max_rank)


def pairwise_distance(q: np.ndarray, g: np.ndarray, metric: str = "cosine") -> np.ndarray:
    """(len(q), len(g)) distances: cosine = 1 - cos similarity, euclidean = L2 distance."""
    q = np.asarray(q, dtype=np.float32)
    g = np.asarray(g, dtype=np.float32)
    if metric == "cosine":
        qn = q / np.maximum(np.linalg.norm(q, axis=1, keepdims=True), 1e-12)
        gn = g / np.maximum(np.linalg.norm(g, axis=1, keepdims=True), 1e-12)
        return 1.0 - qn @ gn.T
    if metric == "euclidean":
        sq = (q * q).sum(1)[:, None] + (g * g).sum(1)[None, :] - 2.0 * (q @ g.T)
        return np.sqrt(np.maximum(sq, 0.0))
    raise UserError(f"unknown distance metric {metric!r} (one of cosine, euclidean)")


def evaluate_embeddings(q_feats: np.ndarray, g_feats: np.ndarray, q_pids, g_pids, q_camids,
                        g_camids, metric: str = "cosine", max_rank: int = 10) -> dict:
    """`evaluate` on distances computed block by block from features (never the full matrix)."""
    q_feats = np.asarray(q_feats)
    g_feats = np.asarray(g_feats)
    if q_feats.ndim != 2 or g_feats.ndim != 2 or q_feats.shape[1] != g_feats.shape[1]:
        raise UserError(f"feature arrays must be (N, E) with the same E, got {q_feats.shape} "
                        f"and {g_feats.shape}")
    pairwise_distance(q_feats[:1], g_feats[:1], metric)  # validates the metric name up front
    return _evaluate_blocks(lambda a, b: pairwise_distance(q_feats[a:b], g_feats, metric),
                            q_feats.shape[0], g_feats.shape[0], q_pids, g_pids, q_camids,
                            g_camids, max_rank)
