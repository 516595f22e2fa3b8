"""Interchangeable object embedders behind one interface (DESIGN.md section 6).

    oracle        ground-truth identity: the upper bound that isolates registration
    random        a fresh random unit vector per observation: the lower bound
    colorhist     joint HSV histogram of the masked colour pixels
    random-vit    a randomly initialised ViT-S/16 (dator.vit) on the colour crop, CLS token
    dator:CKPT    a trained DATOR checkpoint, via dator.load(CKPT).embed(rgb, depth)

Every embedder returns (N, E) float32 rows of unit L2 norm, deterministic for a given seed.
"""

from __future__ import annotations

import functools
import zlib
from dataclasses import dataclass

import numpy as np

from eval.perception import ObjectObservation
from simgen.errors import UserError

KNOWN = ("oracle", "random", "colorhist", "random-vit", "dator:CKPT")


def _normalize(x: np.ndarray) -> np.ndarray:
    x = np.asarray(x, dtype=np.float32)
    return x / np.maximum(np.linalg.norm(x, axis=1, keepdims=True), 1e-12)


class Embedder:
    """Base class: `embed(objects) -> (N, E)` float32, unit rows."""

    name: str = "?"
    dim: int = 0

    def embed(self, objects: list[ObjectObservation]) -> np.ndarray:
        raise NotImplementedError

    def _empty(self) -> np.ndarray:
        return np.zeros((0, self.dim), dtype=np.float32)


@dataclass
class OracleEmbedder(Embedder):
    """A pseudo-random code per ground-truth id (seeded by (seed, id)): the same id always gives
    the same vector (distance 0), two ids give nearly orthogonal vectors (distance ~ sqrt 2,
    +- 0.05 at dim 1024)."""

    seed: int = 0
    dim: int = 1024
    name: str = "oracle"

    def embed(self, objects):
        if not objects:
            return self._empty()
        codes = [np.random.default_rng([self.seed, 0x0AC1E, int(o.instance_id)])
                 .standard_normal(self.dim) for o in objects]
        return _normalize(np.stack(codes))


@dataclass
class RandomEmbedder(Embedder):
    """A random unit vector per observation, keyed by (seed, sequence, frame, id) so the result
    does not depend on call order."""

    seed: int = 0
    dim: int = 128
    name: str = "random"

    def embed(self, objects):
        if not objects:
            return self._empty()
        rows = []
        for o in objects:
            key = [self.seed, 0x5EED, zlib.crc32(o.sequence.encode()), o.frame + 1,
                   int(o.instance_id), *o.bbox]
            rows.append(np.random.default_rng(key).standard_normal(self.dim))
        return _normalize(np.stack(rows))


@dataclass
class ColorHistEmbedder(Embedder):
    """Joint HSV histogram (h_bins x s_bins x v_bins) of the masked colour pixels, square-rooted
    (Hellinger, so L2 distances behave like a histogram distance) and L2-normalised."""

    h_bins: int = 12
    s_bins: int = 4
    v_bins: int = 4
    name: str = "colorhist"

    @property
    def dim(self) -> int:  # type: ignore[override]
        return self.h_bins * self.s_bins * self.v_bins

    def embed(self, objects):
        import cv2

        if not objects:
            return self._empty()
        rows = []
        for o in objects:
            hsv = cv2.cvtColor(np.ascontiguousarray(o.rgb), cv2.COLOR_RGB2HSV)
            hist = cv2.calcHist([hsv], [0, 1, 2], o.mask.astype(np.uint8),
                                [self.h_bins, self.s_bins, self.v_bins], [0, 180, 0, 256, 0, 256])
            rows.append(np.sqrt(hist.ravel() / max(float(hist.sum()), 1.0)))
        return _normalize(np.stack(rows))


def _resize_crops(objects: list[ObjectObservation], size: tuple[int, int], depth: bool = False
                  ) -> np.ndarray:
    """(N, H, W, 3) uint8 colour crops (or (N, H, W) float32 depth crops), background kept."""
    import cv2

    h, w = size
    if depth:
        return np.stack([cv2.resize(o.depth, (w, h), interpolation=cv2.INTER_NEAREST)
                         for o in objects])
    return np.stack([cv2.resize(o.rgb, (w, h), interpolation=cv2.INTER_LINEAR) for o in objects])


@functools.lru_cache(maxsize=2)
def _random_vit(seed: int, img_size: tuple[int, int]):
    """The seeded random ViT-S/16, built once per process (its init takes seconds on CPU)."""
    import torch

    try:
        from dator.vit import VisionTransformer
    except ImportError as exc:
        raise UserError(f"embedder random-vit needs dator/vit.py ({exc})") from None
    with torch.random.fork_rng(devices=[]):  # leaves the caller's global torch RNG untouched
        torch.manual_seed(seed)
        model = VisionTransformer(img_size=img_size, patch_size=16, in_chans=3, embed_dim=384,
                                  depth=12, num_heads=6)
    return model.eval()


class RandomViTEmbedder(Embedder):
    """CLS token of a randomly initialised ViT-S/16 (dator.vit.VisionTransformer) on the colour
    crop resized to img_size, ImageNet-normalised. Weights come from torch.manual_seed(seed)
    inside torch.random.fork_rng(), so the global torch RNG is left untouched."""

    name = "random-vit"

    def __init__(self, seed: int = 0, img_size: tuple[int, int] = (256, 128), batch: int = 32):
        self.model = _random_vit(seed, tuple(img_size))
        self.img_size = img_size
        self.batch = batch
        self.dim = 384

    def embed(self, objects):
        import torch

        if not objects:
            return self._empty()
        crops = _resize_crops(objects, self.img_size).astype(np.float32) / 255.0
        mean = np.array([0.485, 0.456, 0.406], np.float32)
        std = np.array([0.229, 0.224, 0.225], np.float32)
        x = torch.from_numpy(((crops - mean) / std).transpose(0, 3, 1, 2).copy())
        out = []
        with torch.inference_mode():
            for i in range(0, len(x), self.batch):
                out.append(self.model.forward_features(x[i:i + self.batch])[:, 0].float().numpy())
        return _normalize(np.concatenate(out))


class DatorEmbedder(Embedder):
    """A trained DATOR checkpoint: dator.load(ckpt).embed(rgb_crops, depth_crops).

    rgb_crops: list of (h, w, 3) uint8; depth_crops: list of (h, w) float32 metres (the model
    resizes and normalises them itself)."""

    def __init__(self, checkpoint: str):
        from pathlib import Path

        if not Path(checkpoint).is_file():
            raise UserError(f"DATOR checkpoint not found: {checkpoint}")
        try:
            import dator

            load = getattr(dator, "load", None)
            if load is None:
                # An editable install made before dator/__init__.py existed maps `dator` as a
                # namespace package (no `load`); its submodule still has the API.
                from dator.embed import load
        except ImportError as exc:
            raise UserError(f"embedder dator:CKPT needs the dator package ({exc})") from None
        self.model = load(checkpoint)
        self.name = f"dator:{checkpoint}"
        self.dim = 0

    def embed(self, objects):
        if not objects:
            return np.zeros((0, max(self.dim, 1)), dtype=np.float32)
        focal = None
        if getattr(self.model, "needs_focal", False):
            if any(o.focal_px is None for o in objects):
                raise UserError(f"{self.name} needs each object's camera focal length (focal_px)")
            focal = [o.focal_px for o in objects]
        feats = self.model.embed([o.rgb for o in objects], [o.depth for o in objects],
                                 focal_px=focal)
        if hasattr(feats, "detach"):
            feats = feats.detach().cpu().numpy()
        feats = np.asarray(feats, dtype=np.float32)
        if feats.ndim != 2 or feats.shape[0] != len(objects):
            raise UserError(f"dator embed returned shape {feats.shape} for {len(objects)} crops")
        self.dim = feats.shape[1]
        return _normalize(feats)


def make_embedder(spec: str, seed: int = 0) -> Embedder:
    """Embedder from its command-line name; unknown names are a UserError listing known ones."""
    if spec == "oracle":
        return OracleEmbedder(seed=seed)
    if spec == "random":
        return RandomEmbedder(seed=seed)
    if spec == "colorhist":
        return ColorHistEmbedder()
    if spec == "random-vit":
        return RandomViTEmbedder(seed=seed)
    if spec.startswith("dator:") and len(spec) > len("dator:"):
        return DatorEmbedder(spec[len("dator:"):])
    raise UserError(f"unknown embedder {spec!r} (known: {', '.join(KNOWN)})")
