"""A robustness probe sweep of the `simgen` commands (issue 33's defect list): hostile names,
bad files in place of frames, meta files, checkpoints and assets, symbolic links, two writers at
once, kills followed by --resume, non-finite numbers in every numeric flag.

    python -m bench.robustness [--out DIR] [--only PATTERN] [--quick]

Every probe (bench.robustness_probes) runs real `simgen` processes in its own temporary folder,
each under a timeout (SIGTERM, then SIGKILL, of its process group), and is classified into one of
CLASSES, the first that applies in this order:

    data-loss      a file the probe planted (a user's file, an earlier output, a checkpoint) is
                   gone or changed
    hang           a process ran past its timeout, used more than MEMORY_CAP_MB of memory, or
                   a process it started still ran LEFTOVER_GRACE_S after the probe's last one
    crash          killed by a signal it was not sent, or an exit code outside {0, 1, 2, 130}
    traceback      "Traceback" in a process's stderr
    wrong-success  exit 0, but the probe's own check of the output fails, or the input should
                   have been refused
    bad-error      exit 2 with a message that is not one line or does not name what is wrong,
                   or a failure where the probe's check wanted a success
    ok

(probe-error, outside these, marks a probe whose own code failed: a bug of the sweep.)
Results: DIR/robustness.json (every probe) and DIR/robustness.md (counts, then each non-ok probe).
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

from bench import common, robustness_cases, robustness_probes, robustness_wide
from bench.robustness_core import Result, report_lines, run_probe, select


def all_probes() -> list:
    """Every probe: bench.robustness_probes' table, then bench.robustness_cases' and
    bench.robustness_wide's."""
    return [*robustness_probes.all_probes(), *robustness_cases.probes(), *robustness_wide.probes()]


def shared_needs() -> dict[str, tuple[str, ...]]:
    """Probe name -> the shared datasets it needs beyond the ones every sweep builds."""
    return {**robustness_probes.NEEDS, **robustness_cases.NEEDS, **robustness_wide.NEEDS}


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="python -m bench.robustness", description=__doc__.split("\n")[0])
    common.results_flag(parser)
    parser.add_argument("--only", metavar="PATTERN",
                        help="probes whose name matches this glob (a plain word: a substring)")
    parser.add_argument("--quick", action="store_true", help="the ~40-probe subset (a few minutes)")
    parser.add_argument("--keep", action="store_true", help="keep the sweep's temporary folder")
    return parser.parse_args(argv)


def sweep(args: argparse.Namespace) -> int:
    probes = select(all_probes(), args.only, args.quick)
    if not probes:
        print("no probe matches", file=sys.stderr)
        return 2
    estimate = robustness_probes.SETUP_SECONDS + sum(p.seconds for p in probes)
    print(f"{len(probes)} probes, about {estimate / 60:.1f} min on 2 cores", flush=True)
    sweep_root = Path(tempfile.mkdtemp(prefix="simgen-robustness-"))
    results = []
    try:
        start = time.monotonic()
        shared = robustness_probes.prepare(sweep_root / "shared", probes, shared_needs())
        print(f"shared datasets ready in {time.monotonic() - start:.0f} s", flush=True)
        for i, probe in enumerate(probes, 1):
            result = run_probe(probe, sweep_root, shared)
            results.append(result)
            flag = "" if result.cls == "ok" else f"  {result.detail[:150]!r}"
            print(f"[{i}/{len(probes)}] {result.cls:13s} {result.seconds:5.1f}s {probe.name}{flag}",
                  flush=True)
        total = time.monotonic() - start
    finally:
        if not args.keep:
            shutil.rmtree(sweep_root, ignore_errors=True)
    write_results(args, results, total)
    return 0


def write_results(args: argparse.Namespace, results: list[Result], total: float) -> None:
    counts = Counter(r.cls for r in results)
    doc = {"command": common.command_line("robustness"), "commit": common.commit(),
           "date": common.utc_now(), "machine": common.machine(load=common.load_averages()),
           "seconds": round(total, 1), "counts": {c: counts.get(c, 0) for c in counts},
           "probes": [r.as_json() for r in results]}
    header = ["# Robustness probe sweep (issue 33)", "",
              f"`{doc['command']}` at {doc['commit']}, {doc['date']}; {len(results)} probes in "
              f"{total / 60:.1f} min; load {doc['machine']['load']}."]
    common.write_report(args.out, "robustness", doc, report_lines(results, header))


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    return common.run_main("python -m bench.robustness", lambda: sweep(args))


if __name__ == "__main__":
    sys.exit(main())
