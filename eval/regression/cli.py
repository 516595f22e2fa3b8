"""`simgen bench`: its flags and the run: load the suite and the baseline, run the suite (or read
a results file), compare, write the report, exit 0 / 1 / 2. `COMMAND` is what pyproject.toml
registers as `simgen bench` (entry-point group simgen.commands, read by simgen.cli)."""

from __future__ import annotations

import argparse
import sys
from collections import Counter
from collections.abc import Callable
from pathlib import Path

from simgen.cli.registry import Command
from simgen.errors import UserError
from simgen_eval.regression import stages
from simgen_eval.regression.cache import clear_cache
from simgen_eval.regression.figures import (
    COMPARISON_HEADER,
    IMPROVEMENT,
    MISSING,
    NEW,
    OK,
    REGRESSION,
    FigureFile,
    compare,
    comparison_rows,
    format_text_table,
    read_figure_file,
    verdict,
    write_json,
)
from simgen_eval.regression.report import baseline_document, write_outputs
from simgen_eval.regression.seeds import SeedTolerances
from simgen_eval.regression.suite import Suite, available_suites, read_suite
from simgen_eval.runs import check_outside_builds, default_bench_out

BASELINE_DIR = Path(__file__).resolve().parents[1] / "baselines"


def load_suite(name_or_path: str) -> Suite:
    """A suite by name (eval/suites/NAME.toml) or path, checked as far as the stages can before
    running anything."""
    suite = read_suite(name_or_path)
    try:
        stages.check_stages(suite)
    except UserError as exc:
        raise UserError(f"suite {suite.name!r}: {exc}") from None
    return suite


def add_bench_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--suite", default="ci",
                   help=f"suite name in eval/suites/ ({', '.join(available_suites())}) or a "
                        "path to a .toml file (default ci)")
    p.add_argument("--out", type=Path, default=None,
                   help="output folder: report, plots, results.json, cache/; not inside a "
                        "simgen build folder (default runs/bench/SUITE under the current "
                        "folder)")
    p.add_argument("--baseline", type=Path, default=None,
                   help="baseline file (default: eval/baselines/SUITE.json for a suite named by "
                        "name, SUITE.baseline.json beside a suite given as a .toml path)")
    p.add_argument("--update-baseline", action="store_true",
                   help="write this run's figures to the baseline file (after an intended change)")
    p.add_argument("--results", type=Path, default=None, metavar="FILE",
                   help="compare the figures of this results file (e.g. an earlier "
                        "OUT/results.json) instead of running the suite")
    p.add_argument("--overwrite", action="store_true",
                   help="replace the report in an existing output folder (cached stages are "
                        "reused)")
    p.add_argument("--fresh", action="store_true",
                   help="empty the stage cache first: rebuild scenes, re-export, retrain "
                        "(implies --overwrite)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")


def _log(suite_name: str) -> Callable[[str], None]:
    def log(message: str) -> None:
        print(f"[bench {suite_name}] {message}", flush=True)

    return log


def _read_baseline(path: Path, suite: Suite, update: bool, log) -> FigureFile | None:
    """The baseline; None when there is none yet and we are about to write one."""
    if not path.is_file():
        if update:
            return None
        raise UserError(f"no baseline for suite {suite.name!r}: {path} does not exist "
                        "(run with --update-baseline to create it)")
    try:
        return read_figure_file(path, suite.name)
    except UserError as exc:
        if not update:
            raise
        log(f"replacing the unreadable baseline ({exc})")
        return None


def _check_out(out: Path, overwrite: bool) -> None:
    """Outside every simgen build. A folder holding only cache/ is an interrupted run: carry
    on. Anything else is kept unless asked."""
    check_outside_builds(out)
    for parent in out.parents:
        if parent.exists():
            if not parent.is_dir():
                raise UserError(f"--out: {parent} is a file, not a folder")
            break
    held = sorted(p.name for p in out.iterdir() if p.name != "cache") if out.is_dir() else []
    if (held or out.is_file()) and not overwrite:
        raise UserError(f"{out} already exists and holds {held[0] if held else 'a file'} "
                        "(use --overwrite to replace the report, reusing cached stages, or "
                        "--fresh to redo everything)")
    if out.is_file():
        raise UserError(f"--out: {out} is a file, not a folder")


def default_baseline(suite_arg: str, suite: Suite) -> Path:
    """Where a suite's baseline lives unless --baseline says: simgen's own suites' in
    eval/baselines/, a suite file's beside it (never in the installed package's folder)."""
    path = Path(suite_arg)
    if path.suffix == ".toml":
        return path.with_name(f"{path.stem}.baseline.json")
    return BASELINE_DIR / f"{suite.name}.json"


def baseline_verdict(rows) -> str:
    """The line --update-baseline prints: what the new baseline records against the old one."""
    counts = Counter(r.status for r in rows)
    changed = counts[IMPROVEMENT] + counts[REGRESSION]
    return (f"baseline: {len(rows) - counts[MISSING]} figures recorded ({counts[NEW]} new, "
            f"{changed} changed beyond tolerance, {counts[OK]} within tolerance"
            + (f", {counts[MISSING]} no longer measured" if counts[MISSING] else "") + ")")


def run_bench(args: argparse.Namespace) -> int:
    """0: every figure within tolerance (or improved, or new); 1: a regression or a missing
    figure; bad input raises UserError before anything is written."""
    suite = load_suite(args.suite)
    log = _log(suite.name)
    baseline_path = Path(args.baseline or default_baseline(args.suite, suite))
    baseline = _read_baseline(baseline_path, suite, args.update_baseline, log)
    base_figures = baseline.figures if baseline else {}
    # a figure averaged over training seeds: its tolerance grows with the baseline seeds' spread
    tolerances = SeedTolerances(suite.tolerance, baseline.seed_figures if baseline else {})

    if args.results is not None:
        results = read_figure_file(args.results, suite.name, what="results")
        current, seed_figures = results.figures, results.seed_figures
        rows = compare(base_figures, current, tolerances)
    else:
        out = Path(args.out or default_bench_out(suite.name))
        _check_out(out, args.overwrite or args.fresh)
        if args.fresh:
            clear_cache(out / "cache")
        log(f"{suite.description or 'suite ' + suite.name} -> {out}")
        run = stages.run_suite(suite, out / "cache", progress=not args.quiet, log=log)
        current, seed_figures = run.figures, run.seed_figures
        rows = compare(base_figures, current, tolerances)
        write_outputs(out, suite, run, rows, baseline_path, baseline)
        log(f"finished in {run.seconds:.1f} s; report {out / 'report.md'}")

    if baseline is not None and baseline.suite_digest not in (None, suite.digest()):
        print(f"note: {baseline_path} was made with another definition of suite {suite.name!r}",
              file=sys.stderr)
    print(format_text_table(COMPARISON_HEADER, comparison_rows(rows)), end="")
    print(baseline_verdict(rows) if args.update_baseline else verdict(rows))
    if args.update_baseline:
        write_json(baseline_path, baseline_document(suite, current, seed_figures))
        print(f"wrote baseline {baseline_path} ({len(current)} figures)")
        return 0
    if any(r.status == IMPROVEMENT for r in rows):
        print("improvements beyond tolerance: after checking them, record them with "
              "--update-baseline")
    return 1 if any(r.failing for r in rows) else 0


COMMAND = Command(help="regression suites (localization, ReID)", add_arguments=add_bench_arguments,
                  run=run_bench)
