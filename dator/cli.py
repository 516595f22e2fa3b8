"""Command-line glue for `simgen train`, and `python -m dator.cli` / `torchrun -m dator.cli`.

    simgen train R --config tiny --out CKPT_DIR [--epochs N] [--max-steps N] [--resume]
                   [--overwrite] [--seed S] [--backbone-weights PATH [--backbone-family F]]
                   [--random-backbone] [--eval-every N] [--device D] [--threads N]
                   [--path-threads 1|2] [--quiet]

Kept free of torch imports so that `simgen --help` stays instant.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def _int(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"invalid integer {text!r}") from None


def add_train_arguments(parser: argparse.ArgumentParser) -> None:
    from dator.backbone import DEFAULT_FAMILY, FAMILIES
    from dator.config import CONFIGS, DEFAULT_CONFIG

    parser.add_argument("reid_root", type=Path, metavar="R", help="ReID set folder (simgen reid)")
    parser.add_argument(
        "--config", default=None,
        help=f"model / training preset: {', '.join(CONFIGS)} (default {DEFAULT_CONFIG}; on "
             "--resume the checkpoint's)",
    )
    parser.add_argument("--out", type=Path, required=True, metavar="CKPT_DIR",
                        help="output folder: last.pt, best.pt, log.jsonl")
    parser.add_argument("--epochs", type=_int, default=None,
                        help="override the config's epoch count (the LR schedule spans it)")
    parser.add_argument("--max-steps", type=_int, default=None,
                        help="stop after this many optimiser steps in total")
    parser.add_argument("--eval-every", type=_int, default=None, metavar="N",
                        help="evaluate query vs gallery every N epochs (0 = never; default 1)")
    parser.add_argument("--resume", action="store_true",
                        help="continue from CKPT_DIR/last.pt with the options it was started with")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace existing checkpoints in CKPT_DIR (kept until the new run "
                             "has written its first one)")
    parser.add_argument("--seed", type=_int, default=None,
                        help="initialisation and data seed (default 0)")
    parser.add_argument("--backbone-weights", type=Path, default=None, metavar="PATH",
                        help="local timm-style ViT state dict for both backbones")
    parser.add_argument("--backbone-family", choices=tuple(FAMILIES), default=None,
                        help="what the weights are, which sets the colour normalisation "
                             f"(default {DEFAULT_FAMILY}: mean = std = 0.5, TransReID's ViT-B/16)")
    parser.add_argument("--random-backbone", action="store_true",
                        help="let a config with frozen backbones (paper) train on random ViTs")
    parser.add_argument("--device", default=None, help="cpu, cuda, cuda:1 (default: cuda if any)")
    parser.add_argument("--threads", type=_int, default=None,
                        help="torch intra-op CPU threads (default: 1 with --path-threads 2, "
                             "else torch's)")
    parser.add_argument("--path-threads", type=_int, choices=(1, 2), default=None,
                        help="2: the RGB and depth encoders in two threads, the next batch built "
                             "meanwhile (default on a CPU with >= 2 cores); 1: one after the "
                             "other; same results either way")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")
    parser.add_argument("--no-progress", action="store_true", dest="quiet",
                        help=argparse.SUPPRESS)  # the old spelling of --quiet


def run_train(args: argparse.Namespace) -> int:
    """Train; UserError propagates to the caller (the CLI prints it and exits 2)."""
    from dator.train import train

    result = train(
        args.reid_root,
        args.config,
        args.out,
        epochs=args.epochs,
        max_steps=args.max_steps,
        eval_every=args.eval_every,
        resume=args.resume,
        overwrite=args.overwrite,
        seed=args.seed,
        backbone_weights=args.backbone_weights,
        backbone_family=args.backbone_family,
        random_backbone=args.random_backbone,
        progress=not args.quiet,
        device=getattr(args, "device", None),
        threads=getattr(args, "threads", None),
        path_threads=getattr(args, "path_threads", None),
    )
    if result.get("is_main", True):
        summary = {k: result[k] for k in ("out_dir", "config", "epochs_done", "global_step",
                                          "best_mAP", "images_per_s")}
        print(json.dumps(summary), file=sys.stdout)
    return 0


def main(argv: list[str] | None = None) -> int:
    """`python -m dator.cli` / `torchrun -m dator.cli`: same flags as `simgen train`."""
    import torch.distributed as dist

    from simgen.errors import UserError

    parser = argparse.ArgumentParser(
        prog="python -m dator.cli", description="Train DATOR on a ReID set."
    )
    add_train_arguments(parser)
    args = parser.parse_args(argv)
    try:
        return run_train(args)
    except UserError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    finally:
        if dist.is_initialized():
            dist.destroy_process_group()


if __name__ == "__main__":
    sys.exit(main())
