"""Named colours and the material constructor shared by the family modules."""

from __future__ import annotations

import numpy as np

from simgen.catalog.model import RGB, Material


def mat(name: str, **colours: RGB) -> Material:
    return Material(name, dict(colours))


OAK, WALNUT, BEECH = (0.70, 0.53, 0.33), (0.38, 0.25, 0.16), (0.80, 0.66, 0.47)
WHITE, OFF_WHITE, BLACK = (0.92, 0.92, 0.90), (0.86, 0.84, 0.80), (0.10, 0.10, 0.11)
GREY, DARK_GREY, CHROME = (0.55, 0.56, 0.58), (0.28, 0.29, 0.30), (0.76, 0.77, 0.79)
BRASS, GREEN_PAINT, RED = (0.72, 0.58, 0.30), (0.30, 0.42, 0.32), (0.62, 0.14, 0.14)
GREY_FABRIC, BLUE_FABRIC = (0.45, 0.46, 0.48), (0.20, 0.30, 0.55)
BEIGE, BROWN_LEATHER, BLACK_LEATHER = (0.82, 0.75, 0.62), (0.45, 0.28, 0.16), (0.13, 0.12, 0.12)
MUSTARD, RUSH = (0.80, 0.62, 0.20), (0.74, 0.64, 0.42)
SCREEN, LEAVES = (0.04, 0.05, 0.07), (0.22, 0.45, 0.20)
SOIL, WARM_LIGHT = (0.24, 0.17, 0.11), (1.0, 0.95, 0.8)



def clip_rgb(rgb: np.ndarray) -> RGB:
    return tuple(float(c) for c in np.clip(rgb, 0.0, 1.0))  # type: ignore[return-value]
