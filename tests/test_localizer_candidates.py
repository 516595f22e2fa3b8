"""Best-first enumeration of candidate assignments: the order of a full sort, a cap that drops
only the worst, and lazy selection."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from simgen_eval.localizer import (
    Candidate,
    LocalizerConfig,
    enumerate_candidates,
    iter_candidates,
    select_candidates,
)


def brute_force(dist: np.ndarray, cfg: LocalizerConfig) -> list[tuple]:
    """Every injective assignment of every subset, each detection to one of its top_m nearest
    (within max_distance), sorted by (mean log distance, larger subset first)."""
    n_det, n_mem = dist.shape
    m = min(cfg.top_m, n_mem)
    top = np.argsort(dist, axis=1, kind="stable")[:, :m]
    out = []
    for size in range(cfg.min_objects, min(n_det, cfg.max_subset_size, n_mem) + 1):
        for subset in itertools.combinations(range(n_det), size):
            for choice in itertools.product(*(top[d] for d in subset)):
                if len(set(choice)) < size:
                    continue
                d = dist[list(subset), list(choice)]
                if cfg.max_distance is not None and (d > cfg.max_distance).any():
                    continue
                score = float(np.log(np.maximum(d, cfg.distance_floor)).mean())
                out.append((score, -size, subset, tuple(int(c) for c in choice)))
    out.sort()
    return out


def _key(c: Candidate) -> tuple:
    return (c.detections, c.memory)


@pytest.mark.parametrize("seed", range(4))
def test_best_first_is_the_full_sort(seed):
    rng = np.random.default_rng(seed)
    dist = rng.uniform(0.05, 1.4, size=(6, 7))  # continuous: no ties
    for cfg in (LocalizerConfig(top_m=3), LocalizerConfig(top_m=4, max_subset_size=4),
                LocalizerConfig(top_m=3, max_distance=0.9)):
        expected = brute_force(dist, cfg)
        got = enumerate_candidates(dist, cfg)
        assert [_key(c) for c in got] == [(e[2], e[3]) for e in expected]
        assert [c.score for c in got] == pytest.approx([e[0] for e in expected])
        # A cap keeps the best: the capped list is the head of the full one.
        capped = enumerate_candidates(dist, LocalizerConfig(
            top_m=cfg.top_m, max_subset_size=cfg.max_subset_size, max_distance=cfg.max_distance,
            max_candidates=7))
        assert [_key(c) for c in capped] == [_key(c) for c in got[:7]]


def _three_clear_matches() -> np.ndarray:
    """8 detections x 10 memory objects: detections 0, 1, 2 match memory 0, 1, 2 closely; the
    other five are ambiguous (0.6-0.9 to everything). The best assignment is a 3-subset."""
    rng = np.random.default_rng(7)
    dist = rng.uniform(0.6, 0.9, size=(8, 10))
    for d in range(3):
        dist[d, d] = 0.05
    return dist


def test_a_small_cap_still_scores_the_best_3_subset_with_top_m_5():
    dist = _three_clear_matches()
    capped = enumerate_candidates(dist, LocalizerConfig(top_m=5, max_candidates=20))
    assert len(capped) == 20
    best = capped[0]
    assert best.detections == (0, 1, 2) and best.memory == (0, 1, 2)
    assert best.score == pytest.approx(np.log(0.05))
    # Filling the largest subsets first (grid order) spends a cap of 20 on 5-subsets (56 subsets
    # x 5^5 rank vectors come before any 3-subset). Best first, every kept candidate holds the
    # three clear pairs, plus at most one ambiguous pair (the geometric mean of two is worse).
    for c in capped:
        pairs = set(zip(c.detections, c.memory, strict=True))
        assert {(0, 0), (1, 1), (2, 2)} <= pairs and len(pairs) <= 4
    scores = [c.score for c in capped]
    assert scores == sorted(scores)
    longer = enumerate_candidates(dist, LocalizerConfig(top_m=5, max_candidates=200))
    assert [_key(c) for c in longer[:20]] == [_key(c) for c in capped]


def test_selection_pulls_only_what_it_needs():
    dist = _three_clear_matches()
    pulled = []

    def counted():
        for c in iter_candidates(dist, LocalizerConfig(top_m=5)):
            pulled.append(c)
            yield c

    chosen = select_candidates(counted(), 5)
    assert len(chosen) == 5 and chosen[0].memory == (0, 1, 2)
    assert len(pulled) < 50  # not the 50,000 of the cap
    assert [_key(c) for c in chosen] == [_key(c) for c in select_candidates(
        enumerate_candidates(dist, LocalizerConfig(top_m=5, max_candidates=200)), 5)]


def test_gated_and_empty_enumerations():
    dist = _three_clear_matches()
    gated = enumerate_candidates(dist, LocalizerConfig(top_m=5, max_distance=0.1))
    assert [_key(c) for c in gated] == [((0, 1, 2), (0, 1, 2))]
    assert enumerate_candidates(dist, LocalizerConfig(max_distance=0.01)) == []
    assert enumerate_candidates(dist[:2], LocalizerConfig()) == []  # two detections
