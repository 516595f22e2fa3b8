"""Suite definitions: the TOML files in eval/suites/ as typed, validated dataclasses.

A suite has [scenes] (SceneSpec), optionally [reid] (ReidSpec: simgen.reid_export's
ReidExportConfig plus the embedders whose mAP is a figure) and [dator] (DatorSpec), [localize]
(eval.localize_cmd.LocalizeOptions, the options of `simgen localize`, plus `scenes`: the seeds
to localize in), [tolerance] and an optional `fault`. Every problem is a one-line UserError
naming the section and key.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path

from eval.bench.figures import LOCALIZE_METRICS, METRICS, digest_of, jsonable, metric_of
from eval.localize_cmd import LocalizeOptions, OptionError
from simgen.config import read_named_toml
from simgen.errors import UserError
from simgen.reid_export import ReidExportConfig

SUITE_DIR = Path(__file__).resolve().parent.parent / "suites"
SECTIONS = ("description", "scenes", "reid", "dator", "localize", "tolerance", "fault")
MAX_SEEDS = 64
MAX_SEQUENCES = 16
MAX_FRAMES = 100_000
MAX_TOLERANCE = 1e6


def _check_int(where: str, value: int | None, low: int, high: int) -> None:
    if value is not None and not low <= value <= high:
        raise UserError(f"{where}: {value} must be in {low}..{high}")


def reid_embedders() -> tuple[str, ...]:
    """Embedders with a ReID figure: every registered one that does not read ground truth."""
    from eval.embedders import registered_embedders

    return tuple(e.name for e in registered_embedders() if not e.ground_truth)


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
        if len(self.seeds) > MAX_SEEDS:
            raise UserError(f"[scenes] seeds: {len(self.seeds)} seeds, at most {MAX_SEEDS}")
        if len(set(self.seeds)) != len(self.seeds):
            raise UserError(f"[scenes] seeds: {list(self.seeds)} has duplicates")
        for seed in self.seeds:
            _check_int("[scenes] seeds", seed, 0, 2**32 - 1)
        _check_int("[scenes] rooms", self.rooms, 1, MAX_ROOMS)
        _check_int("[scenes] sequences", self.sequences, 1, MAX_SEQUENCES)
        _check_int("[scenes] frames", self.frames, 2, MAX_FRAMES)
        _check_int("[scenes] workers", self.workers, 1, 256)
        try:
            parse_size(self.size)
        except UserError as exc:
            raise UserError(f"[scenes] size: {exc}") from None


@dataclass(frozen=True)
class ReidSpec:
    """The ReID export (its options and defaults are simgen.reid_export.ReidExportConfig's) and
    the embedders whose mAP is a figure."""

    export: ReidExportConfig = field(default_factory=ReidExportConfig)
    seed: int = 0
    evaluate: tuple[str, ...] = ("colorhist", "dator")

    def __post_init__(self) -> None:
        _check_int("[reid] seed", self.seed, 0, 2**32 - 1)
        known = reid_embedders()
        for name in self.evaluate:
            if name not in known:
                raise UserError(f"[reid] evaluate: unknown embedder {name!r} "
                                f"(known: {', '.join(known)})")
        if len(set(self.evaluate)) != len(self.evaluate):
            raise UserError(f"[reid] evaluate: {list(self.evaluate)} has duplicates")


@dataclass(frozen=True)
class DatorSpec:
    """DATOR training on the suite's ReID set; the last checkpoint is the embedder `dator`.
    The config name is checked against dator's configs by the stages (eval.bench.stages)."""

    config: str = "tiny"
    epochs: int | None = None  # None: the config's (the LR schedule spans it)
    max_steps: int | None = None  # stop after this many optimiser steps
    seed: int = 0
    threads: int | None = 1  # torch CPU threads; results are bit-reproducible per thread count

    def __post_init__(self) -> None:
        _check_int("[dator] epochs", self.epochs, 1, 10_000)
        _check_int("[dator] max_steps", self.max_steps, 1, 10**8)
        _check_int("[dator] threads", self.threads, 1, 256)
        _check_int("[dator] seed", self.seed, 0, 2**32 - 1)


@dataclass(frozen=True)
class Tolerances:
    """Absolute tolerance per metric, optionally overridden for single figures."""

    by_metric: tuple[tuple[str, float], ...]
    by_figure: tuple[tuple[str, float], ...] = ()

    def __post_init__(self) -> None:
        given = dict(self.by_metric)
        unknown = sorted(set(given) - set(METRICS))
        if unknown:
            raise UserError(f"[tolerance] unknown metric {unknown[0]!r} "
                            f"(known: {', '.join(METRICS)})")
        for metric in METRICS:
            if metric not in given:
                raise UserError(f"[tolerance] missing {metric!r} (needed: {', '.join(METRICS)})")
        for name, value in (*self.by_metric, *self.by_figure):
            if not (isinstance(value, int | float) and not isinstance(value, bool)
                    and math.isfinite(value) and 0 <= value <= MAX_TOLERANCE):
                raise UserError(f"[tolerance] {name}: {value!r} must be a finite number in "
                                f"[0, {MAX_TOLERANCE:g}]")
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
        if not (math.isfinite(fault.fx_scale) and 0 < fault.fx_scale <= 100):
            raise UserError(f"fault: fx_scale = {fault.fx_scale} must be in (0, 100]")
        return fault

    def __str__(self) -> str:
        return ",".join(f"{f.name}={getattr(self, f.name)}" for f in dataclasses.fields(self)
                        if getattr(self, f.name) != f.default)


@dataclass(frozen=True)
class Suite:
    name: str
    scenes: SceneSpec
    localize: LocalizeOptions  # embedder names; `dator` is the checkpoint the suite trains
    tolerance: Tolerances
    localize_scenes: tuple[int, ...] = ()  # seeds of the scenes to localize in; () = every one
    reid: ReidSpec | None = None
    dator: DatorSpec | None = None
    description: str = ""
    fault: Fault = field(default_factory=Fault)

    def uses_dator(self) -> bool:
        return "dator" in self.localize.embedders or (
            self.reid is not None and "dator" in self.reid.evaluate)

    def localized_seeds(self) -> tuple[int, ...]:
        return self.localize_scenes or self.scenes.seeds

    def expected_figures(self) -> tuple[str, ...]:
        names = [f"localize.{protocol}.{embedder}.{metric}" for protocol in self.localize.protocols
                 for embedder in self.localize.embedders for metric in LOCALIZE_METRICS]
        if self.reid is not None:
            names += [f"reid.{embedder}.mAP" for embedder in self.reid.evaluate]
        return tuple(sorted(names))

    def digest(self) -> str:
        """Short hash of what determines the figures (not the name, description or tolerances)."""
        data = {k: v for k, v in jsonable(self).items()
                if k not in ("name", "description", "tolerance")}
        return digest_of(data)[:16]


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
        if not math.isfinite(value):
            raise UserError(f"{where}: {value} is not a finite number")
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


def _table_values(data: object, cls: type, where: str, extra: dict[str, str] | None = None
                  ) -> dict:
    """The keys of a TOML table, coerced to the annotations of cls's fields (plus `extra`
    name -> annotation); an unknown key or a value of the wrong type is a UserError."""
    if not isinstance(data, dict):
        raise UserError(f"{where}: expected a table, got {data!r}")
    annotations = {f.name: str(f.type) for f in dataclasses.fields(cls)}
    annotations.update(extra or {})
    unknown = sorted(set(data) - set(annotations))
    if unknown:
        raise UserError(f"{where}: unknown key {unknown[0]!r} (known: {', '.join(annotations)})")
    return {name: _coerce(value, annotations[name], f"{where}.{name}")
            for name, value in data.items()}


def _read_table(data: object, cls: type, where: str):
    return cls(**_table_values(data, cls, where))


def _read_reid(data: object) -> ReidSpec:
    """[reid]: ReidExportConfig's keys plus seed and evaluate."""
    own = {"seed": "int", "evaluate": "tuple[str,...]"}
    values = _table_values(data, ReidExportConfig, "[reid]", own)
    spec_values = {k: values.pop(k) for k in own if k in values}
    try:
        export = ReidExportConfig(**values)
    except UserError as exc:
        raise UserError(f"[reid] {exc}") from None
    return ReidSpec(export=export, **spec_values)


def _read_localize(data: object) -> tuple[LocalizeOptions, tuple[int, ...]]:
    """[localize]: LocalizeOptions' keys (embedders by name) plus scenes."""
    values = _table_values(data, LocalizeOptions, "[localize]", {"scenes": "tuple[int,...]"})
    scenes = values.pop("scenes", ())
    for name in values.get("embedders", ()):
        if ":" in name:
            raise UserError(f"[localize] embedders: {name!r}: a suite names embedders without "
                            "arguments ('dator' is the checkpoint the suite trains)")
    try:
        return LocalizeOptions(**values), scenes
    except OptionError as exc:
        raise UserError(f"[localize] {exc.field}: {exc.detail}") from None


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
    unknown = sorted(set(data) - set(SECTIONS))
    if unknown:
        raise UserError(f"unknown key {unknown[0]!r} (known: {', '.join(sorted(SECTIONS))})")
    for required in ("scenes", "localize", "tolerance"):
        if required not in data:
            raise UserError(f"missing section [{required}]")
    description = _coerce(data.get("description", ""), "str", "description")
    fault = Fault.parse(_coerce(data.get("fault", ""), "str", "fault"))
    localize, localize_scenes = _read_localize(data["localize"])
    suite = Suite(
        name=name, description=description,
        scenes=_read_table(data["scenes"], SceneSpec, "[scenes]"),
        localize=localize, localize_scenes=localize_scenes,
        tolerance=_read_tolerances(data["tolerance"]),
        reid=_read_reid(data["reid"]) if "reid" in data else None,
        dator=_read_table(data["dator"], DatorSpec, "[dator]") if "dator" in data else None,
        fault=fault)
    check_suite(suite)
    return suite


def check_suite(suite: Suite) -> None:
    """What no single section can check: names that refer to other sections."""
    from simgen.config import load_preset

    load_preset(suite.scenes.preset)
    sequences = [f"seq_{i:02d}" for i in range(suite.scenes.sequences)]
    for key in ("map_seq", "query_seq"):
        value = getattr(suite.localize, key)
        if value is not None and value not in sequences:
            raise UserError(f"[localize] {key}: {value!r} is not one of the scenes' "
                            f"sequences ({', '.join(sequences)})")
    if "cross" in suite.localize.protocols and suite.scenes.sequences < 2:
        raise UserError("[localize] protocols: cross needs [scenes] sequences >= 2")
    stray = sorted(set(suite.localize_scenes) - set(suite.scenes.seeds))
    if stray:
        raise UserError(f"[localize] scenes: seed {stray[0]} is not in [scenes] seeds "
                        f"{list(suite.scenes.seeds)}")
    if suite.reid is not None:
        for name in suite.reid.export.query_sequences:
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


def read_suite(name_or_path: str) -> Suite:
    """A suite by name (eval/suites/NAME.toml) or by path to a .toml file."""
    data, path = read_named_toml(name_or_path, SUITE_DIR, "suite")
    try:
        return parse_suite(data, path.stem)
    except UserError as exc:
        raise UserError(f"suite {path.stem!r} ({path}): {exc}") from None

