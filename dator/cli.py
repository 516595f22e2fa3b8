"""Command-line glue for `simgen train` and `simgen pretrain`, and `python -m simgen_dator.cli` /
`torchrun -m simgen_dator.cli` (train).

    simgen train R --config tiny --out CKPT_DIR [--epochs N] [--max-steps N] [--resume]
                   [--overwrite] [--seed S] [--backbone-weights PATH [--backbone-family F]]
                   [--random-backbone] [--eval-every N] [--device D] [--threads N]
                   [--path-threads 1|2] [--quiet]
    simgen pretrain R [R ...] --out backbones.pt [--config tiny] [--steps N] [--batch-size N]
                   [--mask-ratio F] [--lr F] [--weight-decay F] [--warmup-steps N] [--seed S]
                   [--threads N] [--overwrite] [--quiet]

Kept free of torch imports so that `simgen --help` stays instant. `COMMAND` and `PRETRAIN` are
what pyproject.toml registers as `simgen train` and `simgen pretrain` (entry-point group
simgen.commands, read by simgen.cli).
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import fields
from pathlib import Path

from simgen.cli.common import OneLineParser, integer, report_errors
from simgen.cli.registry import Command


def add_train_arguments(parser: argparse.ArgumentParser) -> None:
    from simgen_dator.backbone import DEFAULT_FAMILY, FAMILIES
    from simgen_dator.config import CONFIGS, DEFAULT_CONFIG, DEFAULT_EVAL_EVERY, DEFAULT_SEED
    from simgen_dator.config import option_range as bounds

    parser.add_argument("reid_root", type=Path, metavar="R", help="ReID set folder (simgen reid)")
    parser.add_argument(
        "--config", default=None,
        help=f"model / training preset: {', '.join(CONFIGS)} (default {DEFAULT_CONFIG}; on "
             "--resume the checkpoint's)",
    )
    parser.add_argument("--out", type=Path, required=True, metavar="CKPT_DIR",
                        help="output folder: last.pt, best.pt, log.jsonl (one run writes it at "
                             "a time: OUT/.lock holds its pid)")
    parser.add_argument("--epochs", type=integer, default=None,
                        help=f"override the config's epoch count, {bounds('epochs')} (the LR "
                             "schedule spans it)")
    parser.add_argument("--max-steps", type=integer, default=None,
                        help="stop once the run has taken this many optimiser steps in total, "
                             f"{bounds('max_steps')}, counted from its start (a --resume already "
                             "there trains nothing more; default: none, the end of the schedule)")
    parser.add_argument("--eval-every", type=integer, default=None, metavar="N",
                        help=f"evaluate query vs gallery every N epochs, {bounds('eval_every')} "
                             f"(0 = never; default {DEFAULT_EVAL_EVERY})")
    parser.add_argument("--resume", action="store_true",
                        help="continue from CKPT_DIR/last.pt with the options it was started "
                             "with (--max-steps, --device, --threads may change), to the end of "
                             "its schedule or --max-steps")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace existing checkpoints in CKPT_DIR (kept until the new run "
                             "has written its first one)")
    parser.add_argument("--seed", type=integer, default=None,
                        help=f"initialisation and data seed, {bounds('seed')} "
                             f"(default {DEFAULT_SEED})")
    parser.add_argument("--backbone-weights", type=Path, default=None, metavar="PATH",
                        help="local timm-style ViT state dict for both backbones")
    parser.add_argument("--backbone-family", choices=tuple(FAMILIES), default=None,
                        help="what the weights are, which sets the colour normalisation "
                             f"(default {DEFAULT_FAMILY}: mean = std = 0.5, TransReID's ViT-B/16)")
    parser.add_argument("--random-backbone", action="store_true",
                        help="let a config with frozen backbones (paper) train on random ViTs")
    parser.add_argument("--device", default=None, help="cpu, cuda, cuda:1 (default: cuda if any)")
    parser.add_argument("--threads", type=integer, default=None,
                        help=f"torch intra-op CPU threads, {bounds('threads')} (default: 1 with "
                             "--path-threads 2, else torch's)")
    parser.add_argument("--path-threads", type=integer, choices=(1, 2), default=None,
                        help="2: the RGB and depth encoders in two threads, the next batch built "
                             "meanwhile (default on a CPU with >= 2 cores); 1: one after the "
                             "other; same results either way")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")
    parser.add_argument("--no-progress", action="store_true", dest="quiet",
                        help=argparse.SUPPRESS)  # the old spelling of --quiet


def options_from_args(args: argparse.Namespace):
    """simgen_dator.config.TrainOptions from parsed flags; a bad value is one line naming its flag."""
    from dataclasses import fields

    from simgen.options import load_options
    from simgen_dator.config import TrainOptions

    values = {f.name: getattr(args, f.name, f.default) for f in fields(TrainOptions)}
    if values["backbone_weights"] is not None:
        values["backbone_weights"] = str(values["backbone_weights"])
    return load_options(TrainOptions, values, flags=True)


def run_train(args: argparse.Namespace) -> int:
    """Train; UserError propagates to the caller (the CLI prints it and exits 2)."""
    options = options_from_args(args)  # before any work (and before torch is imported)
    from simgen_dator.train import train

    result = train(
        args.reid_root,
        options.config,
        args.out,
        epochs=options.epochs,
        max_steps=options.max_steps,
        eval_every=options.eval_every,
        resume=options.resume,
        overwrite=options.overwrite,
        seed=options.seed,
        backbone_weights=None if options.backbone_weights is None else Path(
            options.backbone_weights),
        backbone_family=options.backbone_family,
        random_backbone=options.random_backbone,
        progress=not options.quiet,
        device=options.device,
        threads=options.threads,
        path_threads=options.path_threads,
    )
    if result.get("is_main", True):
        summary = {k: result[k] for k in ("out_dir", "config", "epochs_done", "global_step",
                                          "best_mAP", "best", "images_per_s")}
        print(json.dumps(summary), file=sys.stdout)
    return 0


def main(argv: list[str] | None = None) -> int:
    """`python -m simgen_dator.cli` / `torchrun -m simgen_dator.cli`: same flags as `simgen train`."""
    import torch.distributed as dist

    parser = OneLineParser(prog="python -m simgen_dator.cli", description="Train DATOR on a ReID set.")
    add_train_arguments(parser)
    args = parser.parse_args(argv)
    try:
        return report_errors(parser.prog, lambda: run_train(args))
    finally:
        if dist.is_initialized():
            dist.destroy_process_group()


COMMAND = Command(help="train DATOR on a ReID set", add_arguments=add_train_arguments,
                  run=run_train)


def add_pretrain_arguments(parser: argparse.ArgumentParser) -> None:
    from simgen.options import field_help
    from simgen_dator.config import PretrainOptions

    parser.add_argument("reid_roots", type=Path, nargs="+", metavar="R",
                        help="ReID set folders whose bounding_box_train/ crops are the corpus "
                             "(labels are not read)")
    parser.add_argument("--out", type=Path, required=True, metavar="FILE",
                        help="the weights file for simgen train --backbone-weights")
    helps = field_help(PretrainOptions)
    for f in fields(PretrainOptions):
        flag = f.metadata["flag"]
        if f.type == "bool":
            parser.add_argument(flag, action="store_true", help=helps.get(f.name))
            continue
        shown = "" if f.default is None else f" (default {f.default})"
        metavar = {"int | None": "N", "int": "N", "float": "F"}.get(str(f.type), "NAME")
        parser.add_argument(flag, default=None, metavar=metavar,
                            help=f"{helps.get(f.name, '')}{shown}".strip())


def run_pretrain(args: argparse.Namespace) -> int:
    from simgen.options import load_options
    from simgen_dator.config import PretrainOptions

    given = {f.name: getattr(args, f.name) for f in fields(PretrainOptions)
             if getattr(args, f.name) not in (None, False)}
    options = load_options(PretrainOptions, {k: _number(v) for k, v in given.items()},
                           flags=True)
    from simgen_dator.pretrain import pretrain

    summary = pretrain(args.reid_roots, args.out, options, progress=not options.quiet)
    last = summary["losses"][-1]
    print(json.dumps({"out": str(args.out), "config": summary["config"],
                      "crops": summary["crops"], "steps": options.steps,
                      "loss_rgb": round(last["rgb"], 4), "loss_depth": round(last["depth"], 4),
                      "seconds": summary["seconds"]}))
    return 0


def _number(value):
    """A flag's text as the options loader reads it: an int or float where it is one."""
    if not isinstance(value, str):
        return value
    for kind in (int, float):
        try:
            return kind(value)
        except ValueError:
            pass
    return value


PRETRAIN = Command(help="pretrain DATOR's backbones on ReID crops (masked image modelling)",
                   add_arguments=add_pretrain_arguments, run=run_pretrain)


if __name__ == "__main__":
    sys.exit(main())
