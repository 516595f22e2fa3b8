"""Suite definitions: the TOML files in eval/suites/ as typed, validated dataclasses.

A suite has [scenes] (SceneSpec), optionally [[families]] (FamilySpec: the same scenes through
another sensor model, figures `family.<name>.<figure>`) and [[heldout]] (HeldoutSpec: scenes
never trained on, figures `heldout.<name>.reid.<embedder>.mAP`), [reid] (ReidSpec: simgen.export.reid's
ReidExportConfig plus the export seed and the embedders whose mAP is a figure) and [dator]
(DatorSpec), [localize] (SuiteLocalize: simgen_eval.localize_cmd.LocalizeOptions, the options of
`simgen localize`, plus `scenes`, the seeds to localize in), [tolerance] and an optional `fault`.
The option tables are loaded by simgen.options; every problem is a one-line UserError naming the
key (`localize.query_every: 0 is outside [1, 1000000]`).
"""

from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

from simgen.config import RandomiseConfig, read_named_toml
from simgen.errors import UserError
from simgen.export.reid import ReidExportConfig
from simgen.options import OptionError, load_options, option
from simgen_dator.config import DEFAULT_CONFIG, DEFAULT_SEED, train_option
from simgen_eval.localize_cmd import SEED_RANGE, LocalizeOptions
from simgen_eval.regression.figures import LOCALIZE_METRICS, METRICS, digest_of, jsonable, metric_of

SUITE_DIR = Path(__file__).resolve().parent.parent / "suites"
SECTIONS = ("description", "scenes", "families", "heldout", "scaling", "reid", "dator", "localize",
            "tolerance", "fault")
FAMILY_EMBEDDER = "dator-family"  # DATOR trained on a family's own ReID set
SCALING_SCHEDULES = ("steps", "epochs")
SCALING_EMBEDDER = re.compile(r"dator-n(?P<scenes>[1-9][0-9]*)-(?P<schedule>steps|epochs)")


def trained_embedder(name: str) -> bool:
    """Whether `name` is an embedder the suite trains: dator, dator-family, or a point of the
    data-scaling curve (dator-n<N>-<schedule>)."""
    return name in ("dator", FAMILY_EMBEDDER) or SCALING_EMBEDDER.fullmatch(name) is not None
MAX_TOLERANCE = 1e6


def reid_embedders() -> tuple[str, ...]:
    """Embedders with a ReID figure: every registered one, the ground-truth ceilings (oracle,
    class-oracle, ...) too, so that a suite's figures can stand beside what the labels allow."""
    from simgen_eval.embedders import registered_embedders

    return tuple(e.name for e in registered_embedders())


def _max_rooms() -> int:
    from simgen.config import MAX_ROOMS

    return MAX_ROOMS


@dataclass(frozen=True)
class SceneSpec:
    """The scenes: one build per seed, all with the same preset and sizes."""

    preset: str = option("default", help="preset name in scenes/ or a path to a .toml file")
    rooms: int | None = option(None, help="1 to simgen.config.MAX_ROOMS; None: the preset's")
    seeds: tuple[int, ...] = option((0,), range=SEED_RANGE, length=(1, 64))
    sequences: int = option(2, range=(1, 16))
    frames: int | None = option(None, range=(2, 100_000),
                                help="saved frames per sequence; None: the whole tour")
    size: str = option("320x240", help="WIDTHxHEIGHT")
    workers: int | None = option(None, range=(1, 256),
                                 help="render processes; not part of the cache key (same output)")
    randomise: RandomiseConfig | None = option(
        None, help="the scenes' [randomise] in place of their preset's (simgen.config."
                   "RandomiseConfig); held-out scenes are built as their preset is")

    def check(self) -> None:
        from simgen.config import parse_size

        if len(set(self.seeds)) != len(self.seeds):
            raise OptionError("seeds", f"{list(self.seeds)} has duplicates")
        if self.rooms is not None and not 1 <= self.rooms <= _max_rooms():
            raise OptionError("rooms", f"{self.rooms} is outside [1, {_max_rooms()}]")
        try:
            parse_size(self.size)
        except UserError as exc:
            raise OptionError("size", str(exc)) from None


def _sensor_names() -> tuple[str, ...]:
    from simgen.sensors import list_sensors

    return list_sensors()


def check_prefix_name(name: str) -> None:
    """A family's or held-out set's name, part of its figures' names and stage folders."""
    if not (name and name[0].isalpha() and name.isascii()
            and all(c.islower() or c.isdigit() or c == "_" for c in name)):
        raise OptionError("name", f"{name!r} is not lower-case letters, digits and _ "
                                  "(starting with a letter)")


@dataclass(frozen=True)
class FamilySpec:
    """A scene family: the suite's scenes (same preset, seeds, sizes, trajectories, lighting) seen
    through another sensor model, with the suite's ReID export and localization run on them and
    their figures named `family.<name>.<figure>` beside the ideal ones. `dator` there is the
    suite's DATOR (trained on the ideal scenes); with `train_dator` a second one is trained the
    same way on the family's own ReID set, embedder `dator-family`."""

    name: str = option(help="figure prefix family.<name>; lower-case letters, digits, _")
    sensor: str = option(choices=_sensor_names, kind="sensor", help="simgen.sensors model")
    train_dator: bool = option(False, help="also train DATOR on the family's ReID set")

    def check(self) -> None:
        check_prefix_name(self.name)

    def prefix(self) -> str:
        return f"family.{self.name}."


@dataclass(frozen=True)
class HeldoutSpec:
    """Held-out scenes: built as the suite's (its size, sequences, frames), of their own seeds,
    preset, rooms and sensor, never trained on. Each is exported as a ReID set of query and
    gallery only (the suite's [reid] options, every identity tested) and the DATOR the suite
    trains is evaluated there beside the baselines and ceilings: figures
    `heldout.<name>.reid.<embedder>.mAP`."""

    name: str = option(help="figure prefix heldout.<name>; lower-case letters, digits, _")
    seeds: tuple[int, ...] = option(range=SEED_RANGE, length=(1, 16))
    preset: str | None = option(None, help="None: the suite's scenes.preset")
    rooms: int | None = option(None, help="None: the suite's scenes.rooms")
    sensor: str | None = option(None, choices=_sensor_names, kind="sensor",
                                help="simgen.sensors model; None: the preset's")
    evaluate: tuple[str, ...] = option(("colorhist", "dator", "class-oracle", "model-oracle",
                                        "appearance-oracle"), choices=reid_embedders,
                                       kind="embedder", length=(1, 16))

    def check(self) -> None:
        check_prefix_name(self.name)
        if len(set(self.seeds)) != len(self.seeds):
            raise OptionError("seeds", f"{list(self.seeds)} has duplicates")
        if len(set(self.evaluate)) != len(self.evaluate):
            raise OptionError("evaluate", f"{list(self.evaluate)} has duplicates")
        if self.rooms is not None and not 1 <= self.rooms <= _max_rooms():
            raise OptionError("rooms", f"{self.rooms} is outside [1, {_max_rooms()}]")

    def prefix(self) -> str:
        return f"heldout.{self.name}."

    def scenes(self, suite_scenes: SceneSpec) -> SceneSpec:
        """The SceneSpec its scenes are built with."""
        return dataclasses.replace(
            suite_scenes, seeds=self.seeds,
            preset=suite_scenes.preset if self.preset is None else self.preset,
            rooms=suite_scenes.rooms if self.rooms is None else self.rooms, randomise=None)


def _scaling_schedules() -> tuple[str, ...]:
    return SCALING_SCHEDULES


@dataclass(frozen=True)
class ScalingSpec:
    """The data-scaling curve: DATOR trained again on the first N of the suite's scenes, for
    each N of `scenes` (all of them is [dator]'s own run), at equal steps ([dator]'s max_steps)
    and at equal epochs (max_steps scaled by the training split's PK batches per epoch), each
    evaluated on every held-out set as the embedder dator-n<N>-<schedule>: figures
    `heldout.<name>.reid.dator-n<N>-<schedule>.mAP`."""

    scenes: tuple[int, ...] = option(range=(1, 1024), length=(1, 16),
                                     help="training-scene counts below the suite's")
    schedules: tuple[str, ...] = option(SCALING_SCHEDULES, choices=_scaling_schedules,
                                        kind="schedule", length=(1, 2))

    def check(self) -> None:
        for key in ("scenes", "schedules"):
            values = getattr(self, key)
            if len(set(values)) != len(values):
                raise OptionError(key, f"{list(values)} has duplicates")

    def embedders(self) -> tuple[str, ...]:
        return tuple(f"dator-n{n}-{schedule}" for n in sorted(self.scenes)
                     for schedule in self.schedules)


@dataclass(frozen=True)
class ReidSpec(ReidExportConfig):
    """The ReID export: simgen.export.reid.ReidExportConfig's options, with its defaults and
    checks, plus the export's seed and the embedders whose mAP is a figure."""

    seed: int = option(0, range=SEED_RANGE)
    evaluate: tuple[str, ...] = option(("colorhist", "dator"), choices=reid_embedders,
                                       kind="embedder", length=(0, 16))

    def check(self) -> None:
        super().check()
        if len(set(self.evaluate)) != len(self.evaluate):
            raise OptionError("evaluate", f"{list(self.evaluate)} has duplicates")

    def export_config(self) -> ReidExportConfig:
        names = [f.name for f in dataclasses.fields(ReidExportConfig)]
        return ReidExportConfig(**{name: getattr(self, name) for name in names})


@dataclass(frozen=True)
class DatorSpec:
    """DATOR training on the suite's ReID set; the last checkpoint is the embedder `dator`.
    The fields are simgen_dator.config.TrainOptions' (`simgen train`'s options: same ranges, config
    names and help), with the suite's own defaults."""

    config: str = train_option("config", DEFAULT_CONFIG)
    epochs: int | None = train_option("epochs")
    max_steps: int | None = train_option("max_steps")
    seed: int = train_option("seed", DEFAULT_SEED)
    threads: int | None = train_option("threads", 1)
    seeds: tuple[int, ...] = option((), range=SEED_RANGE, length=(0, 16),
                                    help="train once per seed (instead of seed): each figure of "
                                         "dator is their mean (simgen_eval.regression.seeds)")

    def check(self) -> None:
        if len(set(self.seeds)) != len(self.seeds):
            raise OptionError("seeds", f"{list(self.seeds)} has duplicates")
        if len(self.seeds) == 1:
            raise OptionError("seeds", f"{list(self.seeds)} is one seed: give it as seed")


@dataclass(frozen=True)
class SuiteLocalize(LocalizeOptions):
    """`simgen localize`'s options, embedders by name (`dator`: the checkpoint the suite
    trains; a plugin's spec, MODULE:FACTORY[:ARG] or an entry point's name, as written), plus
    the seeds of the scenes to localize in (empty: every scene)."""

    scenes: tuple[int, ...] = option((), range=SEED_RANGE, length=(0, 64))

    def check(self) -> None:
        from simgen_eval.embedders import list_embedders, split_spec

        super().check()
        for name in self.embedders:
            if ":" in name and split_spec(name)[0] in list_embedders():
                raise OptionError("embedders", f"{name!r}: a suite names embedders without "
                                               "arguments ('dator' is the checkpoint it trains)")


@dataclass(frozen=True)
class SuiteSections:
    """The option tables of a suite file, loaded in one go by simgen.options."""

    scenes: SceneSpec
    localize: SuiteLocalize
    reid: ReidSpec | None = None
    dator: DatorSpec | None = None
    families: tuple[FamilySpec, ...] = option((), length=(0, 8))
    heldout: tuple[HeldoutSpec, ...] = option((), length=(0, 8))
    scaling: ScalingSpec | None = None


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
    localize: SuiteLocalize
    tolerance: Tolerances
    reid: ReidSpec | None = None
    dator: DatorSpec | None = None
    description: str = ""
    fault: Fault = field(default_factory=Fault)
    families: tuple[FamilySpec, ...] = ()
    heldout: tuple[HeldoutSpec, ...] = ()
    scaling: ScalingSpec | None = None

    def heldout_embedders(self, heldout: HeldoutSpec) -> tuple[str, ...]:
        """What a held-out set evaluates: its own list, then the data-scaling curve's points."""
        return (*heldout.evaluate, *(self.scaling.embedders() if self.scaling else ()))

    def uses_dator(self) -> bool:
        return "dator" in self.localize.embedders or (
            self.reid is not None and "dator" in self.reid.evaluate) or any(
            "dator" in h.evaluate for h in self.heldout)

    def localized_seeds(self) -> tuple[int, ...]:
        return self.localize.scenes or self.scenes.seeds

    def family_embedders(self, family: FamilySpec, names: tuple[str, ...]) -> tuple[str, ...]:
        """`names` (the suite's localize or ReID embedders) as a family runs them: the suite's
        list, plus dator-family where the family trains its own DATOR and the suite uses one."""
        extra = (FAMILY_EMBEDDER,) if family.train_dator and "dator" in names else ()
        return (*names, *extra)

    def expected_figures(self) -> tuple[str, ...]:
        def figures(prefix: str, localize: tuple[str, ...], reid: tuple[str, ...]) -> list[str]:
            out = [f"{prefix}localize.{protocol}.{embedder}.{metric}"
                   for protocol in self.localize.protocols for embedder in localize
                   for metric in LOCALIZE_METRICS]
            return out + [f"{prefix}reid.{embedder}.mAP" for embedder in reid]

        reid = self.reid.evaluate if self.reid is not None else ()
        names = figures("", self.localize.embedders, reid)
        for family in self.families:
            names += figures(family.prefix(), self.family_embedders(family, self.localize.embedders),
                             self.family_embedders(family, reid))
        for heldout in self.heldout:
            names += [f"{heldout.prefix()}reid.{embedder}.mAP"
                      for embedder in self.heldout_embedders(heldout)]
        return tuple(sorted(names))

    def digest(self) -> str:
        """Short hash of what determines the figures (not the name, description or tolerances,
        nor the options that change only the speed)."""
        data = {k: v for k, v in jsonable(self, results_only=True).items()
                if k not in ("name", "description", "tolerance")
                and not (k in ("families", "heldout", "scaling") and not v)}  # none: as before
        if data.get("dator") and not data["dator"]["seeds"]:  # one seed: as before seeds
            data["dator"] = {k: v for k, v in data["dator"].items() if k != "seeds"}
        if data["scenes"].get("randomise", 0) is None:  # the preset's: as before the option
            data["scenes"] = {k: v for k, v in data["scenes"].items() if k != "randomise"}
        if not data["localize"].get("class_gate", True):  # off: as before the gate existed
            data["localize"] = {k: v for k, v in data["localize"].items() if k != "class_gate"}
        return digest_of(data)[:16]


# ---------------------------------------------------------------------------- TOML -> Suite


def _coerce_str(value: object, where: str) -> str:
    if not isinstance(value, str):
        raise UserError(f"{where}: expected a string, got {value!r}")
    return value


def _read_tolerances(data: object) -> Tolerances:
    if not isinstance(data, dict):
        raise UserError("[tolerance]: expected a table of metric = tolerance")
    figures = data.get("figures", {})
    if not isinstance(figures, dict):
        raise UserError("[tolerance.figures]: expected a table of \"figure\" = tolerance")
    by_metric = tuple(sorted((k, v) for k, v in data.items() if k != "figures"))
    return Tolerances(by_metric=by_metric, by_figure=tuple(sorted(figures.items())))


def parse_suite(data: dict, name: str) -> Suite:
    """A validated Suite from parsed TOML; every problem is a one-line UserError naming the
    key (localize.query_every, scenes.rooms, ...)."""
    unknown = sorted(set(data) - set(SECTIONS))
    if unknown:
        raise UserError(f"unknown key {unknown[0]!r} (known: {', '.join(sorted(SECTIONS))})")
    for required in ("scenes", "localize", "tolerance"):
        if required not in data:
            raise UserError(f"missing section [{required}]")
    description = _coerce_str(data.get("description", ""), "description")
    fault = Fault.parse(_coerce_str(data.get("fault", ""), "fault"))
    sections = load_options(SuiteSections, {k: data[k] for k in ("scenes", "localize", "reid",
                                                                  "dator", "families", "heldout",
                                                                  "scaling")
                                                if k in data})
    suite = Suite(name=name, description=description, scenes=sections.scenes,
                  localize=sections.localize, tolerance=_read_tolerances(data["tolerance"]),
                  reid=sections.reid, dator=sections.dator, fault=fault,
                  families=sections.families, heldout=sections.heldout,
                  scaling=sections.scaling)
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
        raise UserError("localize.protocols: cross needs scenes.sequences >= 2")
    stray = sorted(set(suite.localize.scenes) - set(suite.scenes.seeds))
    if stray:
        raise UserError(f"localize.scenes: seed {stray[0]} is not in scenes.seeds "
                        f"{list(suite.scenes.seeds)}")
    if suite.reid is not None:
        for name in suite.reid.query_sequences:
            if name not in sequences:
                raise UserError(f"reid.query_sequences: {name!r} is not one of the scenes' "
                                f"sequences ({', '.join(sequences)})")
    if suite.reid is not None and suite.reid.evaluate and suite.reid.test_fraction == 0.0:
        raise UserError("reid.evaluate: test_fraction 0 leaves no query or gallery to evaluate on "
                        "(evaluate = [], or held-out scenes: [[heldout]])")
    if suite.dator is not None and suite.reid is None:
        raise UserError("[dator] trains on the suite's ReID set: add a [reid] section")
    if suite.uses_dator() and suite.dator is None:
        raise UserError("embedder 'dator' needs a [dator] section (what to train)")
    names = [family.name for family in suite.families]
    for j, family in enumerate(suite.families):
        if names.index(family.name) != j:
            raise UserError(f"families[{j}].name: {family.name!r} is used twice")
        if family.train_dator and not suite.uses_dator():
            raise UserError(f"families[{j}].train_dator: the suite uses no 'dator' embedder")
    check_heldout(suite)
    check_scaling(suite)
    expected = set(suite.expected_figures())
    for figure, _ in suite.tolerance.by_figure:
        if figure not in expected:
            raise UserError(f"[tolerance.figures] {figure!r} is not a figure of this suite")


def check_heldout(suite: Suite) -> None:
    """Held-out scenes that are held out: never one the suite trains on, of a known preset."""
    from simgen.config import load_preset

    names = [h.name for h in suite.heldout]
    for j, heldout in enumerate(suite.heldout):
        where = f"heldout[{j}]"
        if names.index(heldout.name) != j:
            raise UserError(f"{where}.name: {heldout.name!r} is used twice")
        if suite.reid is None:
            raise UserError(f"{where}: held-out scenes are exported with [reid]'s options: "
                            "add a [reid] section")
        scenes = heldout.scenes(suite.scenes)
        load_preset(scenes.preset)
        trained = sorted(set(scenes.seeds) & set(suite.scenes.seeds))
        if trained and (scenes.preset, scenes.rooms) == (suite.scenes.preset, suite.scenes.rooms):
            raise UserError(f"{where}.seeds: seed {trained[0]} is a scene the suite trains on")


def check_scaling(suite: Suite) -> None:
    """A data-scaling curve needs a DATOR cut at max_steps, fewer scenes than the suite's, and
    held-out sets to evaluate its points on."""
    if suite.scaling is None:
        return
    if suite.dator is None or suite.dator.max_steps is None:
        raise UserError("[scaling]: its points train as [dator] does, at its max_steps (equal "
                        "steps) or scaled (equal epochs): give [dator] max_steps")
    if not suite.heldout:
        raise UserError("[scaling]: its points are evaluated on held-out scenes: add [[heldout]]")
    count = len(suite.scenes.seeds)
    too_many = [n for n in suite.scaling.scenes if n >= count]
    if too_many:
        raise UserError(f"scaling.scenes: {too_many[0]} is not below the suite's {count} "
                        "training scenes (all of them is [dator]'s own run)")


def available_suites() -> list[str]:
    return sorted(p.stem for p in SUITE_DIR.glob("*.toml"))


def read_suite(name_or_path: str) -> Suite:
    """A suite by name (eval/suites/NAME.toml) or by path to a .toml file."""
    data, path = read_named_toml(name_or_path, SUITE_DIR, "suite")
    try:
        return parse_suite(data, path.stem)
    except UserError as exc:
        raise UserError(f"suite {path.stem!r} ({path}): {exc}") from None

