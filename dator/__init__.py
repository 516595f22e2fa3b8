"""DATOR: dual-path RGB + depth transformer for object-instance ReID (paper section 3.1). The
folder dator/ installs as the package simgen_dator.

    simgen_dator.load(checkpoint) -> Embedder; .embed(rgb_crops, depth_crops, mode="full") -> (N, E)
    simgen_dator.train.train(reid_root, "tiny", out_dir)           training (also `simgen train`)
    simgen_dator.config.get_config("tiny" | "paper")               configurations

`import simgen_dator` is cheap: torch is imported only when a model is built or loaded.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from simgen_dator.config import DatorConfig
    from simgen_dator.embed import Embedder

__all__ = ["load"]


def load(path: str | Path, config: str | DatorConfig | None = None, device: str = "cpu"
         ) -> Embedder:
    """Embedder from a DATOR checkpoint; see simgen_dator.embed.load."""
    from simgen_dator.embed import load as _load

    return _load(path, config=config, device=device)
