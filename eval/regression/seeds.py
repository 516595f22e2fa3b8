"""Trained figures over several training seeds ([dator] seeds = [0, 1, ...]).

Each seed trains its own checkpoint; the stages run it as the embedder `dator@SEED` (and a
family's `dator-family@SEED`). A figure of `dator` is the mean of its seeds' figures, and the
seeds' values are kept beside it (results.json and the baseline's "seed_figures"). Comparing
against a baseline, such a figure's tolerance is the larger of the suite's and what the seeds
alone move a mean of as many seeds by: three standard deviations of the difference of two such
means, 3 * s * sqrt(2 / n) for the baseline seeds' sample standard deviation s. So a run on
another CPU, whose kernels train another model from the same seed, neither fails the suite
within the seeds' own spread nor hides a move beyond it.
"""

from __future__ import annotations

import dataclasses
import math
import statistics
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

from simgen_eval.regression.figures import jsonable
from simgen_eval.regression.suite import DatorSpec, Tolerances, trained_embedder

SEED_MARK = "@"
SIGMAS = 3.0

SeedFigures = Mapping[str, Mapping[int, float | None]]  # figure -> {seed: value}


def training_seeds(spec: DatorSpec | None) -> tuple[int, ...]:
    """The seeds a suite trains DATOR with: [dator] seeds, or its one seed."""
    if spec is None:
        return ()
    return spec.seeds or (spec.seed,)


def seeded(name: str, seed: int) -> str:
    return f"{name}{SEED_MARK}{seed}"


def expand(names: Iterable[str], seeds: tuple[int, ...]) -> tuple[str, ...]:
    """Embedder names as the stages run them: each trained one once per seed where there are
    several seeds (one seed: the names as they are)."""
    names = tuple(names)
    if len(seeds) < 2:
        return names
    return tuple(run for name in names
                 for run in ([seeded(name, s) for s in seeds] if trained_embedder(name) else [name]))


def split_embedder(name: str) -> tuple[str, int] | None:
    """'dator@1' -> ('dator', 1); None for any other name."""
    base, mark, seed = name.partition(SEED_MARK)
    return (base, int(seed)) if mark and trained_embedder(base) and seed.isdigit() else None


def split_seeded(figure: str) -> tuple[str, int] | None:
    """'reid.dator@1.mAP' -> ('reid.dator.mAP', 1); None for a figure of no seed."""
    parts = figure.split(".")
    for i, part in enumerate(parts):
        split = split_embedder(part)
        if split is not None:
            return ".".join([*parts[:i], split[0], *parts[i + 1:]]), split[1]
    return None


def mean_over_seeds(figures: Mapping[str, float | None]
                    ) -> tuple[dict[str, float | None], dict[str, dict[int, float | None]]]:
    """(the figures with each seed's figure replaced by the mean over the seeds, {figure:
    {seed: value}}). A mean of a figure that one seed has no value for (a median error without
    a localized query) is no value: the worst, as for a single run."""
    means: dict[str, float | None] = {}
    per_seed: dict[str, dict[int, float | None]] = {}
    for name, value in figures.items():
        split = split_seeded(name)
        if split is None:
            means[name] = value
        else:
            per_seed.setdefault(split[0], {})[split[1]] = value
    for name, values in per_seed.items():
        known = list(values.values())
        means[name] = None if any(v is None for v in known) else math.fsum(known) / len(known)
    return means, {name: dict(sorted(v.items())) for name, v in sorted(per_seed.items())}


def seed_allowance(values: Iterable[float | None]) -> float:
    """SIGMAS standard deviations of the difference of two means of len(values) seeds, from the
    values' sample standard deviation; 0 with fewer than two values."""
    known = [v for v in values if v is not None]
    if len(known) < 2:
        return 0.0
    return SIGMAS * statistics.stdev(known) * math.sqrt(2.0 / len(known))


@dataclass(frozen=True)
class SeedTolerances:
    """The suite's tolerances, widened for the figures averaged over seeds by the baseline's
    seed spread (seed_allowance)."""

    base: Tolerances
    seed_figures: SeedFigures

    def of(self, figure: str) -> float:
        return max(self.base.of(figure),
                   seed_allowance(self.seed_figures.get(figure, {}).values()))


def seed_run(spec: DatorSpec, seed: int) -> DatorSpec:
    """The training of one seed."""
    return dataclasses.replace(spec, seed=seed, seeds=())


def training_config(spec: DatorSpec) -> dict:
    """A training's part of its stage key: the spec of one seed, as before seeds."""
    return {k: v for k, v in jsonable(spec).items() if k != "seeds"}
