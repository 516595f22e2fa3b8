"""What the ViT backbones start from: random initialisation, or a local weights file of a known
family, with the input normalisation that family was trained with.

    describe_backbone(None, None, data)             -> random, the config's own mean / std
    describe_backbone(path, "google-vit", data)     -> the file's name, SHA-256, family, mean / std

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
