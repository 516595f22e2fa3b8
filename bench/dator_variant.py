"""DATOR full / colour-only / depth-only mAP of one variant of a config, for ablations on a
validation set (bench.reid_val_split) rather than on the test split.

    python -m bench.dator_variant R_val --set data.depth_encoding=relative --set train.epochs=60 \
        [--config tiny] [--seed 0] [--out FILE]

Each --set SECTION.FIELD=VALUE changes one field of the config (VALUE is read as JSON, else as a
string). Trains on R_val/bounding_box_train with one torch thread and prints the table
(simgen_eval.reid_table); --out also writes it.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from bench import common
from simgen.errors import UserError

SECTIONS = ("model", "data", "train")


def parse_override(text: str) -> tuple[str, str, object]:
    """'data.depth_encoding=xyz' -> ('data', 'depth_encoding', 'xyz'); values are JSON if they
    parse as JSON ('60' -> 60, 'true' -> True), strings otherwise."""
    key, sep, raw = text.partition("=")
    section, dot, name = key.partition(".")
    if not sep or not dot or section not in SECTIONS or not name:
        raise UserError(f"--set {text!r}: expected SECTION.FIELD=VALUE with SECTION one of "
                        f"{', '.join(SECTIONS)}")
    try:
        value = json.loads(raw)
    except json.JSONDecodeError:
        value = raw
    return section, name, value


def check_type(text: str, current: object, value: object) -> None:
    """The new value must have the field's kind: bool, number, string or list."""
    if isinstance(current, bool):
        ok = isinstance(value, bool)
    elif isinstance(current, int | float):
        ok = isinstance(value, int | float) and not isinstance(value, bool)
        ok = ok and (isinstance(current, float) or float(value).is_integer())
    elif isinstance(current, tuple):
        ok = isinstance(value, list)
    else:
        ok = isinstance(value, type(current))
    if not ok:
        raise UserError(f"--set {text!r}: expected a value like {current!r}")


def variant_config(base: str, overrides: list[str]):
    import dataclasses

    from simgen_dator.config import get_config

    config = get_config(base)
    changes: dict[str, dict] = {}
    for text in overrides:
        section, name, value = parse_override(text)
        known = {f.name for f in dataclasses.fields(getattr(config, section))}
        if name not in known:
            raise UserError(f"--set {text!r}: {section} has no field {name!r}")
        check_type(text, getattr(getattr(config, section), name), value)
        changes.setdefault(section, {})[name] = tuple(value) if isinstance(value, list) else value
    label = ",".join(overrides) or "as is"
    return config.replace(name=f"{config.name}[{label}]", **changes) if changes else config


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("reid_root", type=Path, metavar="R")
    ap.add_argument("--config", default="tiny")
    ap.add_argument("--set", action="append", default=[], dest="overrides",
                    metavar="SECTION.FIELD=VALUE")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    import torch

    from simgen_eval.reid_table import make_table

    torch.set_num_threads(1)

    def run() -> int:
        config = variant_config(args.config, args.overrides)
        print(make_table(args.reid_root, config, args.out, baselines=[], seed=args.seed,
                         progress=False))
        return 0

    return common.run_main("bench/dator_variant.py", run)


if __name__ == "__main__":
    sys.exit(main())
