"""Figures: their metrics and directions, figure files (baselines, results.json), the comparison
of two sets of figures, and the tables that show it."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from simgen.errors import UserError
from simgen.io.atomic import write_json_atomic

HIGHER, LOWER = "higher", "lower"


@dataclass(frozen=True)
class Metric:
    name: str
    better: str  # HIGHER | LOWER
    digits: int  # shown with this many decimals


METRICS = {m.name: m for m in (Metric("success_rate", HIGHER, 1), Metric("median_te", LOWER, 3),
                               Metric("median_re", LOWER, 3), Metric("mAP", HIGHER, 1))}
METRIC_DIRECTIONS = {name: m.better for name, m in METRICS.items()}
LOCALIZE_METRICS = ("success_rate", "median_te", "median_re")
FIGURE_DIGITS = 4  # figures are stored rounded, so float noise below this does not churn files
OK, IMPROVEMENT, REGRESSION, MISSING, NEW = "ok", "improvement", "regression", "missing", "new"
FAILING = (REGRESSION, MISSING)

Figures = Mapping[str, float | None]


def metric_of(figure: str) -> str:
    metric = figure.rsplit(".", 1)[-1]
    if metric not in METRICS:
        raise UserError(f"figure {figure!r}: unknown metric {metric!r} "
                        f"(known: {', '.join(METRICS)})")
    return metric


# ---------------------------------------------------------------------------- files


@dataclass(frozen=True)
class FigureFile:
    """A baseline file, or the figures part of a results.json."""

    suite: str
    figures: dict[str, float | None]
    suite_digest: str | None = None
    simgen_version: str | None = None
    # figure -> {training seed: value}: the seeds a mean figure comes from (regression.seeds)
    seed_figures: dict[str, dict[int, float | None]] = dataclasses.field(default_factory=dict)


def round_figure(value: float | None) -> float | None:
    if value is None:
        return None
    if not math.isfinite(value):
        raise ValueError(f"figure value {value} is not finite")
    return round(float(value), FIGURE_DIGITS) + 0.0  # + 0.0 turns -0.0 into 0.0


def _figure_value(value: object, name: str, where: str) -> float | None:
    """A figure's value: a finite number, or null for "no value"."""
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise UserError(f"{where}: figure {name!r} = {value!r} is not a number")
    if not math.isfinite(value):
        raise UserError(f"{where}: figure {name!r} = {value} is not finite (use null for no value)")
    return float(value)


def read_figure_file(path: Path, suite_name: str, what: str = "baseline") -> FigureFile:
    """Read and validate a figures file; a malformed one is a one-line UserError naming it."""
    path = Path(path)
    where = f"malformed {what} {path}"
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        raise UserError(f"{what} file does not exist: {path}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise UserError(f"{where}: not JSON ({exc})") from None
    except OSError as exc:
        raise UserError(f"{what} {path} cannot be read ({exc.strerror or exc})") from None
    if not isinstance(doc, dict):
        raise UserError(f"{where}: expected a JSON object")
    figures = doc.get("figures")
    if not isinstance(figures, dict):
        raise UserError(f"{where}: no \"figures\" object")
    values = {}
    for name, value in figures.items():
        try:
            metric_of(name)
        except UserError as exc:
            raise UserError(f"{where}: {exc}") from None
        values[name] = _figure_value(value, name, where)
    suite = doc.get("suite")
    if not isinstance(suite, str):
        raise UserError(f"{where}: no \"suite\" name")
    if suite != suite_name:
        raise UserError(f"{what} {path} is for suite {suite!r}, not {suite_name!r}")
    return FigureFile(suite=suite, figures=values, suite_digest=doc.get("suite_digest"),
                      simgen_version=doc.get("simgen_version"),
                      seed_figures=_seed_figures(doc.get("seed_figures", {}), f"{where}: seed_figures"))


def _seed_figures(data: object, where: str) -> dict[str, dict[int, float | None]]:
    """{figure: {"SEED": value}} as {figure: {SEED: value}}, each value checked as a figure's."""
    if not isinstance(data, dict):
        raise UserError(f"{where}: expected an object")
    out = {}
    for name, values in data.items():
        if not isinstance(values, dict):
            raise UserError(f"{where}: {name!r}: expected an object of seed: value")
        try:
            metric_of(name)
        except UserError as exc:
            raise UserError(f"{where}: {exc}") from None
        seeds = {}
        for seed, value in values.items():
            if not (isinstance(seed, str) and seed.isdigit()):
                raise UserError(f"{where}: {name!r}: seed {seed!r} is not a seed")
            seeds[int(seed)] = _figure_value(value, name, where)
        out[name] = seeds
    return out


def jsonable(obj: object, results_only: bool = False) -> object:
    """Dataclasses, tuples and paths as JSON values; results_only: without the fields that
    change only the speed (simgen.options' speed_only)."""
    if dataclasses.is_dataclass(obj):
        return {f.name: jsonable(getattr(obj, f.name), results_only)
                for f in dataclasses.fields(obj)
                if not (results_only and f.metadata.get("speed_only"))}
    if isinstance(obj, tuple | list):
        return [jsonable(v, results_only) for v in obj]
    if isinstance(obj, Path):
        return str(obj)
    return obj


def digest_of(data: object) -> str:
    return hashlib.sha256(json.dumps(data, sort_keys=True, default=str).encode()).hexdigest()


def write_json(path: Path, doc: dict) -> None:
    """Sorted keys, two-space indent, trailing newline; written to a temporary name first.
    Non-finite numbers are refused (ValueError): JSON has none."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_json_atomic(path, doc, indent=2, sort_keys=True, allow_nan=False)


# ---------------------------------------------------------------------------- comparison


@dataclass(frozen=True)
class FigureComparison:
    figure: str
    baseline: float | None  # None: no value (or, with status "new", not in the baseline)
    current: float | None  # None: no value (or, with status "missing", not produced)
    tolerance: float
    better: str  # HIGHER | LOWER
    status: str  # OK | IMPROVEMENT | REGRESSION | MISSING | NEW

    @property
    def delta(self) -> float | None:
        if self.baseline is None or self.current is None:
            return None
        return self.current - self.baseline

    @property
    def failing(self) -> bool:
        return self.status in FAILING


def judge(baseline: float | None, current: float | None, tolerance: float, better: str) -> str:
    """OK, IMPROVEMENT or REGRESSION for two values of one figure.

    None is "no value" (e.g. no query got a pose, so there is no median error) and counts as
    the worst possible value: losing a value is a regression, gaining one an improvement.
    Non-finite values are refused (ValueError): the files they come from are checked first."""
    for value in (baseline, current):
        if value is not None and not math.isfinite(value):
            raise ValueError(f"figure value {value} is not finite")
    if baseline is None and current is None:
        return OK
    if baseline is None:
        return IMPROVEMENT
    if current is None:
        return REGRESSION
    gain = (current - baseline) if better == HIGHER else (baseline - current)
    slack = 1e-9 * max(1.0, abs(baseline))  # absorbs rounding, so a move of exactly tol is OK
    if gain < -tolerance - slack:
        return REGRESSION
    if gain > tolerance + slack:
        return IMPROVEMENT
    return OK


def compare(baseline: Figures, current: Figures, tolerances) -> tuple[FigureComparison, ...]:
    """One comparison per figure in either mapping, sorted by figure name; `tolerances.of(name)`
    gives each figure's absolute tolerance."""
    rows = []
    for name in sorted(set(baseline) | set(current)):
        better = METRIC_DIRECTIONS[metric_of(name)]
        tol = tolerances.of(name)
        if name not in current:
            status = MISSING
        elif name not in baseline:
            status = NEW
        else:
            status = judge(baseline[name], current[name], tol, better)
        rows.append(FigureComparison(name, baseline.get(name), current.get(name), tol, better,
                                     status))
    return tuple(rows)


def verdict(rows: tuple[FigureComparison, ...]) -> str:
    counts = {s: sum(r.status == s for r in rows) for s in (OK, IMPROVEMENT, REGRESSION, MISSING,
                                                             NEW)}
    parts = [f"{counts[s]} {label}" for s, label in ((REGRESSION, "regressed"),
                                                     (MISSING, "missing"),
                                                     (IMPROVEMENT, "improved"), (NEW, "new"))
             if counts[s]]
    head = "FAIL" if counts[REGRESSION] or counts[MISSING] else "OK"
    detail = f"{counts[OK]} of {len(rows)} figures within tolerance"
    return f"{head}: {detail}" + (f"; {', '.join(parts)}" if parts else "")


def fmt_value(value: float | None, metric: str, signed: bool = False) -> str:
    if value is None:
        return "-"
    digits = METRICS[metric].digits
    return f"{value:+.{digits}f}" if signed else f"{value:.{digits}f}"


COMPARISON_HEADER = ["figure", "baseline", "current", "delta", "tolerance", "better", "status"]


def comparison_rows(rows: tuple[FigureComparison, ...]) -> list[list[str]]:
    out = []
    for r in rows:
        metric = metric_of(r.figure)
        base = ("(none)" if r.status == NEW else fmt_value(r.baseline, metric))
        cur = ("(not produced)" if r.status == MISSING else fmt_value(r.current, metric))
        status = r.status.upper() if r.status != OK else "ok"
        out.append([r.figure, base, cur, fmt_value(r.delta, metric, signed=True),
                    f"{r.tolerance:.{METRICS[metric].digits}f}", r.better, status])
    return out


def format_text_table(header: list[str], rows: list[list[str]]) -> str:
    """Fixed-width plain text table (for the terminal and CI logs)."""
    widths = [max(len(str(c)) for c in col) for col in zip(header, *rows, strict=True)]
    numeric = [0 < i < len(header) - 2 for i in range(len(header))]

    def line(cells):
        return "  ".join(c.rjust(w) if num else c.ljust(w)
                         for c, w, num in zip(cells, widths, numeric, strict=True)).rstrip()

    return "\n".join([line(header), line(["-" * w for w in widths]), *map(line, rows)]) + "\n"


def format_markdown_table(header: list[str], rows: list[list[str]]) -> str:
    align = ["---"] + ["---:"] * (len(header) - 3) + ["---", "---"]
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join(align) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines) + "\n"
