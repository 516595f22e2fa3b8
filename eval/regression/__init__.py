"""`simgen bench --suite NAME`: end-to-end regression suites against a committed baseline.

A suite (TOML data in eval/suites/) builds fixed-seed scenes, exports a ReID set, trains DATOR for
a bounded number of steps and runs the object-map localizer with each embedder in the same- and
cross-sequence protocols. Its figures

    localize.<protocol>.<embedder>.success_rate    % of queries, higher is better
    localize.<protocol>.<embedder>.median_te       metres, lower is better
    localize.<protocol>.<embedder>.median_re       radians, lower is better
    reid.<embedder>.mAP                            %, higher is better

are compared with eval/baselines/<suite>.json, each with the suite's absolute tolerance (for a
figure of DATOR trained with several [dator] seeds: their mean, its tolerance widened by the
baseline seeds' spread, regression.seeds): a move in
the bad direction beyond it is a regression (exit 1), one in the good direction an improvement
(reported, exit 0). A figure of the baseline that the run does not produce fails; a figure the
baseline lacks is reported as new. `--update-baseline` rewrites the baseline (byte-stable: no
timestamps, sorted keys, rounded figures).

Output folder (default runs/bench/<suite>; never inside a simgen build): report.md, results.json,
success.png, cdf.png, and cache/ with one folder per stage, keyed by the stage's configuration
and a fingerprint of the code it runs (for an embedder from outside simgen, its spec and its
version or source digest), so a rerun redoes only what changed; --fresh empties the cache first. A baseline or
results file with a figure that is not a finite number (NaN, Infinity) is bad input (exit 2);
"no value" is null.

Modules, each using only those above it:
    figures   metrics and directions, figure files, the comparison and its tables
    suite     suite TOML -> typed, validated Suite (localize options: simgen_eval.localize_cmd; the
              DATOR options and defaults: simgen_dator.config)
    cache     stage folders keyed by configuration and code fingerprint
    seeds     DATOR per training seed (dator@SEED), mean figures, tolerances from their spread
    stages    scenes, ReID export, DATOR training, localization, ReID evaluation (the one
              module that trains DATOR and builds scenes)
    report    report.md, results.json, plots, the baseline document
    cli       `simgen bench` flags and run (add_bench_arguments, run_bench, COMMAND)
"""

from simgen_eval.localize_cmd import LocalizeOptions
from simgen_eval.regression.cache import STAGE_MARKER, StageCache, StageRecord, code_fingerprint
from simgen_eval.regression.cli import BASELINE_DIR, add_bench_arguments, load_suite, run_bench
from simgen_eval.regression.figures import (
    FAILING,
    HIGHER,
    IMPROVEMENT,
    LOWER,
    METRIC_DIRECTIONS,
    METRICS,
    MISSING,
    NEW,
    OK,
    REGRESSION,
    FigureComparison,
    FigureFile,
    compare,
    judge,
    metric_of,
    read_figure_file,
    round_figure,
    verdict,
)
from simgen_eval.regression.stages import (
    SuiteRun,
    faulted_view,
    localize_figures,
    localize_stage,
    run_suite,
)
from simgen_eval.regression.suite import (
    SUITE_DIR,
    DatorSpec,
    Fault,
    ReidSpec,
    SceneSpec,
    Suite,
    Tolerances,
    available_suites,
    parse_suite,
    reid_embedders,
)

__all__ = [
    "BASELINE_DIR", "FAILING", "HIGHER", "IMPROVEMENT", "LOWER", "METRICS", "METRIC_DIRECTIONS",
    "MISSING", "NEW", "OK", "REGRESSION", "STAGE_MARKER", "SUITE_DIR", "DatorSpec", "Fault",
    "FigureComparison", "FigureFile", "LocalizeOptions", "ReidSpec", "SceneSpec", "StageCache",
    "StageRecord", "Suite", "SuiteRun", "Tolerances", "add_bench_arguments", "available_suites",
    "code_fingerprint", "compare", "faulted_view", "judge", "load_suite", "localize_figures",
    "localize_stage", "metric_of", "parse_suite", "read_figure_file", "reid_embedders",
    "round_figure", "run_bench", "run_suite", "verdict",
]
