"""An example simgen embedder from outside simgen: the mean colour of each object's masked
pixels, as a unit vector (docs/embedders.md).

    simgen localize DATASET --embedder meancolour_embedder:MeanColour          # on PYTHONPATH
    simgen localize DATASET --embedder meancolour_embedder:MeanColour:opponent
    simgen localize DATASET --embedder meancolour                              # installed

Three numbers per object: a weak embedder (objects of one colour look alike, and the lighting
moves the mean), but honest, deterministic and fast, which is what an example needs. It takes
no seed, so simgen passes none.
"""

from __future__ import annotations

import numpy as np

# RGB -> opponent colour space (O1 = (R - G) / sqrt 2, O2 = (R + G - 2B) / sqrt 6,
# O3 = (R + G + B) / sqrt 3): the same colours, rotated so that brightness is one axis.
OPPONENT = np.array([[1.0, -1.0, 0.0], [1.0, 1.0, -2.0], [1.0, 1.0, 1.0]]) / \
    np.sqrt([[2.0], [6.0], [3.0]])
SPACES = ("rgb", "opponent")


class MeanColour:
    """embed(objects) -> (N, 3) float32 unit rows: the mean RGB (0..1) of each object's
    masked crop pixels, in `space` ("rgb" or "opponent", the spec's optional :ARG)."""

    dim = 3

    def __init__(self, space: str = "rgb") -> None:
        if space not in SPACES:
            raise ValueError(f"space {space!r} is not one of {', '.join(SPACES)}")
        self.space = space
        self.name = "meancolour" if space == "rgb" else f"meancolour:{space}"

    def mean_colour(self, obs) -> np.ndarray:
        """The mean colour of one observation's mask pixels (the whole crop if it is empty)."""
        pixels = obs.rgb[obs.mask] if obs.mask.any() else obs.rgb.reshape(-1, 3)
        mean = pixels.reshape(-1, 3).astype(np.float64).mean(axis=0) / 255.0
        return OPPONENT @ mean if self.space == "opponent" else mean

    def embed(self, objects) -> np.ndarray:
        if not objects:
            return np.zeros((0, self.dim), dtype=np.float32)
        rows = np.stack([self.mean_colour(o) for o in objects])
        rows /= np.maximum(np.linalg.norm(rows, axis=1, keepdims=True), 1e-12)
        return rows.astype(np.float32)
