"""DATOR configurations: frozen dataclasses split by concern (model, data, training).

Two presets: `paper` (the paper's recipe, ViT-B/16 at 256x128) and `tiny` (trains on two CPU
cores in minutes). `get_config(name)` returns one; `config_from_dict` rebuilds a config stored
in a checkpoint. The sections are options dataclasses of simgen.options: each field's range or
choices next to it, rules across fields in `check()`; `get_config`, `DatorConfig.replace` and
`config_from_dict` validate through its loader, so a bad value is one line naming the field as
bench/dator_variant.py's `--set` spells it (`train.lr: nan is not a finite number`).

`TrainOptions` is what one `simgen train` run is asked to do besides its config (the flags, on
simgen.options' loader: every number bounded, a bad one is one line naming its flag).
"""

from __future__ import annotations

import dataclasses
from dataclasses import asdict, dataclass
from typing import Any

from simgen.errors import UserError
from simgen.options import OptionError, check_options, load_options, option, options_to_dict

RGB_NORMS = ("imagenet", "exposure", "grey_world")
DEPTH_ENCODINGS = ("relative", "xyz")
RETRIEVAL_FEATURES = ("bn", "pre_bn")
OPTIMIZERS = ("sgd", "adamw")
LORA_TARGETS = ("qkv", "proj")
# ImageNet colour statistics: the normalisation of a backbone trained from scratch here, and of
# every checkpoint made before the normalisation was recorded (see simgen_dator.backbone).
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
MAX_EPOCHS = 100_000
PROBABILITY = (0.0, 1.0)


def _below_one(config: Any, *names: str) -> None:
    """Fields whose range is [0, 1) (the loader's ranges are inclusive)."""
    for name in names:
        value = getattr(config, name)
        if value >= 1.0:
            raise OptionError(name, f"{value!r} must be below 1")


@dataclass(frozen=True)
class ModelConfig:
    """Two ViT backbones (RGB, depth), LoRA on the last blocks, deformable fusion, weighing net."""

    patch_size: int = option(16, range=(1, 256))
    embed_dim: int = option(128, range=(1, 8192))
    depth: int = option(4, range=(1, 128), help="encoder blocks per backbone")
    num_heads: int = option(4, range=(1, 256))
    mlp_ratio: float = option(4.0, range=(0.25, 16.0))
    train_backbone: bool = option(True, help="false: only LoRA (and the layers after the ViTs) "
                                             "train")
    lora_blocks: int = option(2, range=(0, 128), help="LoRA on the last this-many encoder blocks "
                                                      "(at most depth)")
    lora_rank: int = option(4, range=(1, 4096))
    lora_alpha: float = option(8.0, range=(0.0, 100_000.0), help="LoRA output scale = alpha / "
                                                                  "rank")
    lora_targets: tuple[str, ...] = option(LORA_TARGETS, choices=LORA_TARGETS, kind="LoRA target",
                                           length=(1, 2))
    deform_points: int = option(4, range=(1, 256), help="K sampled positions per query and head")
    deform_heads: int = option(4, range=(1, 256))
    weighing_hidden: int = option(64, range=(1, 8192), help="channels of the weighing CNN")
    # The retrieval embedding: "bn" the BNNeck output (what the classifier sees), "pre_bn" the
    # pooled fused feature itself (the paper's GAP embedding, the one the triplet loss shapes).
    retrieval_feature: str = option("bn", choices=RETRIEVAL_FEATURES, kind="retrieval feature")

    def check(self) -> None:
        for heads in ("num_heads", "deform_heads"):
            if self.embed_dim % getattr(self, heads):
                raise OptionError("embed_dim", f"{self.embed_dim} must be a multiple of "
                                               f"{heads} = {getattr(self, heads)}")
        if self.lora_blocks > self.depth:
            raise OptionError("lora_blocks", f"{self.lora_blocks} is more than depth = "
                                             f"{self.depth}")


@dataclass(frozen=True)
class DataConfig:
    """Input size, depth normalisation and training augmentations."""

    height: int = option(128, range=(8, 4096))
    width: int = option(64, range=(8, 4096))
    # Depth is normalised per crop: (metres - median of valid pixels) / depth_scale_m, clipped to
    # +-depth_clip, and pixels without a reading are 0. Subtracting the median removes the
    # object's distance from the camera (an identity-irrelevant nuisance) and keeps its shape.
    depth_scale_m: float = option(0.5, range=(1e-6, 1000.0))
    depth_clip: float = option(4.0, range=(1e-6, 1000.0))
    # "relative": one channel, the normalised depth above. "xyz": three channels, each pixel's
    # back-projected point relative to the crop's centre ray and median depth, (X, Y, Z - median)
    # / depth_scale_m: metric size and shape, which resizing the crop to height x width otherwise
    # throws away (a near object and a far one fill the same input). Needs the camera's focal
    # lengths (meta.json of the ReID set; `focal_px` of the embedding API).
    depth_encoding: str = option("relative", choices=DEPTH_ENCODINGS, kind="depth encoding")
    flip_p: float = option(0.5, range=PROBABILITY, help="horizontal flip, both modalities")
    pad: int = option(8, range=(0, 1024), help="pad-crop: pad by this many pixels, then crop back "
                                               "at a random offset")
    erase_p: float = option(0.5, range=PROBABILITY, help="random erasing, same rectangle in both "
                                                         "modalities (an occluder)")
    erase_area: tuple[float, float] = option((0.02, 0.3), range=PROBABILITY,
                                             help="erased fraction of the crop: 0 < low <= high "
                                                  "< 1")
    # Colour jitter, colour only: factors in 1 +- value; each in [0, 1).
    brightness: float = option(0.3, range=PROBABILITY)
    contrast: float = option(0.3, range=PROBABILITY)
    saturation: float = option(0.3, range=PROBABILITY)
    # Lighting augmentation, colour only (0 = off): a per-channel gain in 1 +- channel_gain (a
    # colour cast: warm / cool light) and a gamma exp(U(-gamma, gamma)) (a different exposure
    # curve), on top of the jitter above.
    channel_gain: float = option(0.0, range=PROBABILITY)
    gamma: float = option(0.0, range=PROBABILITY)
    # Scale, both modalities (0 / 1 = off): a zoom by exp(U(-scale, scale)) about the crop's
    # centre (the detector's box drawn tighter or looser) and, with probability 0.5, the crop
    # shrunk by a factor in [1, resolution] and enlarged back (a far object: fewer pixels).
    # "xyz" depth keeps its metres: the zoom divides the crop's ray step.
    scale: float = option(0.0, range=PROBABILITY)
    resolution: float = option(1.0, range=(1.0, 16.0))
    # Colour normalisation before the backbone's mean / std: "imagenet" (none), "exposure" (scale
    # each crop so its mean grey level is 0.45: a brighter or dimmer light cancels) or
    # "grey_world" (scale each channel so its crop mean is 0.45: a colour cast cancels too).
    rgb_norm: str = option("imagenet", choices=RGB_NORMS, kind="colour normalisation")
    # The backbone's input statistics, (rgb - mean) / std per channel: set by training from the
    # backbone weights' family (simgen_dator.backbone), so a checkpoint carries them to inference.
    rgb_mean: tuple[float, float, float] = option(IMAGENET_MEAN, range=PROBABILITY)
    rgb_std: tuple[float, float, float] = option(IMAGENET_STD, range=(1e-6, 1000.0))
    depth_noise_m: float = option(0.01, range=(0.0, 100.0), help="Gaussian noise on valid depth, "
                                                                 "std in metres")
    depth_holes_p: float = option(0.5, range=PROBABILITY, help="probability of punching random "
                                                               "holes (no reading) in depth")
    depth_holes_max: int = option(4, range=(0, 1000), help="at most this many rectangular holes "
                                                           "per crop")

    def check(self) -> None:
        low, high = self.erase_area
        if not 0 < low <= high < 1:
            raise OptionError("erase_area", f"{list(self.erase_area)} needs 0 < low <= high < 1")
        _below_one(self, "brightness", "contrast", "saturation", "channel_gain")

    @property
    def depth_channels(self) -> int:
        return 3 if self.depth_encoding == "xyz" else 1


@dataclass(frozen=True)
class TrainConfig:
    """Optimiser, schedule, PK sampling, losses and modality dropout."""

    optimizer: str = option("sgd", choices=OPTIMIZERS, kind="optimizer")
    lr: float = option(0.008, range=(1e-12, 100.0))
    momentum: float = option(0.9, range=PROBABILITY, help="SGD only")
    weight_decay: float = option(1e-4, range=(0.0, 100.0))
    epochs: int = option(240, range=(1, MAX_EPOCHS))
    warmup_epochs: float = option(5.0, range=(0.0, float(MAX_EPOCHS)),
                                  help="linear warm-up from lr * warmup_factor, then cosine to 0")
    warmup_factor: float = option(0.01, range=PROBABILITY)
    ids_per_batch: int = option(16, range=(2, 65_536), help="P")
    views_per_id: int = option(4, range=(2, 65_536), help="K")
    label_smoothing: float = option(0.1, range=PROBABILITY, help="in [0, 1)")
    triplet_margin: float = option(0.3, range=(0.0, 1000.0))
    # Modality dropout, named as in the paper's equation: per sample, keep only the colour
    # features, (f_RGB^enc, 0), with p_rgb; keep only the depth features, (0, f_depth^enc), with
    # p_depth; both with 1 - p_rgb - p_depth. (Checkpoints made before these names stored
    # p_rgb_drop = "colour zeroed" = p_depth and p_depth_drop = p_rgb; they still load.)
    p_rgb: float = option(0.15, range=PROBABILITY)
    p_depth: float = option(0.15, range=PROBABILITY)
    # Auxiliary per-path ID losses (not in the paper; 0 = off): CE + triplet on the pooled f_R and
    # f_D, each through its own BNNeck classifier, added with this weight (a common ReID trick
    # that keeps both paths discriminative on their own). The aux heads are not used at inference.
    path_loss_weight: float = option(0.0, range=(0.0, 1000.0))
    # Supervision only a generator has (0 = off; both need the ReID set's meta.json pids table).
    # twin_groups: this fraction of each batch's P identities is drawn as groups of twins (same
    # class, model and material), so batch-hard mining meets twins as negatives
    # (simgen_dator.data.pk_epoch_batches). label_loss_weight: CE of three heads on the pooled
    # fused feature, for the crop's class, model and model + material, added with this weight;
    # like the path heads they are not used at inference.
    twin_groups: float = option(0.0, range=PROBABILITY, help="fraction of P drawn as twins")
    label_loss_weight: float = option(0.0, range=(0.0, 1000.0))
    # class_margin (0 = off): a second triplet term on the fused feature, each crop's farthest
    # crop of its own identity against its nearest crop of another class, hinged at this margin
    # (simgen_dator.losses.class_margin_loss): other classes ranked behind the crop's own
    # instance, without pulling twins together.
    class_margin: float = option(0.0, range=(0.0, 1000.0))
    bf16: bool = option(False, help="bf16 autocast for the forward pass")
    channels_last: bool = option(False, help="channels-last memory format for the "
                                 "convolutions and their inputs")

    @property
    def batch_size(self) -> int:
        return self.ids_per_batch * self.views_per_id

    def check(self) -> None:
        _below_one(self, "label_smoothing")
        if self.p_rgb + self.p_depth > 1:
            raise OptionError("p_rgb", f"p_rgb + p_depth = {self.p_rgb + self.p_depth} must be "
                                       "<= 1")


@dataclass(frozen=True)
class DatorConfig:
    """A whole configuration. Build or change one with get_config / replace / config_from_dict,
    which validate it (a DatorConfig(...) built by hand is checked when get_config meets it)."""

    name: str
    model: ModelConfig = option(ModelConfig())
    data: DataConfig = option(DataConfig())
    train: TrainConfig = option(TrainConfig())

    def check(self) -> None:
        for side, size in (("height", self.data.height), ("width", self.data.width)):
            if size % self.model.patch_size:
                raise OptionError(f"data.{side}", f"{size} must be a multiple of "
                                                  f"model.patch_size = {self.model.patch_size}")

    @property
    def grid(self) -> tuple[int, int]:
        return self.data.height // self.model.patch_size, self.data.width // self.model.patch_size

    def replace(self, **sections) -> DatorConfig:
        """A validated copy with some fields changed: replace(name=..., train={"epochs": 3}).
        A section given as a dict changes those fields (old names read as the new ones); one
        given as a section dataclass replaces it."""
        data = options_to_dict(self)
        for key, value in sections.items():
            if isinstance(value, dict) and isinstance(data.get(key), dict):
                data[key] = {**data[key], **options_to_dict(upgrade_section(key, value))}
            else:
                data[key] = options_to_dict(value)
        return load_options(DatorConfig, data)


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
        # Label smoothing stays at the default 0.1: on the validation split (60 epochs, seeds
        # 0 and 1) RGB-D / colour-only / depth-only mAP were 63.0 / 50.4 / 47.1 and 61.9 / 52.9 /
        # 49.1 with it, 61.5 / 51.9 / 46.3 and 62.8 / 53.0 / 47.3 without: within seed noise.
        path_loss_weight=0.5,  # auxiliary per-path ID losses (not in the paper's recipe)
    ),
)

CONFIGS: dict[str, DatorConfig] = {c.name: c for c in (PAPER, TINY)}
DEFAULT_CONFIG = "tiny"
DEFAULT_SEED = 0
DEFAULT_EVAL_EVERY = 1
SEED_RANGE = (0, 2**32 - 1)
MAX_STEPS = 100_000_000
MAX_THREADS = 256  # torch.set_num_threads(100000) crashes the process (SIGSEGV)


def config_names() -> tuple[str, ...]:
    return tuple(CONFIGS)


@dataclass(frozen=True)
class TrainOptions:
    """The options of one training run besides the data (`simgen train`'s flags, named below;
    simgen_dator.train.train's keywords). None means: the config's or the default, and on --resume the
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
                                         help="simgen_dator.backbone.FAMILIES")
    random_backbone: bool = option(False, flag="--random-backbone")
    resume: bool = option(False, flag="--resume")
    overwrite: bool = option(False, flag="--overwrite")
    quiet: bool = option(False, flag="--quiet")


@dataclass(frozen=True)
class PretrainOptions:
    """One `simgen pretrain` run (simgen_dator.pretrain): masked image modelling of both paths'
    backbones on a corpus's crops, validated like TrainOptions before any work."""

    config: str | None = option(None, choices=config_names, kind="DATOR config", flag="--config",
                                help=f"whose backbones and inputs (None: {DEFAULT_CONFIG})")
    steps: int = option(1500, range=(1, MAX_STEPS), flag="--steps", help="optimiser steps")
    batch_size: int = option(64, range=(1, 4096), flag="--batch-size", help="crops per step")
    mask_ratio: float = option(0.5, range=(0.05, 0.95), flag="--mask-ratio",
                               help="share of each crop's patches masked")
    lr: float = option(1e-3, range=(1e-6, 1.0), flag="--lr", help="AdamW peak learning rate")
    weight_decay: float = option(0.05, range=(0.0, 1.0), flag="--weight-decay",
                                 help="AdamW weight decay")
    warmup_steps: int | None = option(None, range=(0, MAX_STEPS), flag="--warmup-steps",
                                      help="linear warm-up steps (None: a twentieth of --steps)")
    seed: int = option(DEFAULT_SEED, range=SEED_RANGE, flag="--seed",
                       help="initialisation, crop choice, augmentation and masks")
    threads: int | None = option(None, range=(1, MAX_THREADS), flag="--threads",
                                 help="torch intra-op CPU threads")
    overwrite: bool = option(False, flag="--overwrite",
                             help="replace FILE (kept until the new one is written)")
    quiet: bool = option(False, flag="--quiet", help="no progress bar")


def train_option(name: str, default: Any = dataclasses.MISSING) -> Any:
    """TrainOptions' field `name` (its range, choices and help) for an options dataclass that
    takes some of them, as the bench suites' [dator] section does; optionally another default."""
    f = {f.name: f for f in dataclasses.fields(TrainOptions)}[name]
    meta = f.metadata
    return option(f.default if default is dataclasses.MISSING else default,
                  **{k: meta[k] for k in ("range", "choices", "kind", "help") if k in meta})


def option_range(name: str) -> str:
    """A TrainOptions field's range for --help and docs: '1 to 100000'."""
    lo, hi = {f.name: f.metadata for f in dataclasses.fields(TrainOptions)}[name]["range"]
    return f"{lo} to {hi}"


def get_config(config: str | DatorConfig) -> DatorConfig:
    """A preset by name, or a DatorConfig built in Python; validated either way."""
    if isinstance(config, DatorConfig):
        return check_options(config, where=f"DATOR config {config.name!r}")
    if config not in CONFIGS:
        raise UserError(f"unknown DATOR config {config!r} (known: {', '.join(CONFIGS)})")
    return check_options(CONFIGS[config], where=f"DATOR config {config!r}")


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
    """Inverse of config_to_dict, validated like any config (tuples may come back as lists).

    Old field names (RENAMED_FIELDS) are read under their new names; missing fields take their
    defaults, which are what checkpoints made before those fields existed did; stored fields this
    version does not know are ignored."""
    where = "malformed DATOR config in checkpoint"
    if not isinstance(data, dict) or not isinstance(data.get("name"), str):
        raise UserError(f"{where}: no config name")
    values: dict[str, Any] = {"name": data["name"]}
    for section in ("model", "data", "train"):
        stored = data.get(section, {})
        if not isinstance(stored, dict):
            raise UserError(f"{where}: {section}: expected a table, got {stored!r}")
        known = {f.name for f in dataclasses.fields(_SECTIONS[section])}
        values[section] = {k: v for k, v in upgrade_section(section, stored).items() if k in known}
    return load_options(DatorConfig, values, where=where)


_SECTIONS = {"model": ModelConfig, "data": DataConfig, "train": TrainConfig}
