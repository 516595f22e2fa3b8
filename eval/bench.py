"""`simgen bench --suite NAME`: end-to-end regression suites against a committed baseline.

A suite (TOML data in eval/suites/) builds fixed-seed scenes, exports a ReID set, trains DATOR for
a bounded number of steps and runs the object-map localizer with each embedder in the same- and
cross-sequence protocols. Its figures

    localize.<protocol>.<embedder>.success_rate    % of queries, higher is better
    localize.<protocol>.<embedder>.median_te       metres, lower is better
    localize.<protocol>.<embedder>.median_re       radians, lower is better
    reid.<embedder>.mAP                            %, higher is better

are compared with eval/baselines/<suite>.json, each with the suite's absolute tolerance: a move in
the bad direction beyond it is a regression (exit 1), one in the good direction an improvement
(reported, exit 0). A figure of the baseline that the run does not produce fails; a figure the
baseline lacks is reported as new. `--update-baseline` rewrites the baseline (byte-stable: no
timestamps, sorted keys, rounded figures).

Output folder (default out/bench/<suite>): report.md, results.json, success.png, cdf.png, and
cache/ with one folder per stage, keyed by the stage's configuration and a fingerprint of the code
it runs, so a rerun redoes only what changed; --fresh empties the cache first.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import hashlib
import io
import json
import math
import os
import platform
import shutil
import sys
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

from simgen.config import read_named_toml
from simgen.errors import UserError

REPO_ROOT = Path(__file__).resolve().parent.parent
SUITE_DIR = Path(__file__).resolve().parent / "suites"
BASELINE_DIR = Path(__file__).resolve().parent / "baselines"

HIGHER, LOWER = "higher", "lower"
METRIC_DIRECTIONS = {"success_rate": HIGHER, "median_te": LOWER, "median_re": LOWER,
                     "mAP": HIGHER}
METRIC_DIGITS = {"success_rate": 1, "median_te": 3, "median_re": 3, "mAP": 1}
LOCALIZE_METRICS = ("success_rate", "median_te", "median_re")
FIGURE_DIGITS = 4  # figures are stored rounded, so float noise below this does not churn files
PROTOCOLS = ("same", "cross")
LOCALIZE_EMBEDDERS = ("oracle", "random", "colorhist", "random-vit", "dator")
REID_EMBEDDERS = ("random", "colorhist", "random-vit", "dator")
OK, IMPROVEMENT, REGRESSION, MISSING, NEW = "ok", "improvement", "regression", "missing", "new"
FAILING = (REGRESSION, MISSING)
STAGE_MARKER = ".bench-stage.json"
ENV_PACKAGES = ("numpy", "scipy", "torch", "open3d", "opencv-python-headless", "pyrender",
                "trimesh", "pybullet")

Figures = Mapping[str, float | None]


# ============================================================================ suite definition


@dataclass(frozen=True)
class SceneSpec:
    """The scenes: one build per seed, all with the same preset and sizes."""

    preset: str = "default"
    rooms: int | None = None  # None: the preset's
    seeds: tuple[int, ...] = (0,)
    sequences: int = 2
    frames: int = 200
    size: str = "320x240"
    workers: int | None = None  # render processes; not part of the cache key (same output)

    def __post_init__(self) -> None:
        from simgen.config import MAX_ROOMS, parse_size

        if not self.seeds:
            raise UserError("[scenes] seeds: give at least one seed")
        if len(set(self.seeds)) != len(self.seeds):
            raise UserError(f"[scenes] seeds: {list(self.seeds)} has duplicates")
        if self.rooms is not None and not 1 <= self.rooms <= MAX_ROOMS:
            raise UserError(f"[scenes] rooms: {self.rooms} is outside 1..{MAX_ROOMS}")
        if self.sequences < 1:
            raise UserError(f"[scenes] sequences: {self.sequences} must be >= 1")
        if self.frames < 2:
            raise UserError(f"[scenes] frames: {self.frames} must be >= 2")
        if self.workers is not None and self.workers < 1:
            raise UserError(f"[scenes] workers: {self.workers} must be >= 1")
        try:
            parse_size(self.size)
        except UserError as exc:
            raise UserError(f"[scenes] size: {exc}") from None


@dataclass(frozen=True)
class ReidSpec:
    """The ReID export (simgen.reid_export options) and the embedders whose mAP is a figure."""

    frame_step: int = 5
    min_pixels: int = 400
    margin: float = 0.1
    max_border_cut: float = 0.25
    test_fraction: float = 0.5
    query_sequences: tuple[str, ...] = ("seq_01",)
    mask_depth: bool = False
    seed: int = 0
    evaluate: tuple[str, ...] = ("colorhist", "dator")

    def __post_init__(self) -> None:
        try:
            self.export_config()
        except UserError as exc:
            raise UserError(f"[reid] {exc}") from None
        for name in self.evaluate:
            if name not in REID_EMBEDDERS:
                raise UserError(f"[reid] evaluate: unknown embedder {name!r} "
                                f"(known: {', '.join(REID_EMBEDDERS)})")

    def export_config(self):
        from simgen.reid_export import ReidExportConfig

        return ReidExportConfig(margin=self.margin, min_pixels=self.min_pixels,
                                max_border_cut=self.max_border_cut, frame_step=self.frame_step,
                                test_fraction=self.test_fraction,
                                query_sequences=self.query_sequences, mask_depth=self.mask_depth)


@dataclass(frozen=True)
class DatorSpec:
    """DATOR training on the suite's ReID set; the last checkpoint is the embedder `dator`."""

    config: str = "tiny"
    epochs: int | None = None  # None: the config's (the LR schedule spans it)
    max_steps: int | None = None  # stop after this many optimiser steps
    seed: int = 0
    threads: int | None = 1  # torch CPU threads; results are bit-reproducible per thread count

    def __post_init__(self) -> None:
        from dator.config import CONFIGS

        if self.config not in CONFIGS:
            raise UserError(f"[dator] config: unknown {self.config!r} (known: {', '.join(CONFIGS)})")
        for name in ("epochs", "max_steps", "threads"):
            value = getattr(self, name)
            if value is not None and value < 1:
                raise UserError(f"[dator] {name}: {value} must be >= 1")


@dataclass(frozen=True)
class LocalizeSpec:
    """`simgen localize` options; `dator` in embedders is the checkpoint the suite trains."""

    embedders: tuple[str, ...] = ("oracle", "colorhist", "dator")
    protocols: tuple[str, ...] = PROTOCOLS
    scenes: tuple[int, ...] = ()  # seeds of the scenes to localize in; empty = every scene
    map_seq: str = "seq_00"
    map_every: int = 30
    map_offset: int = 0
    query_every: int = 30
    query_offset: int = 15
    max_queries: int = 0  # per scene and protocol, 0 = all
    noise: str = "none"
    min_pixels: int = 200
    k_best: int | None = None
    top_m: int | None = None
    seed: int = 0

    def __post_init__(self) -> None:
        for name in self.embedders:
            if name not in LOCALIZE_EMBEDDERS:
                raise UserError(f"[localize] embedders: unknown {name!r} "
                                f"(known: {', '.join(LOCALIZE_EMBEDDERS)})")
        if not self.embedders or len(set(self.embedders)) != len(self.embedders):
            raise UserError(f"[localize] embedders: {list(self.embedders)} must be non-empty and "
                            "without duplicates")
        if not self.protocols or not set(self.protocols) <= set(PROTOCOLS) or \
                len(set(self.protocols)) != len(self.protocols):
            raise UserError(f"[localize] protocols: {list(self.protocols)} must be a non-empty "
                            f"subset of {', '.join(PROTOCOLS)}")
        for name in ("map_every", "query_every"):
            if getattr(self, name) < 1:
                raise UserError(f"[localize] {name}: {getattr(self, name)} must be >= 1")
        for name in ("map_offset", "query_offset", "max_queries", "min_pixels"):
            if getattr(self, name) < 0:
                raise UserError(f"[localize] {name}: {getattr(self, name)} must be >= 0")
        for name in ("k_best", "top_m"):
            value = getattr(self, name)
            if value is not None and value < 1:
                raise UserError(f"[localize] {name}: {value} must be >= 1")
        from eval.perception import PerceptionNoise

        try:
            PerceptionNoise.parse(self.noise)
        except UserError as exc:
            raise UserError(f"[localize] noise: {exc}") from None


@dataclass(frozen=True)
class Tolerances:
    """Absolute tolerance per metric, optionally overridden for single figures."""

    by_metric: tuple[tuple[str, float], ...]
    by_figure: tuple[tuple[str, float], ...] = ()

    def __post_init__(self) -> None:
        given = dict(self.by_metric)
        unknown = sorted(set(given) - set(METRIC_DIRECTIONS))
        if unknown:
            raise UserError(f"[tolerance] unknown metric {unknown[0]!r} "
                            f"(known: {', '.join(METRIC_DIRECTIONS)})")
        for metric in METRIC_DIRECTIONS:
            if metric not in given:
                raise UserError(f"[tolerance] missing {metric!r} (needed: "
                                f"{', '.join(METRIC_DIRECTIONS)})")
        for name, value in (*self.by_metric, *self.by_figure):
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
                raise UserError(f"[tolerance] {name}: {value!r} must be a number >= 0")
        for name, _ in self.by_figure:
            metric_of(name)  # a figure name with a known metric

    def of(self, figure: str) -> float:
        overrides = dict(self.by_figure)
        if figure in overrides:
            return float(overrides[figure])
        return float(dict(self.by_metric)[metric_of(figure)])


@dataclass(frozen=True)
class Fault:
    """A deliberate defect, for testing that the suite catches it: `fx_scale` multiplies the fx
    the localizer reads from every sequence's camera.json (a wrong intrinsic calibration)."""

    fx_scale: float = 1.0

    @property
    def active(self) -> bool:
        return self != Fault()

    @classmethod
    def parse(cls, text: str) -> Fault:
        """'fx_scale=1.3' (comma-separated key=value items; '' = no fault)."""
        values: dict[str, float] = {}
        for item in filter(None, (part.strip() for part in text.split(","))):
            key, sep, value = item.partition("=")
            names = [f.name for f in dataclasses.fields(cls)]
            if not sep or key not in names:
                raise UserError(f"fault: bad item {item!r} (known: {', '.join(names)}, as key=value)")
            try:
                values[key] = float(value)
            except ValueError:
                raise UserError(f"fault: {key} = {value!r} is not a number") from None
        fault = cls(**values)
        if not (math.isfinite(fault.fx_scale) and fault.fx_scale > 0):
            raise UserError(f"fault: fx_scale = {fault.fx_scale} must be > 0")
        return fault

    def __str__(self) -> str:
        return ",".join(f"{f.name}={getattr(self, f.name)}" for f in dataclasses.fields(self)
                        if getattr(self, f.name) != f.default)


@dataclass(frozen=True)
class Suite:
    name: str
    scenes: SceneSpec
    localize: LocalizeSpec
    tolerance: Tolerances
    reid: ReidSpec | None = None
    dator: DatorSpec | None = None
    description: str = ""
    fault: Fault = field(default_factory=Fault)

    def uses_dator(self) -> bool:
        return "dator" in self.localize.embedders or (
            self.reid is not None and "dator" in self.reid.evaluate)

    def localized_seeds(self) -> tuple[int, ...]:
        return self.localize.scenes or self.scenes.seeds

    def expected_figures(self) -> tuple[str, ...]:
        names = [f"localize.{protocol}.{embedder}.{metric}" for protocol in self.localize.protocols
                 for embedder in self.localize.embedders for metric in LOCALIZE_METRICS]
        if self.reid is not None:
            names += [f"reid.{embedder}.mAP" for embedder in self.reid.evaluate]
        return tuple(sorted(names))

    def digest(self) -> str:
        """Short hash of what determines the figures (not the name, description or tolerances)."""
        data = {k: v for k, v in _jsonable(self).items()
                if k not in ("name", "description", "tolerance")}
        return _hash(data)[:16]


def metric_of(figure: str) -> str:
    metric = figure.rsplit(".", 1)[-1]
    if metric not in METRIC_DIRECTIONS:
        raise UserError(f"figure {figure!r}: unknown metric {metric!r} "
                        f"(known: {', '.join(METRIC_DIRECTIONS)})")
    return metric


# ---------------------------------------------------------------------------- TOML -> Suite


def _coerce(value: object, annotation: str, where: str) -> object:
    """A TOML value checked against a dataclass field annotation (a string, by name)."""
    ann = annotation.replace(" ", "")
    if ann.endswith("|None"):
        return _coerce(value, ann[: -len("|None")], where)  # TOML has no null: absent = None
    if ann == "bool":
        if not isinstance(value, bool):
            raise UserError(f"{where}: expected true or false, got {value!r}")
        return value
    if ann in ("int", "float"):
        if isinstance(value, bool) or not isinstance(value, int | float) or (
                ann == "int" and not isinstance(value, int)):
            raise UserError(f"{where}: expected {'an integer' if ann == 'int' else 'a number'}, "
                            f"got {value!r}")
        return float(value) if ann == "float" else value
    if ann == "str":
        if not isinstance(value, str):
            raise UserError(f"{where}: expected a string, got {value!r}")
        return value
    if ann.startswith("tuple[") and ann.endswith(",...]"):
        if not isinstance(value, list):
            raise UserError(f"{where}: expected a list, got {value!r}")
        inner = ann[len("tuple["): -len(",...]")]
        return tuple(_coerce(v, inner, f"{where}[{i}]") for i, v in enumerate(value))
    raise TypeError(f"unsupported annotation {annotation}")


def _read_table(data: object, cls: type, where: str):
    if not isinstance(data, dict):
        raise UserError(f"{where}: expected a table, got {data!r}")
    fields_by_name = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields_by_name))
    if unknown:
        raise UserError(f"{where}: unknown key {unknown[0]!r} (known: {', '.join(fields_by_name)})")
    kwargs = {name: _coerce(value, str(fields_by_name[name].type), f"{where}.{name}")
              for name, value in data.items()}
    return cls(**kwargs)


def _read_tolerances(data: object) -> Tolerances:
    if not isinstance(data, dict):
        raise UserError("[tolerance]: expected a table of metric = tolerance")
    figures = data.get("figures", {})
    if not isinstance(figures, dict):
        raise UserError("[tolerance.figures]: expected a table of \"figure\" = tolerance")
    by_metric = tuple(sorted((k, v) for k, v in data.items() if k != "figures"))
    return Tolerances(by_metric=by_metric, by_figure=tuple(sorted(figures.items())))


def parse_suite(data: dict, name: str) -> Suite:
    """A validated Suite from parsed TOML; every problem is a one-line UserError."""
    sections = {"description", "scenes", "reid", "dator", "localize", "tolerance", "fault"}
    unknown = sorted(set(data) - sections)
    if unknown:
        raise UserError(f"unknown key {unknown[0]!r} (known: {', '.join(sorted(sections))})")
    for required in ("scenes", "localize", "tolerance"):
        if required not in data:
            raise UserError(f"missing section [{required}]")
    description = _coerce(data.get("description", ""), "str", "description")
    fault = Fault.parse(_coerce(data.get("fault", ""), "str", "fault"))
    suite = Suite(
        name=name, description=description,
        scenes=_read_table(data["scenes"], SceneSpec, "[scenes]"),
        localize=_read_table(data["localize"], LocalizeSpec, "[localize]"),
        tolerance=_read_tolerances(data["tolerance"]),
        reid=_read_table(data["reid"], ReidSpec, "[reid]") if "reid" in data else None,
        dator=_read_table(data["dator"], DatorSpec, "[dator]") if "dator" in data else None,
        fault=fault)
    _check_suite(suite)
    return suite


def _check_suite(suite: Suite) -> None:
    from simgen.config import load_preset

    load_preset(suite.scenes.preset)
    sequences = [f"seq_{i:02d}" for i in range(suite.scenes.sequences)]
    if suite.localize.map_seq not in sequences:
        raise UserError(f"[localize] map_seq: {suite.localize.map_seq!r} is not one of the scenes' "
                        f"sequences ({', '.join(sequences)})")
    if "cross" in suite.localize.protocols and suite.scenes.sequences < 2:
        raise UserError("[localize] protocols: cross needs [scenes] sequences >= 2")
    stray = sorted(set(suite.localize.scenes) - set(suite.scenes.seeds))
    if stray:
        raise UserError(f"[localize] scenes: seed {stray[0]} is not in [scenes] seeds "
                        f"{list(suite.scenes.seeds)}")
    if suite.reid is not None:
        for name in suite.reid.query_sequences:
            if name not in sequences:
                raise UserError(f"[reid] query_sequences: {name!r} is not one of the scenes' "
                                f"sequences ({', '.join(sequences)})")
    if suite.dator is not None and suite.reid is None:
        raise UserError("[dator] trains on the suite's ReID set: add a [reid] section")
    if suite.uses_dator() and suite.dator is None:
        raise UserError("embedder 'dator' needs a [dator] section (what to train)")
    expected = set(suite.expected_figures())
    for figure, _ in suite.tolerance.by_figure:
        if figure not in expected:
            raise UserError(f"[tolerance.figures] {figure!r} is not a figure of this suite")


def available_suites() -> list[str]:
    return sorted(p.stem for p in SUITE_DIR.glob("*.toml"))


def load_suite(name_or_path: str) -> Suite:
    """A suite by name (eval/suites/NAME.toml) or by path to a .toml file."""
    data, path = read_named_toml(name_or_path, SUITE_DIR, "suite")
    try:
        return parse_suite(data, path.stem)
    except UserError as exc:
        raise UserError(f"suite {path.stem!r} ({path}): {exc}") from None


# ============================================================================ figure files


@dataclass(frozen=True)
class FigureFile:
    """A baseline file, or the figures part of a results.json."""

    suite: str
    figures: dict[str, float | None]
    suite_digest: str | None = None
    simgen_version: str | None = None


def round_figure(value: float | None) -> float | None:
    if value is None:
        return None
    if not math.isfinite(value):
        raise ValueError(f"figure value {value} is not finite")
    return round(float(value), FIGURE_DIGITS) + 0.0  # + 0.0 turns -0.0 into 0.0


def read_figure_file(path: Path, suite_name: str, what: str = "baseline") -> FigureFile:
    """Read and validate a figures file; a malformed one is a one-line UserError."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        raise UserError(f"{what} file does not exist: {path}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise UserError(f"malformed {what} {path}: not JSON ({exc})") from None
    if not isinstance(doc, dict):
        raise UserError(f"malformed {what} {path}: expected a JSON object")
    figures = doc.get("figures")
    if not isinstance(figures, dict):
        raise UserError(f"malformed {what} {path}: no \"figures\" object")
    for name, value in figures.items():
        if value is not None and (isinstance(value, bool) or not isinstance(value, int | float)):
            raise UserError(f"malformed {what} {path}: figure {name!r} = {value!r} is not a number")
        try:
            metric_of(name)
        except UserError as exc:
            raise UserError(f"malformed {what} {path}: {exc}") from None
    suite = doc.get("suite")
    if not isinstance(suite, str):
        raise UserError(f"malformed {what} {path}: no \"suite\" name")
    if suite != suite_name:
        raise UserError(f"{what} {path} is for suite {suite!r}, not {suite_name!r}")
    return FigureFile(suite=suite, figures={k: None if v is None else float(v)
                                            for k, v in figures.items()},
                      suite_digest=doc.get("suite_digest"),
                      simgen_version=doc.get("simgen_version"))


def environment() -> dict:
    """Where figures were measured: interpreter, platform and package versions (no dates)."""
    from importlib import metadata

    versions = {}
    for name in ENV_PACKAGES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = None
    return {"python": platform.python_version(), "system": platform.system(),
            "machine": platform.machine(), "packages": versions}


def baseline_document(suite: Suite, figures: Figures) -> dict:
    from simgen import __version__

    return {"suite": suite.name, "suite_digest": suite.digest(), "simgen_version": __version__,
            "environment": environment(),
            "figures": {name: round_figure(figures[name]) for name in sorted(figures)}}


def write_json(path: Path, doc: dict) -> None:
    """Sorted keys, two-space indent, trailing newline; written to a temporary name first."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    tmp.write_text(json.dumps(doc, indent=2, sort_keys=True) + "\n")
    tmp.replace(path)


# ============================================================================ comparison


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
    the worst possible value: losing a value is a regression, gaining one an improvement."""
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


def compare(baseline: Figures, current: Figures, tolerances: Tolerances
            ) -> tuple[FigureComparison, ...]:
    """One comparison per figure in either mapping, sorted by figure name."""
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


def _fmt_value(value: float | None, metric: str, signed: bool = False) -> str:
    if value is None:
        return "-"
    digits = METRIC_DIGITS[metric]
    return f"{value:+.{digits}f}" if signed else f"{value:.{digits}f}"


def comparison_rows(rows: tuple[FigureComparison, ...]) -> list[list[str]]:
    out = []
    for r in rows:
        metric = metric_of(r.figure)
        base = ("(none)" if r.status == NEW else _fmt_value(r.baseline, metric))
        cur = ("(not produced)" if r.status == MISSING else _fmt_value(r.current, metric))
        status = r.status.upper() if r.status != OK else "ok"
        out.append([r.figure, base, cur, _fmt_value(r.delta, metric, signed=True),
                    f"{r.tolerance:.{METRIC_DIGITS[metric]}f}", r.better, status])
    return out


COMPARISON_HEADER = ["figure", "baseline", "current", "delta", "tolerance", "better", "status"]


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


# ============================================================================ stages and cache


def _jsonable(obj: object) -> object:
    if dataclasses.is_dataclass(obj):
        return {f.name: _jsonable(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, tuple | list):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, Path):
        return str(obj)
    return obj


def _hash(data: object) -> str:
    return hashlib.sha256(json.dumps(data, sort_keys=True, default=str).encode()).hexdigest()


def code_fingerprint(*parts: str) -> str:
    """Hash of the source files under the given repository folders, so that a cached stage is
    redone when the code that produced it changes. bench.py and the suite files are left out:
    what they pass to a stage is part of the stage's configuration already."""
    digest = hashlib.sha256()
    for part in parts:
        for path in sorted((REPO_ROOT / part).rglob("*")):
            if path.suffix not in (".py", ".toml") or path == Path(__file__).resolve() or \
                    SUITE_DIR in path.parents:
                continue
            digest.update(str(path.relative_to(REPO_ROOT)).encode())
            digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


@dataclass(frozen=True)
class StageRecord:
    name: str
    folder: Path
    cached: bool
    seconds: float


class StageCache:
    """Stage folders under cache/, named NAME-KEY. A folder counts only with its marker, written
    after the stage finished; folders of the same NAME with another key are removed."""

    def __init__(self, root: Path, log: Callable[[str], None]):
        self.root = Path(root)
        self.log = log
        self.records: list[StageRecord] = []

    def run(self, name: str, config: dict, code: str, make: Callable[[Path], None]) -> Path:
        from simgen import __version__

        key = _hash({"config": config, "code": code, "version": __version__})[:12]
        folder = self.root / f"{name}-{key}"
        marker = folder / STAGE_MARKER
        for stale in self.root.glob(f"{name}-*"):
            if stale != folder and stale.name[len(name) + 1:].isalnum():
                shutil.rmtree(stale, ignore_errors=True)
        started = time.perf_counter()
        if marker.is_file() and json.loads(marker.read_text()).get("key") == key:
            self.log(f"{name}: cached ({folder})")
            self.records.append(StageRecord(name, folder, True, 0.0))
            return folder
        if folder.exists():
            shutil.rmtree(folder)
        self.log(f"{name}: running")
        make(folder)
        folder.mkdir(parents=True, exist_ok=True)
        write_json(marker, {"key": key, "config": config, "code": code})
        seconds = time.perf_counter() - started
        self.log(f"{name}: done in {seconds:.1f} s")
        self.records.append(StageRecord(name, folder, False, seconds))
        return folder


def build_scene(spec: SceneSpec, seed: int, folder: Path, progress: bool, log) -> None:
    from simgen.build import build
    from simgen.config import BuildOptions, load_preset, parse_size

    preset = load_preset(spec.preset)
    width, height = parse_size(spec.size)
    workers = spec.workers or min(spec.sequences, os.cpu_count() or 1)
    options = BuildOptions(rooms=preset.rooms if spec.rooms is None else spec.rooms, seed=seed,
                           sequences=spec.sequences, frames=spec.frames, width=width,
                           height=height, workers=workers)
    build(preset, options, folder, resume=False, overwrite=True, progress=progress, log=log)


def scene_stage_config(spec: SceneSpec, seed: int) -> dict:
    from simgen.config import load_preset, to_dict

    config = {k: v for k, v in _jsonable(spec).items() if k not in ("seeds", "workers")}
    return {**config, "seed": seed, "preset_resolved": to_dict(load_preset(spec.preset))}


def faulted_view(scene: Path, fault: Fault, folder: Path) -> Path:
    """A scene folder whose files are links to `scene`, except each sequence's camera.json,
    rewritten with the fault (fx * fx_scale)."""
    folder.mkdir(parents=True, exist_ok=True)
    for item in sorted(scene.iterdir()):
        target = folder / item.name
        if item.is_dir() and item.name.startswith("seq_"):
            target.mkdir()
            for sub in sorted(item.iterdir()):
                if sub.name == "camera.json":
                    camera = json.loads(sub.read_text())
                    camera["fx"] = camera["fx"] * fault.fx_scale
                    (target / sub.name).write_text(json.dumps(camera, indent=2) + "\n")
                else:
                    (target / sub.name).symlink_to(sub.resolve())
        else:
            target.symlink_to(item.resolve())
    return folder


def localize_scene(dataset: Path, spec: LocalizeSpec, embedder_specs: list[str], out: Path,
                   progress: bool) -> dict:
    """`simgen localize` on one scene through its Python entry point; returns its results.json."""
    from eval.localize_cmd import add_localize_arguments, run_localize

    parser = argparse.ArgumentParser()
    add_localize_arguments(parser)
    args = parser.parse_args([str(dataset)])  # the command's defaults for anything not set here
    protocol = "both" if set(spec.protocols) == set(PROTOCOLS) else spec.protocols[0]
    for key, value in {"embedder": embedder_specs, "protocol": protocol, "map_seq": spec.map_seq,
                       "map_every": spec.map_every, "map_offset": spec.map_offset,
                       "query_every": spec.query_every, "query_offset": spec.query_offset,
                       "max_queries": spec.max_queries, "noise": spec.noise,
                       "min_pixels": spec.min_pixels, "k_best": spec.k_best,
                       "top_m": spec.top_m, "seed": spec.seed, "out": out, "overwrite": True,
                       "quiet": not progress}.items():
        setattr(args, key, value)
    sink = contextlib.nullcontext() if progress else contextlib.redirect_stdout(io.StringIO())
    with sink:
        run_localize(args)
    return json.loads((out / "results.json").read_text())


def localize_stage(scene: Path, spec: LocalizeSpec, fault: Fault, checkpoint: Path | None,
                   folder: Path, progress: bool) -> dict:
    """Localize in one scene (through a faulted view when the suite has a fault); returns the
    results.json of `simgen localize` with the embedder names of the suite."""
    dataset = faulted_view(scene, fault, folder / "faulted_scene") if fault.active else scene
    specs = {name: (f"dator:{checkpoint}" if name == "dator" else name)
             for name in spec.embedders}
    if "dator" in specs and checkpoint is None:
        raise UserError("embedder 'dator' needs a trained checkpoint")
    return suite_embedder_names(localize_scene(dataset, spec, list(specs.values()), folder,
                                               progress))


def suite_embedder_names(results: dict) -> dict:
    """results.json with the embedder spec 'dator:PATH' replaced by the suite's name 'dator'
    (PATH depends on where the output folder is, which the figures must not)."""
    def fix(row: dict) -> dict:
        name = "dator" if row["embedder"].startswith("dator:") else row["embedder"]
        return {**row, "embedder": name}

    return {**results, "summaries": [fix(s) for s in results["summaries"]],
            "queries": [fix(q) for q in results["queries"]]}


def localize_figures(query_records: list[dict], spec: LocalizeSpec) -> dict[str, float | None]:
    """Success rate and median TE / RE per protocol x embedder, over the queries of all scenes."""
    from eval.pose_metrics import summarize

    figures: dict[str, float | None] = {}
    for protocol in spec.protocols:
        for embedder in spec.embedders:
            rows = [q for q in query_records
                    if q["protocol"] == protocol and q["embedder"] == embedder]
            if not rows:
                continue  # not produced: the comparison reports it as missing
            s = summarize(rows)
            prefix = f"localize.{protocol}.{embedder}"
            figures[f"{prefix}.success_rate"] = s["success_rate"]
            figures[f"{prefix}.median_te"] = s["te_median"]
            figures[f"{prefix}.median_re"] = s["re_median"]
    return figures


def reid_figures(reid_root: Path, embedders: tuple[str, ...], checkpoint: Path | None
                 ) -> tuple[dict[str, float | None], list[dict]]:
    """mAP per embedder on the ReID set's query vs gallery (Market-1501 protocol), and rows
    (embedder, mAP, rank-1) for the report."""
    from eval.reid_table import DATOR_ROWS, baseline_rows, dator_rows

    figures, rows = {}, []
    for name in embedders:
        if name == "dator":
            if checkpoint is None:
                raise UserError("ReID figure of 'dator' needs a trained checkpoint")
            row = next(r for r in dator_rows(reid_root, checkpoint)[0]
                       if r.method == DATOR_ROWS["full"])
        else:
            (row,) = baseline_rows(reid_root, [name])
        figures[f"reid.{name}.mAP"] = row.map_pct
        rows.append({"embedder": name, "mAP": row.map_pct, "rank1": row.rank1_pct,
                     "note": row.note})
    return figures, rows


@dataclass(frozen=True)
class SuiteRun:
    figures: dict[str, float | None]
    localize: dict[int, dict]  # seed -> results.json of `simgen localize` (suite embedder names)
    reid: list[dict]
    stages: list[StageRecord]
    seconds: float


def run_suite(suite: Suite, cache_root: Path, *, progress: bool = True,
              log: Callable[[str], None] = print) -> SuiteRun:
    """Run every stage of the suite (reusing cached ones) and collect its figures."""
    started = time.perf_counter()
    cache = StageCache(cache_root, log)
    simgen_code = code_fingerprint("simgen", "scenes")
    scenes, scene_configs = {}, {}
    for seed in suite.scenes.seeds:
        config = scene_stage_config(suite.scenes, seed)
        scene_configs[seed] = config
        scenes[seed] = cache.run(
            f"scene-s{seed}", config, simgen_code,
            lambda folder, seed=seed: build_scene(suite.scenes, seed, folder, progress, log))

    reid_root = checkpoint = dator_config = None
    if suite.reid is not None:
        reid_config = {"scenes": [scene_configs[s] for s in suite.scenes.seeds],
                       "export": _jsonable(suite.reid.export_config()), "seed": suite.reid.seed}

        def export(folder: Path) -> None:
            from simgen.reid_export import export_reid, format_summary

            summary = export_reid([scenes[s] for s in suite.scenes.seeds], folder,
                                  suite.reid.export_config(), seed=suite.reid.seed,
                                  overwrite=True, progress=progress)
            log(format_summary(summary))

        reid_root = cache.run("reid", reid_config, simgen_code, export)
        if suite.dator is not None:
            dator_config = {"reid": reid_config, "dator": _jsonable(suite.dator)}
            folder = cache.run("dator", dator_config, code_fingerprint("dator", "simgen"),
                               lambda folder: train_dator(suite.dator, reid_root, folder, progress))
            checkpoint = folder / "last.pt"

    if suite.uses_dator() and suite.dator.threads is not None:
        import torch

        # Inference with the thread count of training, also when training came from the cache:
        # a different count changes the embeddings' last bits, and with them, rarely, a figure.
        torch.set_num_threads(suite.dator.threads)
    figures: dict[str, float | None] = {}
    localize_results = {}
    eval_code = code_fingerprint("eval", "dator", "simgen")
    for seed in suite.localized_seeds():
        config = {"scene": scene_configs[seed], "localize": _jsonable(suite.localize),
                  "fault": str(suite.fault),
                  "dator": None if checkpoint is None else dator_config}
        folder = cache.run(
            f"localize-s{seed}", config, eval_code,
            lambda folder, seed=seed: localize_stage(scenes[seed], suite.localize, suite.fault,
                                                     checkpoint, folder, progress))
        localize_results[seed] = suite_embedder_names(
            json.loads((folder / "results.json").read_text()))
    queries = [q for seed in suite.localized_seeds() for q in localize_results[seed]["queries"]]
    figures.update(localize_figures(queries, suite.localize))

    reid_rows: list[dict] = []
    if suite.reid is not None and suite.reid.evaluate:
        log("reid-eval: running")
        eval_started = time.perf_counter()
        reid_fig, reid_rows = reid_figures(reid_root, suite.reid.evaluate, checkpoint)
        figures.update(reid_fig)
        cache.records.append(StageRecord("reid-eval", reid_root, False,
                                         time.perf_counter() - eval_started))
        log(f"reid-eval: done in {cache.records[-1].seconds:.1f} s")
    rounded = {name: round_figure(value) for name, value in sorted(figures.items())}
    return SuiteRun(rounded, localize_results, reid_rows, list(cache.records),
                    time.perf_counter() - started)


def train_dator(spec: DatorSpec, reid_root: Path, folder: Path, progress: bool) -> None:
    from dator.train import train

    # eval_every=0: no model selection on the test split; the figures use last.pt.
    summary = train(reid_root, spec.config, folder, epochs=spec.epochs, max_steps=spec.max_steps,
                    eval_every=0, overwrite=True, seed=spec.seed, progress=progress,
                    threads=spec.threads)
    write_json(folder / "train_summary.json",
               {k: summary[k] for k in ("config", "epochs_done", "global_step", "images_per_s")})


# ============================================================================ report


def success_plot(figures: Figures, baseline: Figures, spec: LocalizeSpec, path: Path) -> None:
    """Bar chart: success rate per embedder, one bar per protocol, baseline values as ticks."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, ax = plt.subplots(figsize=(max(4.0, 1.6 * len(spec.embedders) + 1), 3.5))
    width = 0.8 / len(spec.protocols)
    x = np.arange(len(spec.embedders))
    for i, protocol in enumerate(spec.protocols):
        names = [f"localize.{protocol}.{e}.success_rate" for e in spec.embedders]
        values = [figures.get(n) or 0.0 for n in names]
        offset = x - 0.4 + width * (i + 0.5)
        ax.bar(offset, values, width, label=protocol)
        marks = [(o, baseline[n]) for o, n in zip(offset, names, strict=True)
                 if baseline.get(n) is not None]
        if marks:
            ax.scatter(*zip(*marks, strict=True), marker="_", s=400, color="k", zorder=3,
                       label="baseline" if i == 0 else None)
    ax.set_xticks(x, spec.embedders)
    ax.set_ylabel("success rate (%)")
    ax.set_ylim(0, 105)
    ax.grid(True, axis="y", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    tmp = path.with_name(path.stem + ".tmp.png")
    fig.savefig(tmp, dpi=100)
    plt.close(fig)
    tmp.replace(path)


def report_markdown(suite: Suite, run: SuiteRun, rows: tuple[FigureComparison, ...],
                    baseline_path: Path, baseline: FigureFile | None) -> str:
    from eval.localize_cmd import markdown_table

    lines = [f"# simgen bench: suite `{suite.name}`", ""]
    if suite.description:
        lines += [suite.description, ""]
    lines += [f"**{verdict(rows)}**", ""]
    if baseline is None:
        lines += [f"No baseline yet ({baseline_path}): every figure is new.", ""]
    else:
        lines += [f"Baseline: `{baseline_path}` (simgen {baseline.simgen_version})."]
        if baseline.suite_digest != suite.digest():
            lines += ["The baseline was made with another definition of this suite: "
                      "differences may come from the definition, not from the code."]
        lines += [""]
    if suite.fault.active:
        lines += [f"Deliberate fault injected: `{suite.fault}`.", ""]
    lines += ["## Figures", "", format_markdown_table(COMPARISON_HEADER, comparison_rows(rows)),
              "Tolerances are absolute; a move beyond one in the good direction is an improvement, "
              "in the bad direction a regression.", "",
              "![success rate](success.png)", "", "![error CDF](cdf.png)", ""]
    for seed, results in run.localize.items():
        lines += [f"## Localization, scene seed {seed}", "", markdown_table(results["summaries"])]
    if run.reid:
        lines += ["## ReID (query vs gallery, Market-1501 protocol)", "",
                  "| embedder | mAP (%) | rank-1 (%) | note |", "|---|---:|---:|---|"]
        lines += [f"| {r['embedder']} | {_fmt_value(r['mAP'], 'mAP')} | "
                  f"{_fmt_value(r['rank1'], 'mAP')} | {r['note']} |" for r in run.reid]
        lines += [""]
    lines += ["## Stages", "", "| stage | cached | seconds | folder |", "|---|---|---:|---|"]
    lines += [f"| {s.name} | {'yes' if s.cached else 'no'} | {s.seconds:.1f} | `{s.folder}` |"
              for s in run.stages]
    lines += ["", f"Total: {run.seconds:.1f} s.", "", "## Environment", "", "```",
              json.dumps(environment(), indent=2, sort_keys=True), "```", ""]
    return "\n".join(lines)


def write_outputs(out: Path, suite: Suite, run: SuiteRun, rows: tuple[FigureComparison, ...],
                  baseline_path: Path, baseline: FigureFile | None) -> None:
    from eval.pose_metrics import plot_error_cdf

    out.mkdir(parents=True, exist_ok=True)
    series = {}
    for protocol in suite.localize.protocols:
        for embedder in suite.localize.embedders:
            series[f"{embedder} / {protocol}"] = [
                q for results in run.localize.values() for q in results["queries"]
                if q["protocol"] == protocol and q["embedder"] == embedder]
    plot_error_cdf(series, out / "cdf.png")
    success_plot(run.figures, baseline.figures if baseline else {}, suite.localize,
                 out / "success.png")
    doc = {**baseline_document(suite, run.figures),
           "verdict": verdict(rows),
           "comparison": [{**_jsonable(r), "delta": r.delta} for r in rows],
           "suite_definition": _jsonable(suite),
           "localize_summaries": {str(seed): r["summaries"] for seed, r in run.localize.items()},
           "reid": run.reid,
           "stages": [{**_jsonable(s), "seconds": round(s.seconds, 2)} for s in run.stages],
           "seconds": round(run.seconds, 2)}
    write_json(out / "results.json", doc)
    text = report_markdown(suite, run, rows, baseline_path, baseline)
    tmp = out / ".report.md.tmp"
    tmp.write_text(text)
    tmp.replace(out / "report.md")


# ============================================================================ command line


def add_bench_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--suite", default="ci",
                   help=f"suite name in eval/suites/ ({', '.join(available_suites())}) or a "
                        "path to a .toml file (default ci)")
    p.add_argument("--out", type=Path, default=None,
                   help="output folder: report, plots, results.json, cache/ "
                        "(default out/bench/SUITE)")
    p.add_argument("--baseline", type=Path, default=None,
                   help="baseline file (default eval/baselines/SUITE.json)")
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


def run_bench(args: argparse.Namespace) -> int:
    """0: every figure within tolerance (or improved, or new); 1: a regression or a missing
    figure; bad input raises UserError before anything is written."""
    suite = load_suite(args.suite)
    log = _log(suite.name)
    baseline_path = Path(args.baseline or BASELINE_DIR / f"{suite.name}.json")
    baseline = _read_baseline(baseline_path, suite, args.update_baseline, log)
    base_figures = baseline.figures if baseline else {}

    if args.results is not None:
        current = read_figure_file(args.results, suite.name, what="results").figures
        rows = compare(base_figures, current, suite.tolerance)
    else:
        out = Path(args.out or Path("out") / "bench" / suite.name)
        # A folder holding only cache/ is an interrupted run: carry on. Anything else is kept
        # unless asked.
        held = sorted(p.name for p in out.iterdir() if p.name != "cache") if out.is_dir() else []
        if (held or out.is_file()) and not (args.overwrite or args.fresh):
            raise UserError(f"{out} already exists and holds {held[0] if held else 'a file'} "
                            "(use --overwrite to replace the report, reusing cached stages, or "
                            "--fresh to redo everything)")
        if args.fresh and (out / "cache").exists():
            shutil.rmtree(out / "cache")
        log(f"{suite.description or 'suite ' + suite.name} -> {out}")
        run = run_suite(suite, out / "cache", progress=not args.quiet, log=log)
        current = run.figures
        rows = compare(base_figures, current, suite.tolerance)
        write_outputs(out, suite, run, rows, baseline_path, baseline)
        log(f"finished in {run.seconds:.1f} s; report {out / 'report.md'}")

    if baseline is not None and baseline.suite_digest not in (None, suite.digest()):
        print(f"note: {baseline_path} was made with another definition of suite {suite.name!r}",
              file=sys.stderr)
    print(format_text_table(COMPARISON_HEADER, comparison_rows(rows)), end="")
    print(verdict(rows))
    if args.update_baseline:
        write_json(baseline_path, baseline_document(suite, current))
        print(f"wrote baseline {baseline_path} ({len(current)} figures)")
        return 0
    if any(r.status == IMPROVEMENT for r in rows):
        print("improvements beyond tolerance: after checking them, record them with "
              "--update-baseline")
    return 1 if any(r.failing for r in rows) else 0
