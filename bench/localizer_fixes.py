"""The localizer's two paper fixes alone, on the release suite's scenes and protocol: success rates
and right pairs with stage 1 of Algorithm 1 merging at IoU > 0.25 (the paper; today's default)
against IoU > 0.75 (what the code did before), everything else equal.

    python -m bench.localizer_fixes RUN [--suite full] [--out out/bench_results/localizer_fixes.md]

RUN is the output folder of `simgen bench --suite SUITE` (its cache holds the built scenes and the
trained DATOR). Every scene of the suite is localized twice with the suite's [localize] options
(embedders, protocols, strides) in RUN/localizer_fixes/, and the figures are pooled over scenes
as the suite pools them. Writes OUT and OUT with .json; --out bench/results/localizer_fixes.md for
the tracked figures.

The other localizer fix (candidates enumerated best-first, so that max_candidates only drops the
worst) cannot change a run with the default top_m and max_detections: their enumeration never
reaches the cap (`enumeration_bound`), which the report states with the numbers.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from pathlib import Path

from bench import common
from simgen.errors import UserError

# label -> stage 1's iou_eps: merged are boxes overlapping with IoU > iou_eps
VARIANTS = {"before: IoU > 0.75": 0.75, "after: IoU > 0.25": 0.25}


def enumeration_bound(max_detections: int, top_m: int, min_size: int, max_size: int) -> int:
    """Assignments the candidate enumeration can produce: every subset of min_size..max_size of
    the detections, each detection with top_m memory choices."""
    return sum(math.comb(max_detections, k) * top_m ** k for k in range(min_size, max_size + 1))


def stage_folder(cache: Path, name: str) -> Path:
    """The finished stage folder cache/NAME-KEY (UserError when there is none, or several)."""
    from simgen_eval.regression.cache import STAGE_MARKER

    found = [p for p in cache.glob(f"{name}-*")
             if p.name[len(name) + 1:].isalnum() and (p / STAGE_MARKER).is_file()]
    if len(found) != 1:
        raise UserError(f"{cache}: expected one finished stage {name}-KEY, found {len(found)} "
                        "(run simgen bench --suite SUITE --out RUN first)")
    return found[0]


def pooled(results: list[dict]) -> dict[tuple[str, str], dict]:
    """Per (embedder, protocol), over scenes: queries, successes, right pairs of the chosen
    assignments, and memory objects."""
    table: dict[tuple[str, str], dict] = {}
    for doc in results:
        for summary in doc["summaries"]:
            key = (summary["embedder"], summary["protocol"])
            row = table.setdefault(key, {"queries": 0, "successes": 0, "pairs": 0,
                                         "right_pairs": 0, "memory_objects": 0})
            row["memory_objects"] += summary["memory_objects"]
        for q in doc["queries"]:
            row = table[(q["embedder"], q["protocol"])]
            row["queries"] += 1
            row["successes"] += bool(q["success"])
            row["pairs"] += len(q["assignment"])
            row["right_pairs"] += q["correct_pairs"]
    return table


def format_report(args, tables: dict[str, dict], bound: int, cap: int, scenes: list[Path]) -> str:
    lines = [
        f"# Issue 17: the localizer fixes alone, on the {args.suite} suite",
        "",
        f"`{common.command_line('localizer_fixes', [str(args.run), '--suite', args.suite])}`: the suite's "
        f"{len(scenes)} scene{'s' * (len(scenes) != 1)}, its [localize] options, the DATOR it "
        "trained; only stage 1's merge threshold differs (before: boxes merged at IoU > 0.75, "
        "after: at IoU > 0.25 as in the paper and its code).",
        "",
        "| embedder | protocol | queries | "
        + " | ".join(f"success, {v.split(':')[0]} (%) | right pairs, {v.split(':')[0]} | "
                     f"memory objects, {v.split(':')[0]}" for v in tables)
        + " |",
        "| --- | --- | ---: | " + " | ".join("---: | ---: | ---:" for _ in tables) + " |",
    ]
    first = next(iter(tables.values()))
    for key in sorted(first):
        cells = []
        for table in tables.values():
            row = table[key]
            rate = 100.0 * row["successes"] / row["queries"] if row["queries"] else 0.0
            cells.append(f"{rate:.1f} | {row['right_pairs']} of {row['pairs']} | "
                         f"{row['memory_objects']}")
        name = key[0].split(":")[0] if key[0].startswith("dator:") else key[0]
        lines.append(f"| {name} | {key[1]} | {first[key]['queries']} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "Right pairs: pairs of the chosen assignments (all queries, successes or not) whose "
        "detection is the memory object's instance; memory objects summed over scenes.",
        "",
        f"Best-first candidates: with the defaults the enumeration has at most {bound:,} "
        f"assignments per query, under the cap max_candidates = {cap:,}; the cap's order never "
        "decides, so this fix changes nothing in the release suite (it does with --top-m 5).",
        "",
    ]
    return "\n".join(lines)


def measure(args: argparse.Namespace) -> int:
    import warnings

    from simgen_eval.localize_cmd import LocalizeOptions, localize_dataset
    from simgen_eval.localizer import LocalizerConfig
    from simgen_eval.regression.cli import load_suite

    warnings.filterwarnings("ignore", message="The value of the smallest subnormal")
    suite = load_suite(args.suite)
    cache = args.run / "cache"
    if not cache.is_dir():
        raise UserError(f"{args.run}: no cache/ folder (give the --out of simgen bench)")
    scenes = [stage_folder(cache, f"scene-s{seed}") for seed in suite.scenes.seeds]
    checkpoint = stage_folder(cache, "dator") / "last.pt" if "dator" in \
        suite.localize.embedders else None
    specs = tuple(f"dator:{checkpoint}" if name == "dator" else name
                  for name in suite.localize.embedders)
    options = LocalizeOptions(**{f.name: getattr(suite.localize, f.name)
                                 for f in dataclasses.fields(LocalizeOptions)})
    options = dataclasses.replace(options, embedders=specs)
    tables = {}
    for label, iou_eps in VARIANTS.items():
        results = []
        for scene in scenes:
            out = args.run / "localizer_fixes" / f"iou{iou_eps}" / scene.name
            print(f"{label}: {scene.name}", flush=True)
            results.append(localize_dataset(scene, options, out, overwrite=True, progress=False,
                                            echo=False, memory_overrides={"iou_eps": iou_eps}))
        tables[label] = pooled(results)
    cfg = LocalizerConfig()
    bound = enumeration_bound(cfg.max_detections, options.top_m or cfg.top_m, cfg.min_objects,
                              cfg.max_subset_size)
    text = format_report(args, tables, bound, cfg.max_candidates, scenes)
    common.write_text(args.out, text)
    args.out.with_suffix(".json").write_text(json.dumps(
        {label: {f"{e}/{p}": row for (e, p), row in table.items()}
         for label, table in tables.items()}, indent=1) + "\n")
    print(text)
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path, metavar="RUN", help="simgen bench --out folder")
    ap.add_argument("--suite", default="full")
    ap.add_argument("--out", type=Path, default=common.results_file("localizer_fixes.md"),
                    help="the Markdown report, its .json beside it (default %(default)s)")
    args = ap.parse_args(argv)
    return common.run_main("bench/localizer_fixes.py", lambda: measure(args))


if __name__ == "__main__":
    sys.exit(main())
