"""The ReID ceilings: ground-truth embedders that see one label of each crop, never its pixels.

    class-oracle       the object's class (desk, mug, ...)
    model-oracle       its model: the mesh (desk/pedestal), which fixes the class
    appearance-oracle  its model and material: everything a crop shows but which instance it is
    oracle             (simgen_eval.embedders) the instance itself: 100 % by construction

An oracle gives every crop with the same label exactly the same code, and different labels
nearly orthogonal ones, so it ranks a query's label-mates first, in a tie at distance exactly 0,
and everything else after them. Its mAP is what an embedder that perfectly knows that label (and
nothing finer) can reach; the ReID metric breaks its ties by seeded random gallery orders, one
per query (simgen_dator.metrics, tie_seed), not by pid. The levels share a seed's orders and each
level's tie group holds the next one's, so class <= model <= appearance <= oracle for any seed.
The gap between appearance-oracle and oracle is the twins: instances of the same model and
material, which no appearance cue can tell apart (only context, such as where they stand or what
the crop margin shows, can; an embedder that sees pixels may therefore score above
appearance-oracle: these are ceilings of the labels, not bounds on embedders).

The labels are an observation's `labels` (simgen_eval.perception.CropLabels): a ReID crop's come from
the set's crops.csv (simgen_eval.reid_table.read_split), a localizer frame's from the dataset's
scene.json by instance id (simgen_eval.perception.sequence_frame_objects); one without them is refused.

Codes: 1024 random signs +-1/32 per label, drawn from (seed, level, a digest of the label). Every
product and partial sum of two such codes is a multiple of 2^-10 below 1 in magnitude, exact in
float32 whatever the summation order, so equal labels are at cosine distance exactly 0 (and the
ties are real ties), different labels at 1 +- 0.03.
"""

from __future__ import annotations

import hashlib

import numpy as np

from simgen.errors import UserError
from simgen_eval.defaults import SEED
from simgen_eval.perception import ObjectObservation

CODE_DIM = 1024  # a power of two: the codes' entries +-1/32 square to exactly 1/1024
LEVELS = {"class": ("object_class",), "model": ("object_class", "model"),
          "appearance": ("object_class", "model", "material")}
_LEVEL_TAG = {"class": 0xC1A55, "model": 0x30DE1, "appearance": 0xA99EA}


def label_of(obs: ObjectObservation, level: str) -> tuple[str, ...]:
    """The label an oracle of `level` sees: (class,), (class, model) or (class, model,
    material); a UserError when the observation carries no labels."""
    if obs.labels is None:
        raise UserError(f"{level}-oracle needs each crop's class, model and material (a ReID "
                        f"set's crops.csv, a dataset's scene.json): instance {obs.instance_id} "
                        f"of {obs.sequence} frame {obs.frame} has none")
    return tuple(getattr(obs.labels, key) for key in LEVELS[level])


def label_code(label: tuple[str, ...], level: str, seed: int) -> np.ndarray:
    """(CODE_DIM,) float32 code of unit norm: random signs / sqrt(CODE_DIM)."""
    digest = hashlib.sha256("\x1f".join(label).encode()).digest()
    words = [int.from_bytes(digest[i:i + 4], "little") for i in range(0, 16, 4)]
    rng = np.random.default_rng([int(seed), _LEVEL_TAG[level], *words])
    signs = rng.integers(0, 2, CODE_DIM).astype(np.float32) * 2.0 - 1.0
    return signs / np.float32(np.sqrt(CODE_DIM))


class LabelOracle:
    """The oracle of one label level (LEVELS): the same code for equal labels. The embedder
    interface of simgen_eval.embedders.Embedder, which registers the three levels (this module does
    not import it, so either may be imported first)."""

    level = "class"

    def __init__(self, seed: int = SEED):
        self.seed = seed
        self.dim = CODE_DIM
        self.name = f"{self.level}-oracle"

    @classmethod
    def create(cls, argument: str | None, seed: int) -> LabelOracle:
        """The registry's constructor: no argument, the run's seed."""
        return cls(seed=seed)

    def embed(self, objects: list[ObjectObservation]) -> np.ndarray:
        """(N, CODE_DIM) float32 unit rows, one label code per observation."""
        if not objects:
            return np.zeros((0, CODE_DIM), dtype=np.float32)
        codes: dict[tuple[str, ...], np.ndarray] = {}
        rows = []
        for obs in objects:
            label = label_of(obs, self.level)
            if label not in codes:
                codes[label] = label_code(label, self.level, self.seed)
            rows.append(codes[label])
        return np.stack(rows)


class ClassOracle(LabelOracle):
    level = "class"


class ModelOracle(LabelOracle):
    level = "model"


class AppearanceOracle(LabelOracle):
    level = "appearance"


# name -> (class, table label, help summary), registered by simgen_eval.embedders as ground truth
ORACLES = {
    "class-oracle": (ClassOracle, "class oracle (ground-truth class)",
                     "ground-truth class: the ceiling without model, material or instance cues"),
    "model-oracle": (ModelOracle, "model oracle (ground-truth model)",
                     "ground-truth model: the ceiling without material or instance cues"),
    "appearance-oracle": (AppearanceOracle, "appearance oracle (ground-truth model + material)",
                          "ground-truth model and material: the ceiling without instance cues"),
}
