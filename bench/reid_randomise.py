"""What the generator's domain randomisation ([randomise], simgen.pipeline.randomise) buys DATOR
on scenes it never saw.

    python -m bench.reid_randomise [--variants none palette shape lighting all] [--seeds 0 1]
                                   [--steps 400] [--scenes 2 6] [--work out/reid_randomise]
                                   [--out bench/results] [--name reid_randomise]

Per variant and number of scenes N (each of --scenes), the training scenes are the `reid`
preset with that variant's [randomise] (`none`: the preset as shipped), seeds 0 .. N - 1, 2
rooms, 2 sequences, 320x240; they are exported with `simgen reid` (queries seq_01, no test
split) and split by bench.reid_val_split (30% of the identities, seed 0) into the validation set
that row is trained and measured on. Every row then trains DATOR tiny for --steps steps per seed
(bench.reid_twins train, variant baseline, two at a time) and is evaluated on the held-out set:
`reid` scenes of seeds 100 and 101 as shipped, never randomised, queries seq_01 against seq_00.
A validation figure is each row's own (its scenes differ); the held-out figure is the one they
share. A variant's scenes are built once: N = 6 reuses the scenes of N = 2.

A scene, export or run already in WORK is kept, so a stopped study resumes.
Writes OUT/NAME.md and OUT/NAME.json.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from bench import common
from bench.reid_twins import MODES
from simgen.config import PRESET_DIR
from simgen.errors import UserError

VARIANTS = {
    "none": {},
    "palette": {"palette": 0.2},
    "shape": {"shape": 0.15},
    "lighting": {"lighting": 0.5},
    "all": {"palette": 0.2, "shape": 0.15, "lighting": 0.5},
}
HELDOUT_SEEDS = (100, 101)
BUILD_FLAGS = ("--rooms", "2", "--sequences", "2", "--size", "320x240")
EXPORT_FLAGS = ("--frame-step", "2", "--query-seq", "seq_01", "--seed", "0")
TITLE = "Domain randomisation in the generator: DATOR tiny on held-out reid scenes"


def preset_text(variant: str) -> str:
    """The reid preset with the variant's [randomise] table."""
    knobs = VARIANTS[variant]
    text = (PRESET_DIR / "reid.toml").read_text()
    if not knobs:
        return text
    return text + "\n[randomise]\n" + "".join(f"{k} = {v}\n" for k, v in knobs.items())


def simgen(*args: str) -> list[str]:
    return [sys.executable, "-m", "simgen.cli", *args]


def run(cmd: list[str], what: str) -> None:
    common.run_timed(cmd, what, env=common.module_env())


def build_scenes(folder: Path, preset: Path, seeds: list[int]) -> list[Path]:
    scenes = []
    for seed in seeds:
        out = folder / f"s{seed}"
        if not (out / "scene.json").is_file():
            run(common.build_command(out, "--preset", str(preset), "--seed", str(seed),
                                     *BUILD_FLAGS), f"build {out}")
        scenes.append(out)
    return scenes


def export(scenes: list[Path], out: Path, test_fraction: str) -> Path:
    if not (out / "meta.json").is_file():
        run(simgen("reid", *map(str, scenes), "--out", str(out), "--test-fraction",
                   test_fraction, *EXPORT_FLAGS, "--quiet"), f"simgen reid {out}")
    return out


def heldout_set(work: Path) -> Path:
    scenes = build_scenes(work / "heldout", PRESET_DIR / "reid.toml", list(HELDOUT_SEEDS))
    return export(scenes, work / "heldout" / "H", "1")


def validation_set(work: Path, variant: str, n_scenes: int) -> Path:
    folder = work / variant
    folder.mkdir(parents=True, exist_ok=True)
    preset = folder / f"reid_{variant}.toml"
    preset.write_text(preset_text(variant))
    full = export(build_scenes(folder, preset, list(range(n_scenes))),
                  folder / f"R_{n_scenes}scenes", "0")
    val = folder / f"R_{n_scenes}scenes_val"
    if not (val / "meta.json").is_file():
        run([sys.executable, "-m", "bench.reid_val_split", str(full), "--out", str(val)],
            f"validation split of {full}")
    return val


def train(val: Path, runs: Path, seeds: list[int], steps: int, extra: tuple[str, ...] = ()
          ) -> None:
    """bench.reid_twins train per seed not yet in RUNS, two processes at a time; extra: more
    flags of bench.reid_twins train."""
    todo = [s for s in seeds if not (runs / f"baseline_s{s}.json").is_file()]
    for k in range(0, len(todo), 2):
        procs = [subprocess.Popen([sys.executable, "-m", "bench.reid_twins", "train", str(val),
                                   "--variant", "baseline", "--seed", str(s), "--steps",
                                   str(steps), "--runs", str(runs), *extra],
                                  env=common.module_env(), stdout=subprocess.DEVNULL,
                                  stderr=subprocess.PIPE, text=True)
                 for s in todo[k:k + 2]]
        for proc in procs:
            _, err = proc.communicate()
            if proc.returncode != 0:
                raise UserError(f"training on {val} failed: {err.strip().splitlines()[-1]}")


def heldout_metrics(held: Path, runs: Path) -> None:
    docs = [json.loads(p.read_text()) for p in runs.glob("baseline_s*.json")]
    if all(held.name in d.get("heldout", {}) for d in docs):
        return
    run([sys.executable, "-m", "bench.reid_twins", "heldout", str(held), "--runs", str(runs)],
        f"held-out evaluation of {runs}")


def set_counts(root: Path) -> dict:
    """Crops per split (a validation split's own, where meta.json keeps its source's counts)."""
    meta = json.loads((root / "meta.json").read_text())
    if "validation" in meta:
        return dict(meta["validation"]["counts"])
    return {name: c["crops"] for name, c in meta["counts"]["splits"].items()}


def ceilings(root: Path) -> dict[str, float]:
    from simgen_eval.evaluate import evaluate_sets

    names = ["class-oracle", "model-oracle", "appearance-oracle"]
    results = evaluate_sets([root], names)["sets"][0]["results"]
    return {name: float(results[name]["overall"]["mAP"]) for name in names}


def summary(docs: list[dict], held: str) -> dict:
    def mean(pick) -> float:
        return float(np.mean([pick(d) for d in docs]))

    def spread(pick) -> list[float]:
        values = [pick(d) for d in docs]
        return [float(min(values)), float(max(values))]

    return {"seeds": sorted(d["seed"] for d in docs),
            "validation": {m: mean(lambda d, m=m: d["metrics"][m]["mAP"]) for m in MODES},
            "heldout": {m: mean(lambda d, m=m: d["heldout"][held][m]["mAP"]) for m in MODES},
            "heldout_spread": spread(lambda d: d["heldout"][held]["full"]["mAP"]),
            "heldout_other_class_first": mean(
                lambda d: 100 * d["heldout"][held]["full"]["confusions"]["other class"]
                / max(1, d["heldout"][held]["full"]["confusions"]["queries"])),
            "train_minutes": mean(lambda d: d["train_seconds"] / 60)}


def row_name(variant: str, n_scenes: int) -> str:
    return f"{variant}, {n_scenes} scenes"


def span_line(what: str, rows: dict, script: str, argv: list[str] | None) -> str:
    """When the rows' runs (kept ones maybe an earlier call's) ran, at what load, and how."""
    runs = [d for r in rows.values() for d in r["runs"]]
    first = min(runs, key=lambda d: d.get("started", d["date"]))
    last = max(runs, key=lambda d: d["date"])
    return (f"{what} from {first.get('started', first['date'])} to {last['date']} on "
            f"{os.cpu_count()} CPU cores, load average {first['load_start']} at the first one's "
            f"start and {last['load_end']} at the last one's end; "
            f"`{common.command_line(script, argv)}`.")


def report_lines(results: dict, args: argparse.Namespace, held_ceilings: dict,
                 held_counts: dict) -> list[str]:
    knobs = "; ".join(f"`{v}`: " + (", ".join(f"{k} = {x}" for k, x in VARIANTS[v].items())
                                    or "off") for v in args.variants)
    lines = [f"# {TITLE}", "",
             span_line("Trainings", results, "reid_randomise", args.argv), "",
             f"Training scenes: `reid` with each variant's `[randomise]` ({knobs}), seeds "
             f"0 .. N - 1 for N = {', '.join(map(str, args.scenes))}, {' '.join(BUILD_FLAGS)}; "
             f"DATOR tiny, {args.steps} steps, "
             f"seeds {', '.join(map(str, args.seeds))}, on the validation split of each "
             "row's own scenes. Held out: `reid` as shipped, seeds "
             f"{HELDOUT_SEEDS[0]} and {HELDOUT_SEEDS[1]}, {held_counts['query']} "
             f"queries against {held_counts['bounding_box_test']} gallery crops.", "",
             "| training scenes | validation split: training / query / gallery crops | validation "
             "RGB-D mAP | held-out RGB-D mAP (seeds' range) | held-out colour-only | "
             "held-out depth-only | held out: another class ranked first (%) | train min |",
             "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for name, r in results.items():
        s, c = r["summary"], r["train_counts"]
        lo, hi = s["heldout_spread"]
        lines.append(f"| {name} | {c['bounding_box_train']} / {c['query']} / "
                     f"{c['bounding_box_test']} | "
                     f"{s['validation']['full']:.1f} | {s['heldout']['full']:.1f} "
                     f"({lo:.1f}-{hi:.1f}) | {s['heldout']['rgb']:.1f} | "
                     f"{s['heldout']['depth']:.1f} | {s['heldout_other_class_first']:.1f} | "
                     f"{s['train_minutes']:.1f} |")
    lines += ["", "Ceilings on the held-out set (ground truth, no pixels): " + ", ".join(
        f"{name} {value:.1f}" for name, value in held_ceilings.items()) + ".", "",
        "A validation figure is measured on each row's own scenes, so only the held-out "
        "column compares the rows with each other."]
    return lines


def measure(args: argparse.Namespace) -> int:
    held = heldout_set(args.work)
    results = {}
    for n_scenes in args.scenes:
        for variant in args.variants:
            val = validation_set(args.work, variant, n_scenes)
            runs = args.work / variant / f"runs_{n_scenes}scenes_{args.steps}steps"
            train(val, runs, args.seeds, args.steps)
            heldout_metrics(held, runs)
            docs = [json.loads((runs / f"baseline_s{s}.json").read_text()) for s in args.seeds]
            name = row_name(variant, n_scenes)
            results[name] = {"variant": variant, "scenes": n_scenes,
                             "randomise": VARIANTS[variant], "train_counts": set_counts(val),
                             "summary": summary(docs, held.name), "runs": docs}
            print(f"[reid_randomise] {name}: held-out RGB-D mAP "
                  f"{results[name]['summary']['heldout']['full']:.1f}", flush=True)
    held_ceilings = ceilings(held)
    doc = {"results": results, "heldout_ceilings": held_ceilings,
           "heldout_counts": set_counts(held), "steps": args.steps, "seeds": args.seeds,
           "scenes": args.scenes, "machine": common.machine(), "commit": common.commit()}
    lines = report_lines(results, args, held_ceilings, doc["heldout_counts"])
    common.write_report(args.out, args.name, doc, lines)
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bench/reid_randomise.py",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("--variants", nargs="+", choices=tuple(VARIANTS), default=list(VARIANTS))
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--scenes", type=int, nargs="+", default=[2],
                    help="training scenes per variant: one row per number")
    ap.add_argument("--work", type=Path, default=Path("out/reid_randomise"))
    ap.add_argument("--name", default="reid_randomise")
    common.results_flag(ap)
    args = ap.parse_args(argv)
    args.argv = argv
    if args.steps < 1 or min(args.scenes) < 1:
        ap.error("--steps and --scenes must be at least 1")
    return common.run_main("bench/reid_randomise.py", lambda: measure(args))


if __name__ == "__main__":
    sys.exit(main())
