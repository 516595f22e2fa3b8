"""Interchangeable object embedders behind one interface, and their registry.

    oracle        ground-truth identity: the upper bound that isolates registration
    random        a fresh random unit vector per observation: the lower bound
    colorhist     smoothed joint HSV histogram of the masked colour pixels
    random-vit    a randomly initialised ViT-S/16 (simgen_dator.vit) on the colour crop, CLS token
    dator:CKPT    a trained DATOR checkpoint, via simgen_dator.load(CKPT).embed(rgb, depth)
    class-oracle, model-oracle, appearance-oracle
                  the ReID ceilings: a crop's ground-truth class, model, model + material
                  (simgen_eval.oracles)

Every embedder returns (N, E) float32 rows of unit L2 norm, deterministic for a given seed.
Each class is registered with `@register_embedder` next to its implementation; `make_embedder`,
the `simgen localize` help, the bench suites' lists and the ReID table all read the registry
(`list_embedders`, `embedder_info`), so a new embedder is one decorated class.

Specs the registry does not hold are tried as plugins (simgen_eval.embedder_plugins): the name of a
`simgen.embedders` entry point, or MODULE:FACTORY[:ARG] of an importable module
(docs/embedders.md).
"""

from __future__ import annotations

import functools
import zlib
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from simgen.errors import UserError
from simgen_eval import embedder_plugins as plugins
from simgen_eval.defaults import SEED
from simgen_eval.perception import ObjectObservation


@dataclass(frozen=True)
class EmbedderInfo:
    """A registry entry: how an embedder is named, described and built.

    name: the command-line name (with `argument`, the spec is NAME:ARGUMENT, e.g. dator:CKPT).
    label: the row label in ReID tables. summary: one line for help texts.
    ground_truth: it reads ground truth (the oracles): a ceiling, marked as ground truth in
        ReID tables, never a baseline.
    table_baseline: a row of the ReID table (Table 3) by default."""

    name: str
    label: str
    summary: str
    create: Callable[[str | None, int], Embedder]  # (argument, seed) -> embedder
    argument: str | None = None
    ground_truth: bool = False
    table_baseline: bool = False

    @property
    def spec(self) -> str:
        return f"{self.name}:{self.argument}" if self.argument else self.name


_REGISTRY: dict[str, EmbedderInfo] = {}


def register_embedder(name: str, *, label: str, summary: str, argument: str | None = None,
                      ground_truth: bool = False, table_baseline: bool = False):
    """Class decorator: register an Embedder subclass under `name`; the class builds itself with
    `cls.create(argument, seed)`."""

    def decorate(cls):
        if name in _REGISTRY:
            raise ValueError(f"embedder {name!r} registered twice")
        _REGISTRY[name] = EmbedderInfo(name=name, label=label, summary=summary,
                                       create=cls.create, argument=argument,
                                       ground_truth=ground_truth, table_baseline=table_baseline)
        return cls

    return decorate


def unregister_embedder(name: str) -> None:
    """Remove `name` from the registry (a plugin's or a test's embedder); KeyError if absent."""
    del _REGISTRY[name]


def list_embedders() -> tuple[str, ...]:
    """Registered embedder names, in registration order."""
    return tuple(_REGISTRY)


def registered_embedders() -> tuple[EmbedderInfo, ...]:
    """Every registry entry, in registration order."""
    return tuple(_REGISTRY.values())


def _entry_points() -> dict:
    """The simgen.embedders entry points whose names the registry does not hold."""
    return {name: entry for name, entry in plugins.entry_point_embedders().items()
            if name not in _REGISTRY}


def embedder_specs() -> tuple[str, ...]:
    """How each embedder is written on the command line: oracle, ..., dator:CKPT, then the
    names of the installed simgen.embedders entry points."""
    return (*(info.spec for info in _REGISTRY.values()), *_entry_points())


def embedder_info(name: str) -> EmbedderInfo:
    """The registry entry of a name (without its :ARGUMENT); a miss lists the valid names."""
    if name not in _REGISTRY:
        raise UserError(f"unknown embedder {name!r} (known: {', '.join(embedder_specs())})")
    return _REGISTRY[name]


def embedder_help() -> str:
    """One line per embedder, for --help texts: the registered ones, the entry points, and the
    MODULE:FACTORY[:ARG] form."""
    lines = [f"{info.spec}: {info.summary}" for info in _REGISTRY.values()]
    lines += [f"{name}: entry point {entry.value}" for name, entry in _entry_points().items()]
    lines.append(f"{plugins.SPEC_FORM}: the embedder a class or function of an importable "
                 "module returns (docs/embedders.md)")
    return "; ".join(lines)


def _normalize(x: np.ndarray) -> np.ndarray:
    x = np.asarray(x, dtype=np.float32)
    return x / np.maximum(np.linalg.norm(x, axis=1, keepdims=True), 1e-12)


class Embedder:
    """Base class: `embed(objects) -> (N, E)` float32, unit rows."""

    name: str = "?"
    dim: int = 0

    @classmethod
    def create(cls, argument: str | None, seed: int) -> Embedder:
        """The embedder for a command-line spec's argument (NAME:ARGUMENT) and a seed: the
        argument, when given, as the first argument of the class; the seed as `seed=` where the
        class takes one."""
        return plugins.construct(cls, argument, seed)

    def embed(self, objects: list[ObjectObservation]) -> np.ndarray:
        raise NotImplementedError

    def _empty(self) -> np.ndarray:
        return np.zeros((0, self.dim), dtype=np.float32)


@register_embedder("oracle", label="oracle (ground-truth identity)",
                   summary="ground-truth identity, the upper bound", ground_truth=True)
@dataclass
class OracleEmbedder(Embedder):
    """A pseudo-random code per ground-truth id (seeded by (seed, id)): the same id always gives
    the same vector (distance 0), two ids give nearly orthogonal vectors (distance ~ sqrt 2,
    +- 0.05 at dim 1024)."""

    seed: int = SEED
    dim: int = 1024
    name: str = "oracle"

    def embed(self, objects):
        if not objects:
            return self._empty()
        codes = [np.random.default_rng([self.seed, 0x0AC1E, int(o.instance_id)])
                 .standard_normal(self.dim) for o in objects]
        return _normalize(np.stack(codes))


@register_embedder("random", label="random vectors", summary="a random vector per view, "
                   "the lower bound")
@dataclass
class RandomEmbedder(Embedder):
    """A random unit vector per observation, keyed by (seed, sequence, frame, id) so the result
    does not depend on call order."""

    seed: int = SEED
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


@register_embedder("colorhist", label="colour histogram (HSV)",
                   summary="smoothed HSV histogram of the masked colour pixels",
                   table_baseline=True)
@dataclass
class ColorHistEmbedder(Embedder):
    """Joint HSV histogram (h_bins x s_bins x v_bins) of the masked colour pixels, smoothed
    across bins by a Gaussian of `smooth` bins (circular in hue), square-rooted and
    L2-normalised.

    The cosine distance of two such rows is 1 - BC, BC the Bhattacharyya coefficient of the two
    smoothed histograms (and their L2 distance the Hellinger distance, times sqrt 2). Smoothing
    makes it continuous: colours in neighbouring bins count as similar, and with smooth >= 1 the
    kernel (radius 4 sigma) spreads every bin over at least 4 bins each way, so two non-empty
    histograms always overlap (BC > 0: distances below 1) and distances rarely tie. smooth = 0
    is the hard histogram, where any two crops without a shared bin are at distance exactly 1."""

    h_bins: int = 12
    s_bins: int = 4
    v_bins: int = 4
    smooth: float = 1.0
    name: str = "colorhist"

    def __post_init__(self) -> None:
        for key in ("h_bins", "s_bins", "v_bins"):
            if not 1 <= getattr(self, key) <= 64:
                raise UserError(f"colorhist {key}: {getattr(self, key)} must be in 1..64")
        if not (np.isfinite(self.smooth) and 0.0 <= self.smooth <= 8.0):
            raise UserError(f"colorhist smooth: {self.smooth} must be in [0, 8] bins")

    @classmethod
    def create(cls, argument, seed):
        return cls()

    @property
    def dim(self) -> int:  # type: ignore[override]
        return self.h_bins * self.s_bins * self.v_bins

    def histogram(self, obs: ObjectObservation) -> np.ndarray:
        """The (smoothed) histogram of one observation, summing to 1 (0 for an empty mask)."""
        import cv2

        hsv = cv2.cvtColor(np.ascontiguousarray(obs.rgb), cv2.COLOR_RGB2HSV)
        hist = cv2.calcHist([hsv], [0, 1, 2], obs.mask.astype(np.uint8),
                            [self.h_bins, self.s_bins, self.v_bins], [0, 180, 0, 256, 0, 256])
        hist = hist.astype(np.float64)
        if self.smooth > 0:
            from scipy.ndimage import gaussian_filter

            hist = gaussian_filter(hist, self.smooth, mode=("wrap", "reflect", "reflect"),
                                   truncate=4.0)
        return hist.ravel() / max(float(hist.sum()), 1e-12)

    def embed(self, objects):
        if not objects:
            return self._empty()
        return _normalize(np.stack([np.sqrt(self.histogram(o)) for o in objects]))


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
        from simgen_dator.vit import VisionTransformer
    except ImportError as exc:
        raise UserError(f"embedder random-vit needs dator/vit.py ({exc})") from None
    with torch.random.fork_rng(devices=[]):  # leaves the caller's global torch RNG untouched
        torch.manual_seed(seed)
        model = VisionTransformer(img_size=img_size, patch_size=16, in_chans=3, embed_dim=384,
                                  depth=12, num_heads=6)
    return model.eval()


@register_embedder("random-vit", label="random ViT-S/16 (colour)",
                   summary="CLS token of a randomly initialised ViT-S/16", table_baseline=True)
class RandomViTEmbedder(Embedder):
    """CLS token of a randomly initialised ViT-S/16 (simgen_dator.vit.VisionTransformer) on the colour
    crop resized to img_size, ImageNet-normalised. Weights come from torch.manual_seed(seed)
    inside torch.random.fork_rng(), so the global torch RNG is left untouched."""

    name = "random-vit"

    def __init__(self, seed: int = SEED, img_size: tuple[int, int] = (256, 128), batch: int = 32):
        self.model = _random_vit(seed, tuple(img_size))
        self.img_size = img_size
        self.batch = batch
        self.dim = 384
        self.device = "cpu"

    def to_device(self, device: str) -> None:
        """Run the ViT on a torch device (cpu, cuda, cuda:N)."""
        self.model = self.model.to(device)
        self.device = device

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
                batch = x[i:i + self.batch].to(self.device)
                out.append(self.model.forward_features(batch)[:, 0].float().cpu().numpy())
        return _normalize(np.concatenate(out))


@register_embedder("dator", label="DATOR", summary="a trained DATOR checkpoint",
                   argument="CKPT")
class DatorEmbedder(Embedder):
    """A trained DATOR checkpoint: simgen_dator.load(ckpt).embed(rgb_crops, depth_crops).

    rgb_crops: list of (h, w, 3) uint8; depth_crops: list of (h, w) float32 metres (the model
    resizes and normalises them itself)."""

    def __init__(self, checkpoint: str):
        from pathlib import Path

        if not Path(checkpoint).is_file():
            raise UserError(f"DATOR checkpoint not found: {checkpoint}")
        try:
            import simgen_dator

            load = getattr(simgen_dator, "load", None)
            if load is None:
                # An editable install made before dator/__init__.py existed maps `dator` as a
                # namespace package (no `load`); its submodule still has the API.
                from simgen_dator.embed import load
        except ImportError as exc:
            raise UserError(f"embedder dator:CKPT needs the dator package ({exc})") from None
        self.model = load(checkpoint)
        self.checkpoint = checkpoint
        self.name = f"dator:{checkpoint}"
        self.dim = 0

    def to_device(self, device: str) -> None:
        """Embed on a torch device (cpu, cuda, cuda:N): the checkpoint loaded onto it."""
        from simgen_dator.embed import load

        self.model = load(self.checkpoint, device=device)

    @classmethod
    def create(cls, argument, seed):
        return cls(argument)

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


def embedder_name(embedder) -> str:
    """How messages name an embedder: its `name` (dator:CKPT names the checkpoint), else its
    class (a plugin's embedder need not have a name)."""
    return str(getattr(embedder, "name", "") or type(embedder).__name__)


def check_finite_embeddings(rows, objects: list[ObjectObservation], name: str) -> np.ndarray:
    """`rows` (an embedder's output for `objects`) as an array, or a one-line UserError naming
    the embedder when any value is NaN or infinite: a NaN distance has no place in the map's
    clustering nor in the matching (a checkpoint with NaN weights gives such rows)."""
    rows = np.asarray(rows)
    if rows.dtype.kind in "fc" and not np.isfinite(rows).all():
        bad = [o for o, row in zip(objects, rows, strict=False) if not np.isfinite(row).all()]
        where = f" (first: frame {bad[0].frame} of {bad[0].sequence})" if bad else ""
        raise UserError(f"embedder {name} gave embeddings that are not finite (NaN or infinity) "
                        f"for {len(bad)} of {len(objects)} objects{where}: its weights or "
                        "inputs are broken")
    return rows


def split_spec(spec: str) -> tuple[str, str | None]:
    """'dator:CKPT' -> ('dator', 'CKPT'); 'oracle' -> ('oracle', None)."""
    name, sep, argument = spec.partition(":")
    return name, (argument if sep else None)


def _plugin(spec: str) -> plugins.PluginSpec:
    """The plugin a spec outside the registry names; an unknown plain name lists the known."""
    plugin = plugins.parse_plugin_spec(spec, _entry_points())
    if plugin is None:
        raise UserError(f"unknown embedder {spec!r} (known: {', '.join(embedder_specs())})")
    return plugin


def check_embedder(spec: str) -> None:
    """A spec's name is registered, or its plugin's factory can be imported (nothing built)."""
    name, _ = split_spec(spec)
    if name in _REGISTRY:
        embedder_info(name)
    else:
        plugins.load_factory(_plugin(spec))


def _construct_plugin(factory, argument: str | None, seed: int, device: str | None = None):
    if isinstance(factory, type) and issubclass(factory, Embedder):
        embedder = factory.create(argument, seed)
        if device is not None and hasattr(embedder, "to_device"):
            embedder.to_device(device)
        return embedder
    return plugins.construct(factory, argument, seed, device)


def embedder_code_identity(spec: str) -> dict | None:
    """What a cached result of a plugin embedder depends on besides simgen's code (its spec and
    its version or source digest, simgen_eval.embedder_plugins.code_identity); None for a registered
    embedder, whose code is simgen's."""
    if split_spec(spec)[0] in _REGISTRY:
        return None
    plugin = _plugin(spec)
    return plugins.code_identity(plugin, plugins.load_factory(plugin))


def make_embedder(spec: str, seed: int = SEED, device: str | None = None) -> Embedder:
    """Embedder from its command-line spec: a registered one, else a plugin
    (simgen_eval.embedder_plugins); a miss is a UserError listing the known ones. `device` (a torch
    device, checked by the caller): where the torch embedders (random-vit, dator:CKPT) run, and
    passed as `device=` to a plugin factory that takes it; the others run on the CPU anyway."""
    name, argument = split_spec(spec)
    if name not in _REGISTRY:
        plugin = _plugin(spec)
        factory = plugins.load_factory(plugin)
        return plugins.build_plugin(
            plugin, lambda: _construct_plugin(factory, plugin.argument, seed, device))
    info = embedder_info(name)
    if info.argument is not None and not argument:
        raise UserError(f"embedder {name!r} is written {info.spec}")
    if info.argument is None and argument is not None:
        raise UserError(f"unknown embedder {spec!r} (known: {', '.join(embedder_specs())})")
    embedder = info.create(argument, seed)
    if device is not None and hasattr(embedder, "to_device"):
        embedder.to_device(device)
    return embedder


def _register_oracles() -> None:
    """Register the ReID ceilings of simgen_eval.oracles as ground truth, after the built-in
    embedders (simgen_eval.oracles imports nothing of this module, so either may be imported first)."""
    from simgen_eval.oracles import ORACLES

    for name, (cls, label, summary) in ORACLES.items():
        register_embedder(name, label=label, summary=summary, ground_truth=True)(cls)


_register_oracles()

KNOWN = tuple(info.spec for info in _REGISTRY.values())  # the built-in spec forms
