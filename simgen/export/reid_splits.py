"""Splits and triplets: pure functions of identities, crops and a random generator.

Train and test identities are disjoint (instances are split, stratified by class); a test
identity's queries come from the query sequences and its gallery crops from the others."""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass

import numpy as np

from simgen.export.reid_config import ReidExportConfig
from simgen.export.reid_extract import Crop
from simgen.export.reid_format import SPLITS
from simgen.export.reid_sources import Identity

TRAIN, QUERY, GALLERY = SPLITS


def held_out_count(n: int, fraction: float) -> int:
    """How many of a class's n >= 2 identities go to the held-out side: round(fraction x n),
    at least one and at most n - 1, so both sides have the class; fraction 1: all of them (an
    evaluation set), 0: none (a training set)."""
    if fraction >= 1.0 or fraction <= 0.0:
        return n if fraction >= 1.0 else 0
    return min(max(int(np.floor(fraction * n + 0.5)), 1), n - 1)


def split_identities(identities: list[Identity], test_fraction: float,
                     rng: np.random.Generator) -> frozenset[int]:
    """Test pids: per class, round(test_fraction x n) random instances, at least one and at most
    n - 1, so both sides have every class that has two or more instances (test_fraction 1:
    every instance, 0: none)."""
    by_class: dict[str, list[int]] = defaultdict(list)
    for ident in sorted(identities, key=lambda i: i.pid):
        by_class[ident.object_class].append(ident.pid)
    test: list[int] = []
    for object_class in sorted(by_class):
        pids = by_class[object_class]
        if len(pids) == 1:
            n_test = int(rng.random() < test_fraction)
        else:
            n_test = held_out_count(len(pids), test_fraction)
        test.extend(int(p) for p in rng.permutation(pids)[:n_test])
    return frozenset(test)


def assign_test_views(crops: list[Crop], query_sequences: tuple[str, ...]
                      ) -> tuple[list[Crop], list[Crop]]:
    """(query, gallery) crops of one test identity: queries from the query sequences, gallery from
    the others; an identity seen on one side only goes to the gallery whole, as a distractor."""
    query = [c for c in crops if c.sequence in query_sequences]
    gallery = [c for c in crops if c.sequence not in query_sequences]
    if not query or not gallery:
        return [], list(crops)
    return query, gallery


@dataclass(frozen=True)
class Triplet:
    anchor: Crop
    positive: Crop
    negative: Crop
    tier: str  # how hard the negative is: model+material, model, class or any


NEGATIVE_TIERS = ("model+material", "model", "class", "any")


def negative_tier(anchor: Identity, candidates: list[Identity]) -> tuple[str, list[int]]:
    """The hardest non-empty group of other identities: same model and material, same model,
    same class, any."""
    tests = (
        lambda o: o.model == anchor.model and o.material == anchor.material,
        lambda o: o.model == anchor.model,
        lambda o: o.object_class == anchor.object_class,
        lambda o: True,
    )
    others = [o for o in candidates if o.pid != anchor.pid]
    for tier, test in zip(NEGATIVE_TIERS, tests, strict=True):
        pids = [o.pid for o in others if test(o)]
        if pids:
            return tier, pids
    return "any", []


def make_triplets(train_crops: list[Crop], identities: dict[int, Identity], per_anchor: int,
                  rng: np.random.Generator) -> list[Triplet]:
    """`per_anchor` triplets for every train crop whose identity has another crop."""
    by_pid: dict[int, list[Crop]] = defaultdict(list)
    for crop in sorted(train_crops, key=lambda c: c.key):
        by_pid[crop.key.pid].append(crop)
    present = [identities[p] for p in sorted(by_pid)]
    tiers = {ident.pid: negative_tier(ident, present) for ident in present}
    triplets = []
    for pid, crops in by_pid.items():
        tier, negatives = tiers[pid]
        if len(crops) < 2 or not negatives:
            continue
        for n, anchor in enumerate(crops):
            others = crops[:n] + crops[n + 1:]
            for _ in range(per_anchor):
                positive = others[rng.integers(len(others))]
                negative_crops = by_pid[negatives[rng.integers(len(negatives))]]
                negative = negative_crops[rng.integers(len(negative_crops))]
                triplets.append(Triplet(anchor, positive, negative, tier))
    return triplets


def split_crops_of(crops: list[Crop], identities: dict[int, Identity], config: ReidExportConfig,
                   rng: np.random.Generator) -> tuple[dict[str, list[Crop]], list[int]]:
    """Crops by split (sorted by key) and the distractor pids."""
    crops_by_pid: dict[int, list[Crop]] = defaultdict(list)
    for crop in crops:
        crops_by_pid[crop.key.pid].append(crop)
    seen = [identities[pid] for pid in sorted(crops_by_pid)]
    test_pids = split_identities(seen, config.test_fraction, rng)
    split_crops: dict[str, list[Crop]] = {split: [] for split in SPLITS}
    distractors = []
    for pid in sorted(crops_by_pid):
        if pid not in test_pids:
            split_crops[TRAIN].extend(crops_by_pid[pid])
            continue
        query, gallery = assign_test_views(crops_by_pid[pid], config.query_sequences)
        if not query:
            distractors.append(pid)
        split_crops[QUERY].extend(query)
        split_crops[GALLERY].extend(gallery)
    for split_list in split_crops.values():
        split_list.sort(key=lambda c: c.key)
    return split_crops, distractors

