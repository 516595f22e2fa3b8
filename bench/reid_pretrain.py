"""What self-supervised pretraining of both backbones (`simgen pretrain`, masked image modelling)
buys DATOR tiny on a validation split and on held-out scenes, against random initialisation.

    python -m bench.reid_pretrain R_val H --corpus NAME=R [NAME=R ...] [--pretrain-steps 1500]
                                  [--steps 400] [--seeds 0 1 2] [--work out/reid_pretrain]
                                  [--out bench/results] [--name reid_pretrain]

R_val: the validation split DATOR is fine-tuned and measured on (bench.reid_val_split); H: a
ReID set of scenes no run saw. Each corpus R (ReID sets joined by commas) is pretrained on once,
`simgen pretrain R --steps P --seed 0 --threads 1` (its bounding_box_train crops, no labels), into
WORK/NAME.pt. Every row then fine-tunes --steps steps per seed (bench.reid_twins train, variant
baseline, two at a time): `random` from the usual initialisation, `mim NAME` from WORK/NAME.pt.
A pretraining, run or evaluation already in WORK is kept, so a stopped study resumes.
Writes OUT/NAME.md and OUT/NAME.json.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch

from bench import common
from bench.reid_randomise import ceilings, heldout_metrics, set_counts, span_line, summary, train
from simgen.errors import UserError

TITLE = "Self-supervised pretraining (simgen pretrain): DATOR tiny on a validation split and held-out scenes"
PRETRAIN_SEED = 0


def parse_corpus(text: str) -> tuple[str, list[Path]]:
    name, sep, roots = text.partition("=")
    if not sep or not name or not roots:
        raise UserError(f"--corpus {text!r}: expected NAME=R[,R...]")
    return name, [Path(r) for r in roots.split(",")]


def pretrain_weights(work: Path, name: str, roots: list[Path], steps: int) -> Path:
    out = work / f"{name}.pt"
    if not out.is_file():
        common.run_timed([sys.executable, "-m", "simgen.cli", "pretrain", *map(str, roots),
                          "--out", str(out), "--steps", str(steps), "--seed",
                          str(PRETRAIN_SEED), "--threads", "1", "--quiet"],
                         f"simgen pretrain {name}", env=common.module_env())
    return out


def pretrain_record(weights: Path) -> dict:
    state = torch.load(weights, map_location="cpu", weights_only=True)
    record = state["pretrain"]
    return {"crops": record["crops"], "sets": record["sets"], "seconds": record["seconds"],
            "first_loss": record["losses"][0], "last_loss": record["losses"][-1]}


def report_lines(rows: dict, args: argparse.Namespace, held_ceilings: dict, counts: dict
                 ) -> list[str]:
    lines = [f"# {TITLE}", "",
             span_line("Fine-tunings", rows, "reid_pretrain", args.argv), "",
             f"Fine-tuned on `{args.val}` ({counts['val']['bounding_box_train']} training crops; "
             f"{counts['val']['query']} queries, {counts['val']['bounding_box_test']} gallery), "
             f"DATOR tiny, {args.steps} steps, seeds {', '.join(map(str, args.seeds))}. Held out: "
             f"`{args.heldout}`, {counts['held']['query']} queries against "
             f"{counts['held']['bounding_box_test']} gallery crops. Pretraining: `simgen pretrain` "
             f"{args.pretrain_steps} steps, seed {PRETRAIN_SEED}, one thread.", "",
             "| start | pretraining crops | pretrain min | MIM loss RGB / depth, first -> last "
             "| validation RGB-D mAP | held-out RGB-D mAP (seeds' range) | held-out colour-only "
             "| held-out depth-only | fine-tune min |",
             "| --- | ---: | ---: | --- | ---: | ---: | ---: | ---: | ---: |"]
    for name, r in rows.items():
        s, p = r["summary"], r.get("pretrain")
        lo, hi = s["heldout_spread"]
        loss = "" if p is None else (
            f"{p['first_loss']['rgb']:.3f} / {p['first_loss']['depth']:.3f} -> "
            f"{p['last_loss']['rgb']:.3f} / {p['last_loss']['depth']:.3f}")
        crops, minutes = ("", "") if p is None else (p["crops"], f"{p['seconds'] / 60:.1f}")
        lines.append(f"| {name} | {crops} | {minutes} | {loss} | "
                     f"{s['validation']['full']:.1f} | {s['heldout']['full']:.1f} "
                     f"({lo:.1f}-{hi:.1f}) | {s['heldout']['rgb']:.1f} | "
                     f"{s['heldout']['depth']:.1f} | {s['train_minutes']:.1f} |")
    lines += ["", "Ceilings on the held-out set (ground truth, no pixels): " + ", ".join(
        f"{name} {value:.1f}" for name, value in held_ceilings.items()) + "."]
    return lines


def measure(args: argparse.Namespace) -> int:
    corpora = dict(parse_corpus(c) for c in args.corpus)
    args.work.mkdir(parents=True, exist_ok=True)
    starts = {"random": None, **{f"mim {name}": pretrain_weights(args.work, name, roots,
                                                                  args.pretrain_steps)
                                 for name, roots in corpora.items()}}
    rows = {}
    for name, weights in starts.items():
        runs = args.work / f"runs_{name.replace(' ', '_')}_{args.steps}steps"
        extra = () if weights is None else ("--backbone-weights", str(weights))
        train(args.val, runs, args.seeds, args.steps, extra)
        heldout_metrics(args.heldout, runs)
        docs = [json.loads((runs / f"baseline_s{s}.json").read_text()) for s in args.seeds]
        rows[name] = {"weights": None if weights is None else str(weights),
                      "pretrain": None if weights is None else pretrain_record(weights),
                      "summary": summary(docs, args.heldout.name), "runs": docs}
        print(f"[reid_pretrain] {name}: held-out RGB-D mAP "
              f"{rows[name]['summary']['heldout']['full']:.1f}", flush=True)
    held_ceilings = ceilings(args.heldout)
    counts = {"val": set_counts(args.val), "held": set_counts(args.heldout)}
    doc = {"rows": rows, "heldout_ceilings": held_ceilings, "counts": counts,
           "steps": args.steps, "pretrain_steps": args.pretrain_steps, "seeds": args.seeds,
           "machine": common.machine(), "commit": common.commit()}
    common.write_report(args.out, args.name, doc, report_lines(rows, args, held_ceilings, counts))
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bench/reid_pretrain.py",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("val", type=Path, metavar="R_val")
    ap.add_argument("heldout", type=Path, metavar="H")
    ap.add_argument("--corpus", nargs="+", required=True, metavar="NAME=R[,R...]")
    ap.add_argument("--pretrain-steps", type=int, default=1500)
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--work", type=Path, default=Path("out/reid_pretrain"))
    ap.add_argument("--name", default="reid_pretrain")
    common.results_flag(ap)
    args = ap.parse_args(argv)
    args.argv = argv
    if args.steps < 1 or args.pretrain_steps < 1:
        ap.error("--steps and --pretrain-steps must be at least 1")
    return common.run_main("bench/reid_pretrain.py", lambda: measure(args))


if __name__ == "__main__":
    sys.exit(main())
