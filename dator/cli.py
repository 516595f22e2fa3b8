"""Command-line glue for `simgen train`, and `python -m dator.cli` / `torchrun -m dator.cli`.

    simgen train R --config tiny --out CKPT_DIR [--epochs N] [--max-steps N] [--resume]
                   [--overwrite] [--seed S] [--backbone-weights PATH] [--eval-every N]

Kept free of torch imports so that `simgen --help` stays instant.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

DEFAULT_CONFIG = "tiny"


def add_train_arguments(parser: argparse.ArgumentParser) -> None:
    from dator.config import CONFIGS

    parser.add_argument("reid_root", type=Path, metavar="R", help="ReID set folder (simgen reid)")
    parser.add_argument(
        "--config", default=DEFAULT_CONFIG,
        help=f"model / training preset: {', '.join(CONFIGS)} (default {DEFAULT_CONFIG})",
    )
    parser.add_argument("--out", type=Path, required=True, metavar="CKPT_DIR",
                        help="output folder: last.pt, best.pt, log.jsonl")
    parser.add_argument("--epochs", type=int, default=None,
                        help="override the config's epoch count (the LR schedule spans it)")
    parser.add_argument("--max-steps", type=int, default=None,
                        help="stop after this many optimiser steps in total")
    parser.add_argument("--eval-every", type=int, default=1, metavar="N",
                        help="evaluate query vs gallery every N epochs (0 = never; default 1)")
    parser.add_argument("--resume", action="store_true", help="continue from CKPT_DIR/last.pt")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace existing checkpoints in CKPT_DIR")
    parser.add_argument("--seed", type=int, default=0, help="initialisation and data seed")
    parser.add_argument("--backbone-weights", type=Path, default=None, metavar="PATH",
                        help="local timm-style ViT state dict for both backbones")
    parser.add_argument("--device", default=None, help="cpu, cuda, cuda:1 (default: cuda if any)")
    parser.add_argument("--threads", type=int, default=None,
                        help="torch CPU threads (default torch's; 1 is fastest on a busy machine)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")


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
        progress=not getattr(args, "no_progress", False),
        device=getattr(args, "device", None),
        threads=getattr(args, "threads", None),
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
    finally:
        if dist.is_initialized():
            dist.destroy_process_group()


if __name__ == "__main__":
    sys.exit(main())
