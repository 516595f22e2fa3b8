"""Market-1501 style ReID evaluation: mAP, CMC (rank-k) and mINP, in percent.

Protocol (as in fast-reid / torchreid):

- each query ranks the whole gallery by distance, smallest first;
- gallery items with the same pid AND the same camid as the query are removed from its ranking
  (camid = sequence: a view from the query's own sequence of the same object is "too easy");
  items with the same camid but another pid stay (they are valid distractors);
- a query with no remaining true match is skipped; if no query is valid a UserError is raised.

Tie rule: the gallery is ranked with a stable sort, so items at exactly equal distance keep
their gallery order (lower gallery index first): rank(j) = #{i: d_i < d_j} + #{i < j: d_i = d_j}.
The result is deterministic for a given gallery order, and a tie between a match and a non-match
goes to whichever comes first in the gallery, neither in the query's favour nor against it. So
with ties, mAP and CMC depend on the gallery order; without ties they do not. A distance that
saturates (e.g. 1 - cosine of hard histograms with no bin in common, exactly 1.0) ties often:
simgen_eval.embedders' colour histogram is smoothed for that reason, and `python bench/reid_ties.py R`
counts the ties and the mAP spread over gallery orders. Callers who want a pessimistic rule can
order their gallery so that non-matches come first.

tie_seed: with an integer, ties are broken by a seeded random order of the gallery instead, one
per query (`tie_priorities`: query i's is drawn from (tie_seed, i), so no figure depends on
CHUNK): rank(j) = #{i: d_i < d_j} + #{i: d_i = d_j, p_i < p_j}, p that query's permutation. The
figures are then what a uniformly random tie-break gives, on average over seeds, rather than
whatever the gallery's order (a ReID set's: by pid) happens to favour; an order per query rather
than one shared by all keeps one seed's figures close to that average (a shared order would put
the same tied crop first for every query of a class). Embedders whose codes are equal by design
need it: the ground-truth oracles of simgen_eval.oracles put every crop of a class (or model, or model +
material) at distance exactly 0, where the gallery order would rank the lower pids first.

Whether to use it for every embedder: without a tie it changes nothing, bit for bit (an item's
rank counts only strictly nearer items, and the sums run in the same order), so eval's ReID
tables (simgen_eval.reid_table, `simgen evaluate`) use it for every embedder, with TIE_SEED. The
function's default stays the gallery order, so that every caller that has not asked for the
random order (simgen_dator.train's evaluation, bench/reid_ties.py's "mAP (given order)" of the hard
histogram's ties in bench/results/reid_ties.md) keeps its figures.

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

CHUNK = 512  # queries per block: 512 x 10,000 floats is 20 MB
TIE_SEED = 0  # the seed of the random gallery orders that break ties where a caller asks for them


def tie_priorities(seed: int, queries: range, num_gallery: int) -> np.ndarray:
    """(len(queries), num_gallery) int64: row r a random permutation of range(num_gallery), drawn
    from (seed, query index), that ranks tied gallery items (lowest priority first)."""
    rows = [np.random.default_rng([int(seed), 0x71E5, q]).permutation(num_gallery)
            for q in queries]
    return np.stack(rows) if rows else np.zeros((0, num_gallery), np.int64)


def _check_ids(name: str, ids, n: int) -> np.ndarray:
    arr = np.asarray(ids)
    if arr.ndim != 1 or arr.shape[0] != n:
        raise UserError(f"{name} must be a 1-D array of length {n}, got shape {arr.shape}")
    return arr


def _same_pid_ranks(dist: np.ndarray, qp: np.ndarray, gp: np.ndarray, groups: np.ndarray,
                    group_start: np.ndarray, prio: np.ndarray | None = None
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For each query row, the gallery items with its pid: (row, 0-based rank in the stable
    distance order, gallery index), sorted by row then rank.

    Only these items enter the metrics, so rather than sorting whole rows we count, for each of
    them, the items ahead of it: rank(j) = #{i: d_i < d_j} + #{i < j: d_i == d_j}, which is
    exactly its position in a stable sort. That costs (pid group size) x (gallery) comparisons
    a query instead of a sort, ~5x less for ReID-sized groups; rows with big groups fall back
    to the sort. `prio` (rows x gallery), when given, replaces the gallery index in ties."""
    c, ng = dist.shape
    sizes = group_start[qp + 1] - group_start[qp]
    m = int(sizes.max()) if c else 0
    if m == 0:
        return (np.zeros(0, np.int64),) * 3
    if m > 64:  # few identities, many views: sorting is cheaper
        order = (np.argsort(dist, axis=1, kind="stable") if prio is None
                 else np.lexsort((prio, dist), axis=1))
        rows, pos = np.nonzero(gp[order] == qp[:, None])
        return rows, pos, order[rows, pos]
    slot = np.arange(m)
    valid = slot[None, :] < sizes[:, None]  # (c, m)
    idx = np.where(valid, group_start[qp][:, None] + slot[None, :], 0)
    gal = np.where(valid, groups[np.minimum(idx, len(groups) - 1)], 0)  # (c, m) gallery ids
    vals = np.take_along_axis(dist, gal, axis=1)
    ranks = np.empty((c, m), dtype=np.int64)
    step = max(1, (1 << 25) // max(m * ng, 1))  # keep the (rows, m, ng) temporaries ~32 MB
    col = np.arange(ng)
    for a in range(0, c, step):
        b = min(c, a + step)
        d = dist[a:b, None, :]
        v = vals[a:b, :, None]
        if prio is None:
            ahead = col[None, None, :] < gal[a:b, :, None]
        else:
            ahead = prio[a:b, None, :] < np.take_along_axis(prio[a:b], gal[a:b], 1)[:, :, None]
        ranks[a:b] = (d < v).sum(-1) + ((d == v) & ahead).sum(-1)
    rows = np.repeat(np.arange(c), sizes)
    rank_v, gal_v = ranks[valid], gal[valid]
    key = np.lexsort((rank_v, rows))
    return rows[key], rank_v[key], gal_v[key]


def _evaluate_blocks(block_dist: Callable[[int, int], np.ndarray], nq: int, ng: int,
                     q_pids, g_pids, q_camids, g_camids, max_rank: int,
                     tie_seed: int | None = None) -> dict:
    if nq == 0 or ng == 0:
        raise UserError(f"ReID evaluation needs queries and a gallery (got {nq} x {ng})")
    if max_rank < 1:
        raise UserError(f"max_rank must be >= 1, got {max_rank}")
    q_pids = _check_ids("q_pids", q_pids, nq)
    g_pids = _check_ids("g_pids", g_pids, ng)
    q_camids = _check_ids("q_camids", q_camids, nq)
    g_camids = _check_ids("g_camids", g_camids, ng)

    # Small dense codes: the per-block gathers on int32 are cheaper than on arbitrary ids.
    pid_values, pid_code = np.unique(np.concatenate([q_pids, g_pids]), return_inverse=True)
    qp, gp = pid_code[:nq].astype(np.int32), pid_code[nq:].astype(np.int32)
    cam_values, cam_code = np.unique(np.concatenate([q_camids, g_camids]), return_inverse=True)
    qc, gc = cam_code[:nq].astype(np.int32), cam_code[nq:].astype(np.int32)

    # gallery indices grouped by pid code: group k is groups[group_start[k]:group_start[k+1]]
    groups = np.argsort(gp, kind="stable")
    group_start = np.searchsorted(gp[groups], np.arange(len(pid_values) + 1))

    n_cmc = max(10, max_rank)
    cmc_hits = np.zeros(n_cmc, dtype=np.int64)
    ap_sum = inp_sum = 0.0
    n_valid = 0
    for start in range(0, nq, CHUNK):
        stop = min(start + CHUNK, nq)
        dist = np.asarray(block_dist(start, stop))  # float32 sorts ~20% faster than float64
        c = stop - start
        if np.isnan(dist).any():
            raise UserError(f"distance matrix has NaN entries (queries {start}..{stop - 1})")
        prio = None if tie_seed is None else tie_priorities(tie_seed, range(start, stop), ng)
        rows, pos, gal = _same_pid_ranks(dist, qp[start:stop], gp, groups, group_start, prio)
        if rows.size == 0:
            continue
        excluded = gc[gal] == qc[start + rows]
        # excluded items ranked before each item of the same row
        ex_before = np.cumsum(excluded) - excluded
        first_of_row = np.r_[0, np.flatnonzero(np.diff(rows)) + 1]
        row_len = np.diff(np.r_[first_of_row, rows.size])
        ex_before = ex_before - np.repeat(ex_before[first_of_row], row_len)
        keep = ~excluded
        m_rows = rows[keep]
        if m_rows.size == 0:
            continue
        kept_rank = (pos[keep] + 1 - ex_before[keep]).astype(np.float64)  # 1-based, filtered
        n_rel = np.bincount(m_rows, minlength=c)
        # 1-based index of each match among its row's matches
        m_first = np.r_[0, np.flatnonzero(np.diff(m_rows)) + 1]
        m_len = np.diff(np.r_[m_first, m_rows.size])
        match_idx = np.arange(m_rows.size) - np.repeat(m_first, m_len) + 1
        valid = n_rel > 0
        n_valid += int(valid.sum())
        # AP: precision at each true match, averaged over the true matches.
        ap = np.bincount(m_rows, weights=match_idx / kept_rank, minlength=c)
        ap_sum += float((ap[valid] / n_rel[valid]).sum())
        # CMC: rank of the first true match; INP: of the last (the hardest).
        first = kept_rank[m_first]
        last = kept_rank[m_first + m_len - 1]
        cmc_hits += (first[:, None] <= np.arange(1, n_cmc + 1)[None, :]).sum(axis=0)
        inp_sum += float((m_len / last).sum())
    if n_valid == 0:
        raise UserError("no query has a valid gallery match (same pid in another sequence)")
    del pid_values, cam_values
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


def evaluate(distmat: np.ndarray, q_pids, g_pids, q_camids, g_camids, max_rank: int = 10,
             tie_seed: int | None = None) -> dict:
    """Metrics of a (num_query, num_gallery) distance matrix; see the module doc (tie_seed:
    None ranks ties in gallery order, an integer in that seed's random gallery orders).

    Returns mAP, rank1, rank5, rank10, mINP (percent), num_valid_queries and cmc (the CMC curve
    up to max_rank, percent)."""
    distmat = np.asarray(distmat)
    if distmat.ndim != 2:
        raise UserError(f"distmat must be 2-D (queries x gallery), got shape {distmat.shape}")
    nq, ng = distmat.shape
    return _evaluate_blocks(lambda a, b: distmat[a:b], nq, ng, q_pids, g_pids, q_camids,
                            g_camids, max_rank, tie_seed)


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
                        g_camids, metric: str = "cosine", max_rank: int = 10,
                        tie_seed: int | None = None) -> dict:
    """`evaluate` on distances computed block by block from features (never the full matrix)."""
    q_feats = np.asarray(q_feats)
    g_feats = np.asarray(g_feats)
    if q_feats.ndim != 2 or g_feats.ndim != 2 or q_feats.shape[1] != g_feats.shape[1]:
        raise UserError(f"feature arrays must be (N, E) with the same E, got {q_feats.shape} "
                        f"and {g_feats.shape}")
    pairwise_distance(q_feats[:1], g_feats[:1], metric)  # validates the metric name up front
    return _evaluate_blocks(lambda a, b: pairwise_distance(q_feats[a:b], g_feats, metric),
                            q_feats.shape[0], g_feats.shape[0], q_pids, g_pids, q_camids,
                            g_camids, max_rank, tie_seed)
