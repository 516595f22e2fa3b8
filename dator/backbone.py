"""What the ViT backbones start from: random initialisation, or a local weights file of a known
family, with the input normalisation that family was trained with.

    describe_backbone(None, None, data)             -> random, the config's own mean / std
    describe_backbone(path, "google-vit", data)     -> the file's name, SHA-256, family, mean / std
    describe_backbone(pretrained, None, data)       -> `simgen pretrain`'s file: the mean / std
                                                       it recorded (family "simgen-pretrain")

Pretrained ViTs expect the colour statistics they were trained on: Google's ViT weights (timm's
`vit_*_patch16_224`, AugReg, and `jx_vit_base_p16_224`, the ViT-B/16 TransReID and the paper's
reference configuration start from) map [0, 1] to [-1, 1] with mean = std = 0.5; DeiT and other
ImageNet-normalised weights use ImageNet's mean / std; OpenAI's CLIP its own. Training records
the description in the checkpoint ("backbone") and writes its mean / std into the config's
data.rgb_mean / rgb_std, so inference normalises as training did. A checkpoint without the
record had a random backbone with ImageNet's statistics, the config's defaults.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

from simgen.errors import UserError
from simgen.io.dataset_paths import file_sha256
from simgen_dator.config import IMAGENET_MEAN, IMAGENET_STD, DataConfig


@dataclass(frozen=True)
class BackboneFamily:
    mean: tuple[float, float, float]
    std: tuple[float, float, float]
    about: str


FAMILIES: dict[str, BackboneFamily] = {
    "google-vit": BackboneFamily(
        (0.5, 0.5, 0.5), (0.5, 0.5, 0.5),
        "Google's ViT weights (timm vit_*_patch16_224 / AugReg, TransReID's jx_vit_base_p16_224)",
    ),
    "imagenet": BackboneFamily(
        IMAGENET_MEAN, IMAGENET_STD, "ImageNet-normalised weights (DeiT, timm deit_*)"
    ),
    "clip": BackboneFamily(
        (0.48145466, 0.4578275, 0.40821073), (0.26862954, 0.26130258, 0.27577711),
        "OpenAI CLIP ViT weights in timm layout (timm vit_*_clip_*)",
    ),
}
RANDOM = "random"
# `simgen pretrain` (simgen_dator.pretrain) writes one state dict per path and the colour
# statistics it normalised with: {"format": PRETRAINED_FORMAT, "rgb": ..., "depth": ..., "mean",
# "std", "pretrain": what made it}.
PRETRAINED = "simgen-pretrain"
PRETRAINED_FORMAT = "simgen-dator-backbones/1"
PATHS = ("rgb", "depth")
# The family of a weights file given without --backbone-family: the paper's reference
# configuration (TransReID) starts from Google's ViT-B/16.
DEFAULT_FAMILY = "google-vit"


@dataclass(frozen=True)
class BackboneWeights:
    family: str  # RANDOM or a FAMILIES key
    mean: tuple[float, float, float]
    std: tuple[float, float, float]
    file: str | None = None  # the weights file's name (not its folder: checkpoints move)
    sha256: str | None = None

    @property
    def is_random(self) -> bool:
        return self.family == RANDOM

    def to_dict(self) -> dict:
        return asdict(self)

    def data_changes(self) -> dict:
        """The data-config fields that make inputs match this backbone."""
        return {"rgb_mean": tuple(self.mean), "rgb_std": tuple(self.std)}


def describe_backbone(weights: Path | None, family: str | None, data: DataConfig
                      ) -> BackboneWeights:
    """The description of a run's backbone start (UserError for an unknown family or file)."""
    if family is not None and family not in FAMILIES:
        raise UserError(f"--backbone-family {family!r} is not one of ({', '.join(FAMILIES)})")
    if weights is None:
        if family is not None:
            raise UserError("--backbone-family needs --backbone-weights (a random backbone has "
                            "no family)")
        return BackboneWeights(RANDOM, tuple(data.rgb_mean), tuple(data.rgb_std))
    path = Path(weights)
    if not path.is_file():
        raise UserError(f"backbone weights file not found: {path}")
    pretrained = read_pretrained(path)
    if pretrained is not None:
        if family is not None:
            raise UserError(f"--backbone-family does not apply to {path.name}: a `simgen "
                            "pretrain` file records the normalisation it was trained with")
        return BackboneWeights(PRETRAINED, _rgb_stat(pretrained, "mean", path),
                               _rgb_stat(pretrained, "std", path), path.name, file_sha256(path))
    name = family or DEFAULT_FAMILY
    known = FAMILIES[name]
    return BackboneWeights(name, known.mean, known.std, path.name, file_sha256(path))


def backbone_from_state(state: dict, data: DataConfig) -> BackboneWeights:
    """The description stored in a checkpoint; a checkpoint without one had a random backbone
    with its config's statistics."""
    stored = state.get("backbone")
    if stored is None:
        return BackboneWeights(RANDOM, tuple(data.rgb_mean), tuple(data.rgb_std))
    try:
        return BackboneWeights(str(stored["family"]), tuple(stored["mean"]),
                               tuple(stored["std"]), stored.get("file"), stored.get("sha256"))
    except (KeyError, TypeError) as exc:
        raise UserError(f"malformed backbone description in checkpoint: {exc}") from None


def _load(path: Path) -> object:
    import torch

    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # any unreadable file is the user's input error
        raise UserError(f"cannot read backbone weights {path}: {type(exc).__name__}") from None


def read_pretrained(path: Path) -> dict | None:
    """The contents of a `simgen pretrain` file, None for any other weights file."""
    return _as_pretrained(_load(path), path)


def _as_pretrained(obj: object, path: Path) -> dict | None:
    if not (isinstance(obj, dict) and obj.get("format") == PRETRAINED_FORMAT):
        return None
    for name in PATHS:
        if not isinstance(obj.get(name), dict):
            raise UserError(f"malformed backbone weights {path}: no {name!r} state dict")
    return obj


def _rgb_stat(obj: dict, key: str, path: Path) -> tuple[float, float, float]:
    import math

    value = obj.get(key)
    try:
        stat = tuple(float(v) for v in value)  # type: ignore[union-attr]
    except (TypeError, ValueError):
        stat = ()
    if len(stat) != 3 or not all(math.isfinite(v) for v in stat) or (key == "std" and min(stat) <= 0):
        raise UserError(f"malformed backbone weights {path}: {key!r} is not three finite "
                        "numbers" + (" above 0" if key == "std" else ""))
    return stat  # type: ignore[return-value]


def backbone_states(path: Path) -> dict[str, object]:
    """Per path ("rgb", "depth"), what its backbone loads: a `simgen pretrain` file's own state
    dict, or the one state dict of a timm-style file for both."""
    state = _load(path)  # read once: a timm file is the one state dict itself
    pretrained = _as_pretrained(state, path)
    if pretrained is not None:
        return {name: pretrained[name] for name in PATHS}
    return dict.fromkeys(PATHS, state)


def load_backbone_weights(model, path: Path) -> list[list[str]]:
    """Load `path` (backbone_states) into a Dator's two backbones in place; per path, the ViT
    keys the weights lacked."""
    from simgen_dator.vit import load_timm_weights

    states = backbone_states(path)
    return [load_timm_weights(getattr(model, f"{name}_backbone"), states[name]) for name in PATHS]
