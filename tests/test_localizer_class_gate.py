"""The localizer's class gate: a detection pairs only with memory objects of its class."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from simgen_eval.localize_cmd import LocalizeOptions, localizer_config
from simgen_eval.localizer import LocalizerConfig, class_gated, enumerate_candidates
from simgen_eval.memory import Memory, MemoryConfig, MemoryObject, merge_objects
from simgen_eval.perception import CropLabels


class _Detection:
    def __init__(self, object_class: str | None):
        self.labels = None if object_class is None else CropLabels(object_class, "m", "x")


def _memory_object(*classes: str) -> MemoryObject:
    return MemoryObject(np.zeros((1, 3)), np.zeros((1, 3), np.float32),
                        np.ones((1, 2), np.float32) / np.sqrt(2), (1,) * len(classes),
                        (0,) * len(classes), classes)


def test_pairs_of_other_known_classes_are_infinitely_far():
    dist = np.arange(12, dtype=float).reshape(3, 4) / 10
    memory = Memory([_memory_object("chair"), _memory_object("chair", "chair", "desk"),
                     _memory_object("desk"), _memory_object("")], MemoryConfig())
    gated = class_gated(dist, [_Detection("chair"), _Detection("desk"), _Detection(None)],
                        memory)
    inf = np.inf
    expected = np.array([[0.0, 0.1, inf, 0.3],     # chair: both chairs, and the unknown
                         [inf, inf, 0.6, 0.7],     # desk
                         [0.8, 0.9, 1.0, 1.1]])    # no class: any
    np.testing.assert_array_equal(gated, expected)


def test_a_memory_objects_class_is_its_observations_majority():
    assert _memory_object("chair", "desk", "chair").object_class == "chair"
    assert _memory_object("desk", "chair").object_class == "chair"  # a tie: alphabetical
    assert _memory_object("", "").object_class == "" and _memory_object().object_class == ""
    merged = merge_objects([_memory_object("desk"), _memory_object("chair", "chair")],
                           voxel=0.01, max_embeddings=8)
    assert merged.classes == ("desk", "chair", "chair") and merged.object_class == "chair"


def test_gated_candidates_take_the_nearest_allowed_memory_objects():
    """top_m counts the allowed objects only, and a detection with none drops out."""
    rng = np.random.default_rng(0)
    dist = rng.uniform(0.05, 1.4, size=(5, 6))
    allowed = rng.random((5, 6)) < 0.6
    allowed[4] = False  # detection 4: no memory object of its class
    gated = np.where(allowed, dist, np.inf)
    cfg = LocalizerConfig(top_m=2)
    got = {(c.detections, c.memory) for c in enumerate_candidates(gated, cfg)}
    expected = set()
    top = {d: [int(j) for j in np.argsort(gated[d]) if allowed[d, j]][:2] for d in range(4)}
    for size in range(3, 5):
        for subset in itertools.combinations(range(4), size):
            for choice in itertools.product(*(top[d] for d in subset)):
                if len(set(choice)) == size:
                    expected.add((subset, choice))
    assert got == expected and got
    assert all(4 not in detections for detections, _ in got)


@pytest.mark.parametrize("gate", [False, True])
def test_the_option_reaches_the_localizer(gate):
    assert localizer_config(LocalizeOptions(class_gate=gate)).class_gate is gate
    assert LocalizerConfig().class_gate is False
