"""Rigid-consistency pruning of candidate assignments (centroid distances are preserved by a
rigid motion, up to the objects' radii) on hand-made centroids, and in the localizer."""

from __future__ import annotations

import numpy as np
import pytest

from simgen.errors import UserError
from simgen.options import check_options
from simgen_eval.localizer import (
    Candidate,
    LocalizerConfig,
    centroid_radius,
    consistent_core,
    prune_candidates,
    rigid_violations,
)


def _rigid(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    if np.linalg.det(q) < 0:
        q[:, 0] *= -1
    return q, rng.normal(size=3) * 5


def test_centroid_radius_by_hand():
    c, r = centroid_radius(np.array([[0.0, 0, 0], [2, 0, 0], [1, 3, 0], [1, -3, 0]]))
    assert np.allclose(c, [1, 0, 0]) and r == pytest.approx(3.0)


def test_a_rigid_motion_of_centroids_passes():
    rng = np.random.default_rng(0)
    det = rng.uniform(-3, 3, size=(6, 3))
    rot, t = _rigid(rng)
    mem = det @ rot.T + t
    zeros = np.zeros(6)
    assert not rigid_violations(det, zeros, mem, zeros, 1e-9).any()
    # Partial views: each detection centroid moved by up to its object's radii still passes.
    radii = rng.uniform(0.1, 0.5, size=6)
    step = rng.normal(size=(6, 3))
    shifted = det + step / np.linalg.norm(step, axis=1, keepdims=True) * radii[:, None] * 0.99
    assert not rigid_violations(shifted, radii / 2, mem, radii / 2, 0.0).any()


def test_distorted_distances_are_flagged_by_hand():
    det = np.array([[0.0, 0, 0], [3, 0, 0]])
    radii = np.array([0.2, 0.2])
    # |3 - 5| = 2 > 0.2 + 0.2 (det) + 0.2 + 0.2 (mem) + 0.1 = 0.9: one of the pairs is wrong
    bad = rigid_violations(det, radii, np.array([[10.0, 0, 0], [10, 5, 0]]), radii, 0.1)
    assert bad.tolist() == [[False, True], [True, False]]
    # |3 - 3.85| = 0.85 <= 0.9: consistent; |3 - 3.95| = 0.95 > 0.9: not
    ok = rigid_violations(det, radii, np.array([[10.0, 0, 0], [10, 3.85, 0]]), radii, 0.1)
    assert not ok.any()
    assert rigid_violations(det, radii, np.array([[10.0, 0, 0], [10, 3.95, 0]]), radii,
                            0.1).any()


def test_a_wrong_assignment_is_pruned_to_its_consistent_pairs():
    rng = np.random.default_rng(1)
    det = np.array([[0.0, 0, 0], [4, 0, 0], [0, 3, 0], [4, 3, 1]])
    rot, t = _rigid(rng)
    mem = det @ rot.T + t
    wrong = mem.copy()
    wrong[2] = mem[0] + (mem[2] - mem[0]) * 2.5  # the third detection paired with a far object
    zeros = np.zeros(4)
    bad = rigid_violations(det, zeros, wrong, zeros, 0.05)
    assert bad[2].sum() >= 2 and not bad[np.ix_([0, 1, 3], [0, 1, 3])].any()
    assert consistent_core(bad, np.zeros(4)) == [0, 1, 3]
    # Two pairs that contradict each other only: the one with the larger embedding distance goes.
    two = np.array([[False, True], [True, False]])
    assert consistent_core(two, np.array([0.2, 0.7])) == [0]
    assert consistent_core(two, np.array([0.9, 0.7])) == [1]


def test_prune_candidates_drops_pairs_and_duplicates():
    # 3 detections x 3 memory objects; the pair (2, 2) contradicts both others.
    n_mem = 3
    dist = np.full((3, 3), 0.5)
    viol = np.zeros((9, 9), dtype=bool)
    for other in (0 * n_mem + 0, 1 * n_mem + 1):
        viol[2 * n_mem + 2, other] = viol[other, 2 * n_mem + 2] = True
    full = Candidate(-1.0, (0, 1, 2), (0, 1, 2))
    core = Candidate(-0.9, (0, 1), (0, 1))  # what `full` reduces to: a duplicate
    other = Candidate(-0.8, (0, 1, 2), (1, 0, 2))  # no violations among its pairs
    kept, pruned = prune_candidates([full, core, other], viol, dist)
    assert kept == [Candidate(-1.0, (0, 1), (0, 1)), other] and pruned == 1


@pytest.mark.parametrize("bad", [-0.1, float("nan"), float("inf")])
def test_rigid_tolerance_must_be_finite_and_non_negative(bad):
    with pytest.raises(UserError, match="rigid_tolerance"):
        check_options(LocalizerConfig(rigid_tolerance=bad))
