"""DATOR configurations: frozen dataclasses split by concern (model, data, training).

Two presets: `paper` (the paper's recipe, ViT-B/16 at 256x128) and `tiny` (trains on two CPU
cores in minutes). `get_config(name)` returns one; `config_from_dict` rebuilds a config stored
in a checkpoint. Every field is validated on construction with a one-line UserError.

`TrainOptions` is what one `simgen train` run is asked to do besides its config (the flags, on
simgen.options' loader: every number bounded, a bad one is one line naming its flag).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import asdict, dataclass, field

from simgen.errors import UserError
from simgen.options import option


def _check(ok: bool, message: str) -> None:
    if not ok:
        raise UserError(message)


def _check_finite(section: str, config) -> None:
    """Every float (and float in a tuple) of a config section is finite."""
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        values = value if isinstance(value, tuple) else (value,)
        for v in values:
            if isinstance(v, float) and not math.isfinite(v):
                raise UserError(f"{section}.{f.name} = {value} is not a finite number")


def _check_probability(name: str, value: float) -> None:
    _check(0.0 <= value <= 1.0, f"{name} = {value} is out of range (0 <= {name} <= 1)")


RGB_NORMS = ("imagenet", "exposure", "grey_world")
DEPTH_ENCODINGS = ("relative", "xyz")
RETRIEVAL_FEATURES = ("bn", "pre_bn")
# ImageNet colour statistics: the normalisation of a backbone trained from scratch here, and of
# every checkpoint made before the normalisation was recorded (see dator.backbone).
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


@dataclass(frozen=True)
class ModelConfig:
    """Two ViT backbones (RGB, depth), LoRA on the last blocks, deformable fusion, weighing net."""

    patch_size: int = 16
    embed_dim: int = 128
    depth: int = 4  # encoder blocks per backbone
    num_heads: int = 4
    mlp_ratio: float = 4.0
    train_backbone: bool = True  # False: only LoRA (and the layers after the ViTs) train
    lora_blocks: int = 2  # LoRA on the last this-many encoder blocks
    lora_rank: int = 4
    lora_alpha: float = 8.0  # LoRA output scale = alpha / rank
    lora_targets: tuple[str, ...] = ("qkv", "proj")
    deform_points: int = 4  # K sampled positions per query and head
    deform_heads: int = 4
    weighing_hidden: int = 64  # channels of the weighing CNN
    # The retrieval embedding: "bn" the BNNeck output (what the classifier sees), "pre_bn" the
    # pooled fused feature itself (the paper's GAP embedding, the one the triplet loss shapes).
    retrieval_feature: str = "bn"

    def __post_init__(self) -> None:
        _check_finite("model", self)
        _check(self.retrieval_feature in RETRIEVAL_FEATURES,
               f"model.retrieval_feature = {self.retrieval_feature!r} is not one of "
               f"({', '.join(RETRIEVAL_FEATURES)})")
        _check(self.patch_size >= 1, f"model.patch_size = {self.patch_size} must be >= 1")
        _check(self.depth >= 1, f"model.depth = {self.depth} must be >= 1")
        _check(
            self.embed_dim % self.num_heads == 0,
            f"model.embed_dim = {self.embed_dim} must be a multiple of "
            f"num_heads = {self.num_heads}",
        )
        _check(
            self.embed_dim % self.deform_heads == 0,
            f"model.embed_dim = {self.embed_dim} must be a multiple of "
            f"deform_heads = {self.deform_heads}",
        )
        _check(
            0 <= self.lora_blocks <= self.depth,
            f"model.lora_blocks = {self.lora_blocks} is out of range (0..depth = {self.depth})",
        )
        _check(self.lora_rank >= 1, f"model.lora_rank = {self.lora_rank} must be >= 1")
        _check(
            set(self.lora_targets) <= {"qkv", "proj"} and len(self.lora_targets) > 0,
            f"model.lora_targets = {self.lora_targets} must be a non-empty subset of (qkv, proj)",
        )
        _check(self.deform_points >= 1, f"model.deform_points = {self.deform_points} must be >= 1")
        _check(self.weighing_hidden >= 1, "model.weighing_hidden must be >= 1")


@dataclass(frozen=True)
class DataConfig:
    """Input size, depth normalisation and training augmentations."""

    height: int = 128
    width: int = 64
    # Depth is normalised per crop: (metres - median of valid pixels) / depth_scale_m, clipped to
    # +-depth_clip, and pixels without a reading are 0. Subtracting the median removes the
    # object's distance from the camera (an identity-irrelevant nuisance) and keeps its shape.
    depth_scale_m: float = 0.5
    depth_clip: float = 4.0
    # "relative": one channel, the normalised depth above. "xyz": three channels, each pixel's
    # back-projected point relative to the crop's centre ray and median depth, (X, Y, Z - median)
    # / depth_scale_m: metric size and shape, which resizing the crop to height x width otherwise
    # throws away (a near object and a far one fill the same input). Needs the camera's focal
    # lengths (meta.json of the ReID set; `focal_px` of the embedding API).
    depth_encoding: str = "relative"
    flip_p: float = 0.5  # horizontal flip, same for both modalities
    pad: int = 8  # pad-crop: pad by this many pixels, then crop back at a random offset
    erase_p: float = 0.5  # random erasing, same rectangle in both modalities (an occluder)
    erase_area: tuple[float, float] = (0.02, 0.3)
    brightness: float = 0.3  # colour jitter, colour only: factors in 1 +- value
    contrast: float = 0.3
    saturation: float = 0.3
    # Lighting augmentation, colour only (0 = off): a per-channel gain in 1 +- channel_gain (a
    # colour cast: warm / cool light) and a gamma exp(U(-gamma, gamma)) (a different exposure
    # curve), on top of the jitter above.
    channel_gain: float = 0.0
    gamma: float = 0.0
    # Colour normalisation before the backbone's mean / std: "imagenet" (none), "exposure" (scale
    # each crop so its mean grey level is 0.45: a brighter or dimmer light cancels) or
    # "grey_world" (scale each channel so its crop mean is 0.45: a colour cast cancels too).
    rgb_norm: str = "imagenet"
    # The backbone's input statistics, (rgb - mean) / std per channel: set by training from the
    # backbone weights' family (dator.backbone), so a checkpoint carries them to inference.
    rgb_mean: tuple[float, float, float] = IMAGENET_MEAN
    rgb_std: tuple[float, float, float] = IMAGENET_STD
    depth_noise_m: float = 0.01  # Gaussian noise on valid depth, std in metres
    depth_holes_p: float = 0.5  # probability of punching random holes (no reading) in depth
    depth_holes_max: int = 4  # at most this many rectangular holes per crop

    def __post_init__(self) -> None:
        _check_finite("data", self)
        for name in ("rgb_mean", "rgb_std"):
            value = getattr(self, name)
            _check(len(value) == 3 and all(isinstance(v, int | float) for v in value),
                   f"data.{name} = {value} must be three numbers (R, G, B)")
        _check(all(0 <= v <= 1 for v in self.rgb_mean),
               f"data.rgb_mean = {self.rgb_mean} is out of range (0 <= mean <= 1)")
        _check(all(v > 0 for v in self.rgb_std), f"data.rgb_std = {self.rgb_std} must be > 0")
        _check(self.height >= 8, f"data.height = {self.height} must be >= 8")
        _check(self.width >= 8, f"data.width = {self.width} must be >= 8")
        _check(self.depth_scale_m > 0, f"data.depth_scale_m = {self.depth_scale_m} must be > 0")
        _check(self.depth_clip > 0, f"data.depth_clip = {self.depth_clip} must be > 0")
        _check(self.depth_encoding in DEPTH_ENCODINGS,
               f"data.depth_encoding = {self.depth_encoding!r} is not one of "
               f"({', '.join(DEPTH_ENCODINGS)})")
        for name in ("flip_p", "erase_p", "depth_holes_p"):
            _check_probability(f"data.{name}", getattr(self, name))
        _check(self.pad >= 0, f"data.pad = {self.pad} must be >= 0")
        low, high = self.erase_area
        _check(
            0 < low <= high < 1, f"data.erase_area = {self.erase_area} needs 0 < low <= high < 1"
        )
        for name in ("brightness", "contrast", "saturation", "channel_gain"):
            value = getattr(self, name)
            _check(0 <= value < 1, f"data.{name} = {value} is out of range (0 <= {name} < 1)")
        _check(self.rgb_norm in RGB_NORMS, f"data.rgb_norm = {self.rgb_norm!r} is not one of "
               f"({', '.join(RGB_NORMS)})")
        _check(0 <= self.gamma <= 1, f"data.gamma = {self.gamma} is out of range (0 <= gamma <= 1)")
        _check(self.depth_noise_m >= 0, "data.depth_noise_m must be >= 0")
        _check(self.depth_holes_max >= 0, "data.depth_holes_max must be >= 0")

    @property
    def depth_channels(self) -> int:
        return 3 if self.depth_encoding == "xyz" else 1


@dataclass(frozen=True)
class TrainConfig:
    """Optimiser, schedule, PK sampling, losses and modality dropout."""

    optimizer: str = "sgd"  # sgd | adamw
    lr: float = 0.008
    momentum: float = 0.9
    weight_decay: float = 1e-4
    epochs: int = 240
    warmup_epochs: float = 5.0  # linear warm-up from lr * warmup_factor, then cosine to 0
    warmup_factor: float = 0.01
    ids_per_batch: int = 16  # P
    views_per_id: int = 4  # K
    label_smoothing: float = 0.1
    triplet_margin: float = 0.3
    # Modality dropout, named as in the paper's equation: per sample, keep only the colour
    # features, (f_RGB^enc, 0), with p_rgb; keep only the depth features, (0, f_depth^enc), with
    # p_depth; both with 1 - p_rgb - p_depth. (Checkpoints made before these names stored
    # p_rgb_drop = "colour zeroed" = p_depth and p_depth_drop = p_rgb; they still load.)
    p_rgb: float = 0.15
    p_depth: float = 0.15
    # Auxiliary per-path ID losses (not in the paper; 0 = off): CE + triplet on the pooled f_R and
    # f_D, each through its own BNNeck classifier, added with this weight (a common ReID trick
    # that keeps both paths discriminative on their own). The aux heads are not used at inference.
    path_loss_weight: float = 0.0
    bf16: bool = False  # bf16 autocast for the forward pass

    @property
    def batch_size(self) -> int:
        return self.ids_per_batch * self.views_per_id

    def __post_init__(self) -> None:
        _check_finite("train", self)
        _check(self.optimizer in ("sgd", "adamw"), f"train.optimizer = {self.optimizer!r} "
               "is not one of (sgd, adamw)")
        _check(self.lr > 0, f"train.lr = {self.lr} must be > 0")
        _check(self.epochs >= 1, f"train.epochs = {self.epochs} must be >= 1")
        _check(self.warmup_epochs >= 0, "train.warmup_epochs must be >= 0")
        _check(self.ids_per_batch >= 2, f"train.ids_per_batch = {self.ids_per_batch} must be >= 2")
        _check(self.views_per_id >= 2, f"train.views_per_id = {self.views_per_id} must be >= 2")
        _check(self.path_loss_weight >= 0, "train.path_loss_weight must be >= 0")
        _check(0 <= self.label_smoothing < 1, "train.label_smoothing must be in [0, 1)")
        _check(self.triplet_margin >= 0, "train.triplet_margin must be >= 0")
        _check_probability("train.p_rgb", self.p_rgb)
        _check_probability("train.p_depth", self.p_depth)
        _check(
            self.p_rgb + self.p_depth <= 1,
            f"train.p_rgb + train.p_depth = {self.p_rgb + self.p_depth} must be <= 1",
        )


@dataclass(frozen=True)
class DatorConfig:
    name: str
    model: ModelConfig = field(default_factory=ModelConfig)
    data: DataConfig = field(default_factory=DataConfig)
    train: TrainConfig = field(default_factory=TrainConfig)

    def __post_init__(self) -> None:
        for side, size in (("height", self.data.height), ("width", self.data.width)):
            _check(
                size % self.model.patch_size == 0,
                f"data.{side} = {size} must be a multiple of model.patch_size = "
                f"{self.model.patch_size}",
            )

    @property
    def grid(self) -> tuple[int, int]:
        return self.data.height // self.model.patch_size, self.data.width // self.model.patch_size

    def replace(self, **sections) -> DatorConfig:
        """A copy with some fields changed: replace(name=..., train={"epochs": 3}, ...)."""
        changes = {}
        for key, value in sections.items():
            if isinstance(value, dict):
                changes[key] = dataclasses.replace(getattr(self, key),
                                                   **upgrade_section(key, value))
            else:
                changes[key] = value
        return dataclasses.replace(self, **changes)


PAPER = DatorConfig(
    name="paper",
    model=ModelConfig(
        patch_size=16,
        embed_dim=768,
        depth=12,
        num_heads=12,
        train_backbone=False,  # the paper adapts pretrained ViTs with LoRA; pass --backbone-weights
        lora_rank=8,
        lora_alpha=16.0,
        deform_points=4,
        deform_heads=8,
        weighing_hidden=256,
        retrieval_feature="pre_bn",  # the paper's embedding is the GAP feature
    ),
    data=DataConfig(height=256, width=128, pad=10),
    train=TrainConfig(
        optimizer="sgd",
        lr=0.008,
        momentum=0.9,
        weight_decay=1e-4,
        epochs=240,
        warmup_epochs=5.0,
        ids_per_batch=16,
        views_per_id=4,
        label_smoothing=0.0,  # the paper's loss is plain cross-entropy + triplet
    ),
)

TINY = DatorConfig(
    name="tiny",
    model=ModelConfig(
        patch_size=16,
        embed_dim=128,
        depth=4,
        num_heads=4,
        train_backbone=True,  # trained from scratch: no pretrained weights on our machines
        lora_rank=4,
        lora_alpha=8.0,
        deform_points=4,
        deform_heads=4,
        weighing_hidden=64,
    ),
    # Query and gallery come from sequences under other lights (dim / warm / cool / flicker /
    # a room switched off): grey-world colour normalisation cancels a light's brightness and
    # colour cast per crop, and the lighting augmentation covers what it leaves (clipped
    # highlights, another exposure curve). Without it the colour path learnt nothing that
    # transferred (colour-only mAP 7 on bench/reid_set.py's set, 33 with it at 12 epochs).
    data=DataConfig(
        height=128, width=64, pad=8,
        brightness=0.4, channel_gain=0.15, gamma=0.3, rgb_norm="grey_world",
        depth_scale_m=1.0,  # +-4 m around the median after clipping: more of the room behind
        # Metric X, Y, Z - median instead of relative depth alone. On a validation split held
        # out of the benchmark set's training identities (bench/reid_val_split.py, 36 epochs,
        # seeds 0 and 1) depth-only mAP went from 39.7 / 39.6 to 48.0 / 43.9 and RGB-D from
        # 53.2 / 53.3 to 56.3 / 54.9.
        depth_encoding="xyz",
    ),
    train=TrainConfig(
        optimizer="adamw",
        lr=1e-3,
        weight_decay=0.05,
        # 36 -> 60 epochs raised validation RGB-D mAP from 56.3 / 54.9 to 61.8 / 60.3 (90: 63.0);
        # about 6 minutes on one CPU core for the benchmark set.
        epochs=60,
        warmup_epochs=1.0,
        ids_per_batch=8,
        views_per_id=4,
        # Colour is the stronger modality here once normalised; keeping only depth more often
        # keeps the depth path learning (the collapse modality dropout is there to prevent).
        p_rgb=0.15,
        p_depth=0.3,
        path_loss_weight=0.5,  # auxiliary per-path ID losses (not in the paper's recipe)
    ),
)

CONFIGS: dict[str, DatorConfig] = {c.name: c for c in (PAPER, TINY)}
DEFAULT_CONFIG = "tiny"
DEFAULT_SEED = 0
DEFAULT_EVAL_EVERY = 1
SEED_RANGE = (0, 2**32 - 1)
MAX_EPOCHS = 100_000
MAX_STEPS = 100_000_000
MAX_THREADS = 256  # torch.set_num_threads(100000) crashes the process (SIGSEGV)


def config_names() -> tuple[str, ...]:
    return tuple(CONFIGS)


@dataclass(frozen=True)
class TrainOptions:
    """The options of one training run besides the data (`simgen train`'s flags, named below;
    dator.train.train's keywords). None means: the config's or the default, and on --resume the
    checkpoint's. Validated by simgen.options (`load_options(..., flags=True)`) before any work."""

    config: str | None = option(None, choices=config_names, kind="DATOR config", flag="--config",
                                help=f"model / training preset (None: {DEFAULT_CONFIG})")
    epochs: int | None = option(None, range=(1, MAX_EPOCHS), flag="--epochs",
                                help="None: the config's (the LR schedule spans it)")
    max_steps: int | None = option(None, range=(1, MAX_STEPS), flag="--max-steps",
                                   help="stop after this many optimiser steps in total")
    eval_every: int | None = option(None, range=(0, MAX_EPOCHS), flag="--eval-every",
                                    help=f"evaluate every N epochs (0 = never; None: "
                                         f"{DEFAULT_EVAL_EVERY})")
    seed: int | None = option(None, range=SEED_RANGE, flag="--seed",
                              help=f"initialisation and data seed (None: {DEFAULT_SEED})")
    threads: int | None = option(None, range=(1, MAX_THREADS), flag="--threads",
                                 help="torch intra-op CPU threads; results are bit-reproducible "
                                      "per thread count")
    path_threads: int | None = option(None, range=(1, 2), flag="--path-threads",
                                      help="2: the RGB and depth encoders in two threads")
    device: str | None = option(None, flag="--device", help="cpu, cuda, cuda:N")
    backbone_weights: str | None = option(None, flag="--backbone-weights",
                                          help="local timm-style ViT state dict")
    backbone_family: str | None = option(None, flag="--backbone-family",
                                         help="dator.backbone.FAMILIES")
    random_backbone: bool = option(False, flag="--random-backbone")
    resume: bool = option(False, flag="--resume")
    overwrite: bool = option(False, flag="--overwrite")
    quiet: bool = option(False, flag="--quiet")


def option_range(name: str) -> str:
    """A TrainOptions field's range for --help and docs: '1 to 100000'."""
    lo, hi = {f.name: f.metadata for f in dataclasses.fields(TrainOptions)}[name]["range"]
    return f"{lo} to {hi}"


def get_config(config: str | DatorConfig) -> DatorConfig:
    if isinstance(config, DatorConfig):
        return config
    if config not in CONFIGS:
        raise UserError(f"unknown DATOR config {config!r} (known: {', '.join(CONFIGS)})")
    return CONFIGS[config]


def config_to_dict(config: DatorConfig) -> dict:
    return asdict(config)


# Fields renamed since checkpoints were first written: section -> {old name: new name}.
RENAMED_FIELDS = {"train": {"p_rgb_drop": "p_depth", "p_depth_drop": "p_rgb"}}


def upgrade_section(section: str, values: dict) -> dict:
    """A stored config section with its old field names replaced by the current ones."""
    renames = RENAMED_FIELDS.get(section, {})
    if not any(old in values for old in renames):
        return values
    out = {k: v for k, v in values.items() if k not in renames}
    for old, new in renames.items():
        if old in values and new not in values:
            out[new] = values[old]
    return out


def config_from_dict(data: dict) -> DatorConfig:
    """Inverse of config_to_dict; tuples come back as tuples (asdict keeps them, JSON may not).

    Old field names (RENAMED_FIELDS) are read under their new names; missing fields take their
    defaults, which are what checkpoints made before those fields existed did."""

    def build(cls, values: dict):
        kwargs = {}
        for f in dataclasses.fields(cls):
            if f.name in values:
                value = values[f.name]
                kwargs[f.name] = tuple(value) if isinstance(value, list) else value
        return cls(**kwargs)

    try:
        return DatorConfig(
            name=data["name"],
            model=build(ModelConfig, upgrade_section("model", data.get("model", {}))),
            data=build(DataConfig, upgrade_section("data", data.get("data", {}))),
            train=build(TrainConfig, upgrade_section("train", data.get("train", {}))),
        )
    except (KeyError, TypeError, AttributeError) as exc:
        raise UserError(f"malformed DATOR config in checkpoint: {exc}") from None
