"""What a suite run leaves behind: report.md, results.json, success.png and cdf.png, and the
baseline document (byte-stable: no timestamps, sorted keys, rounded figures)."""

from __future__ import annotations

import json
import platform
from pathlib import Path

from simgen.io.atomic import atomic_path, write_text_atomic
from simgen_eval.entry import cpu_model
from simgen_eval.localize_cmd import LocalizeOptions
from simgen_eval.regression.figures import (
    COMPARISON_HEADER,
    FigureComparison,
    FigureFile,
    Figures,
    comparison_rows,
    fmt_value,
    format_markdown_table,
    jsonable,
    metric_of,
    round_figure,
    verdict,
    write_json,
)
from simgen_eval.regression.seeds import SeedFigures, expand, training_seeds
from simgen_eval.regression.stages import SuiteRun
from simgen_eval.regression.suite import SCALING_EMBEDDER, Suite

# package -> the distributions that install it, first match wins (pyproject names open3d-cpu);
# deflate and zlib-ng decide the frame PNGs' bytes
ENV_PACKAGES = {"numpy": ("numpy",), "scipy": ("scipy",), "torch": ("torch",),
                "open3d": ("open3d-cpu", "open3d"),
                "opencv-python-headless": ("opencv-python-headless",),
                "pyrender": ("pyrender",), "trimesh": ("trimesh",), "pybullet": ("pybullet",),
                "deflate": ("deflate",), "zlib-ng": ("zlib-ng",)}


def installed_version(distributions: tuple[str, ...]) -> str | None:
    from importlib import metadata

    for name in distributions:
        try:
            return metadata.version(name)
        except metadata.PackageNotFoundError:
            continue
    return None


def environment() -> dict:
    """Where figures were measured: interpreter, platform, processor and package versions (no
    dates)."""
    return {"python": platform.python_version(), "system": platform.system(),
            "machine": platform.machine(), "cpu": cpu_model(),
            "packages": {name: installed_version(dists) for name, dists in ENV_PACKAGES.items()}}


def baseline_document(suite: Suite, figures: Figures, seed_figures: SeedFigures | None = None
                      ) -> dict:
    """The figures, and for those that are means over training seeds, the seeds' values (a
    baseline's seed spread widens their tolerance: simgen_eval.regression.seeds)."""
    from simgen import __version__

    doc = {"suite": suite.name, "suite_digest": suite.digest(), "simgen_version": __version__,
           "environment": environment(),
           "figures": {name: round_figure(figures[name]) for name in sorted(figures)}}
    if seed_figures:
        doc["seed_figures"] = {name: {str(seed): round_figure(v) for seed, v in values.items()}
                               for name, values in sorted(seed_figures.items())}
    return doc


def seed_rows(run: SuiteRun, rows: tuple[FigureComparison, ...]) -> list[list[str]]:
    """Per figure averaged over training seeds: [figure, mean, the seeds' values, tolerance]."""
    tolerance = {r.figure: r.tolerance for r in rows}
    out = []
    for name, values in sorted(run.seed_figures.items()):
        metric = metric_of(name)
        seeds = ", ".join(f"{seed}: {fmt_value(v, metric)}" for seed, v in values.items())
        out.append([name, fmt_value(run.figures.get(name), metric), seeds,
                    fmt_value(tolerance.get(name), metric)])
    return out


def seed_markdown(suite: Suite, run: SuiteRun, rows: tuple[FigureComparison, ...]) -> list[str]:
    if not run.seed_figures:
        return []
    seeds = ", ".join(str(s) for s in training_seeds(suite.dator))
    return ["## Trained figures over seeds", "",
            f"DATOR was trained once per seed ({seeds}); each figure of `dator` above is the mean "
            "of the seeds' figures. Its tolerance is the larger of the suite's and three "
            "standard deviations of the difference of two such means, from the baseline's "
            "seeds (simgen_eval.regression.seeds).", "",
            "| figure | mean | per seed | tolerance |", "|---|---:|---|---:|",
            *["| " + " | ".join(r) + " |" for r in seed_rows(run, rows)], ""]


def success_plot(figures: Figures, baseline: Figures, options: LocalizeOptions,
                 path: Path) -> None:
    """Bar chart: success rate per embedder, one bar per protocol, baseline values as ticks."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    embedders, protocols = options.embedders, options.protocols
    fig, ax = plt.subplots(figsize=(max(4.0, 1.6 * len(embedders) + 1), 3.5))
    width = 0.8 / len(protocols)
    x = np.arange(len(embedders))
    for i, protocol in enumerate(protocols):
        names = [f"localize.{protocol}.{e}.success_rate" for e in embedders]
        values = [figures.get(n) or 0.0 for n in names]
        offset = x - 0.4 + width * (i + 0.5)
        ax.bar(offset, values, width, label=protocol)
        marks = [(o, baseline[n]) for o, n in zip(offset, names, strict=True)
                 if baseline.get(n) is not None]
        if marks:
            ax.scatter(*zip(*marks, strict=True), marker="_", s=400, color="k", zorder=3,
                       label="baseline" if i == 0 else None)
    ax.set_xticks(x, embedders)
    ax.set_ylabel("success rate (%)")
    ax.set_ylim(0, 105)
    ax.grid(True, axis="y", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=100)
    plt.close(fig)


def family_rows(suite: Suite, figures: Figures) -> list[list[str]]:
    """Per family figure: [figure, ideal value, family value, change], the ideal value being the
    suite's figure of the same name (for dator-family: the suite's dator, trained and tested on
    ideal data)."""
    from simgen_eval.regression.figures import metric_of
    from simgen_eval.regression.suite import FAMILY_EMBEDDER

    rows = []
    for family in suite.families:
        prefix = family.prefix()
        for name in sorted(n for n in figures if n.startswith(prefix)):
            rest = name[len(prefix):]
            ideal = figures.get(rest.replace(f".{FAMILY_EMBEDDER}.", ".dator."))
            value, metric = figures[name], metric_of(name)
            change = None if ideal is None or value is None else value - ideal
            rows.append([f"{family.name}: {rest}", fmt_value(ideal, metric),
                         fmt_value(value, metric), fmt_value(change, metric, signed=True)])
    return rows


def family_markdown(suite: Suite, run: SuiteRun) -> list[str]:
    """The families' section of report.md: their figures beside the ideal ones, then their
    per-scene localization tables."""
    from simgen_eval.localize_cmd import markdown_table

    if not suite.families:
        return []
    lines = ["## Scene families (the same scenes through another sensor)", "",
             "Each family renders the suite's scenes again through a sensor model "
             "(`simgen build --sensor`) and runs the same ReID export and localization on them. "
             "`dator` is the suite's DATOR, trained on the ideal scenes; `dator-family` one "
             "trained the same way on the family's own data (its ideal column: `dator`).", "",
             format_markdown_table(["figure", "ideal", "family", "change"],
                                   family_rows(suite, run.figures)).replace(
                 "|---|---:|---|---|", "|---|---:|---:|---:|")]
    for family in suite.families:
        done = run.families.get(family.name, {})
        for seed, results in done.get("localize", {}).items():
            lines += [f"### {family.name} ({family.sensor}): localization, scene seed {seed}", "",
                      markdown_table(results["summaries"])]
    return lines


def heldout_plot(suite: Suite, figures: Figures, path: Path) -> None:
    """Grouped bars: mAP per held-out set and embedder (DATOR: the mean over its seeds); the
    ground-truth ceilings hatched."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    embedders = list(dict.fromkeys(e for h in suite.heldout for e in h.evaluate))
    fig, ax = plt.subplots(figsize=(max(4.5, 1.9 * len(suite.heldout) + 1.5), 3.6))
    width = 0.8 / len(embedders)
    x = np.arange(len(suite.heldout))
    for i, embedder in enumerate(embedders):
        values = [figures.get(f"{h.prefix()}reid.{embedder}.mAP") or 0.0 for h in suite.heldout]
        seeds = len(training_seeds(suite.dator))
        label = f"{embedder} (mean of {seeds} seeds)" if embedder == "dator" and seeds > 1 \
            else embedder
        ax.bar(x - 0.4 + width * (i + 0.5), values, width, label=label,
               hatch="//" if "oracle" in embedder else None,
               edgecolor="white" if "oracle" in embedder else None)
    ax.set_xticks(x, [h.name for h in suite.heldout])
    ax.set_ylabel("mAP on held-out scenes (%)")
    ax.set_ylim(0, 100)
    ax.grid(True, axis="y", alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=100)
    plt.close(fig)


def heldout_markdown(suite: Suite, run: SuiteRun) -> list[str]:
    """The held-out sets' section of report.md: what each is, and its ReID rows."""
    if not suite.heldout:
        return []
    lines = ["## Held-out scenes (never trained on)", "",
             "Each set is built like the suite's scenes from seeds, a preset or a sensor the "
             "training never saw, exported with every identity in query and gallery, and "
             "evaluated with the suite's DATOR (each training seed: `dator@SEED`) beside the "
             "baselines and the ground-truth ceilings.", "", "![held-out mAP](heldout.png)", ""]
    for heldout in suite.heldout:
        scenes = heldout.scenes(suite.scenes)
        sensor = heldout.sensor or "the preset's sensor"
        lines += [f"### {heldout.name}: {scenes.preset}, {scenes.rooms or 'preset'} rooms, "
                  f"seeds {', '.join(map(str, scenes.seeds))}, {sensor}", "",
                  "| embedder | mAP (%) | rank-1 (%) | note |", "|---|---:|---:|---|"]
        lines += [f"| {r['embedder']} | {fmt_value(r['mAP'], 'mAP')} | "
                  f"{fmt_value(r['rank1'], 'mAP')} | {r['note']} |"
                  for r in run.heldout.get(heldout.name, [])]
        lines += [""]
    return lines


def scaling_points(suite: Suite, run: SuiteRun) -> list[tuple[int, str, str, int | None]]:
    """The data-scaling curve's points: (training scenes, schedule, embedder, steps), the
    suite's own DATOR last, as the point of both schedules on every scene."""
    points = [(int(SCALING_EMBEDDER.fullmatch(name)["scenes"]),
               SCALING_EMBEDDER.fullmatch(name)["schedule"], name, run.scaling_steps.get(name))
              for name in suite.scaling.embedders()]
    every = len(suite.scenes.seeds)
    return points + [(every, schedule, "dator", suite.dator.max_steps)
                     for schedule in suite.scaling.schedules]


def scaling_plot(suite: Suite, run: SuiteRun, path: Path) -> None:
    """mAP against training scenes, one panel per held-out set: a line per schedule, the
    ground-truth ceilings dashed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    points = scaling_points(suite, run)
    fig, axes = plt.subplots(1, len(suite.heldout), figsize=(3.4 * len(suite.heldout), 3.2),
                             squeeze=False, sharey=True)
    for ax, heldout in zip(axes[0], suite.heldout, strict=True):
        for schedule in suite.scaling.schedules:
            line = sorted((n, run.figures.get(f"{heldout.prefix()}reid.{name}.mAP"))
                          for n, s, name, _ in points if s == schedule)
            ax.plot([n for n, _ in line], [v or 0.0 for _, v in line], marker="o",
                    label=f"DATOR, equal {schedule}")
        for embedder in (e for e in heldout.evaluate if "oracle" in e):
            value = run.figures.get(f"{heldout.prefix()}reid.{embedder}.mAP")
            if value is not None:
                ax.axhline(value, linestyle="--", linewidth=0.8, color="grey")
                ax.annotate(embedder, (ax.get_xlim()[0], value), fontsize=6, va="bottom")
        ax.set_title(heldout.name, fontsize=9)
        ax.set_ylim(0, 100)
        ax.set_xlabel("training scenes")
        ax.set_xticks(sorted({n for n, *_ in points}))
        ax.grid(True, alpha=0.3)
    axes[0][0].set_ylabel("mAP on held-out scenes (%)")
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=100)
    plt.close(fig)


def scaling_markdown(suite: Suite, run: SuiteRun) -> list[str]:
    """The data-scaling section of report.md: each point's mAP on each held-out set."""
    if suite.scaling is None:
        return []
    points = scaling_points(suite, run)
    header = [f"{n} scene{'s' * (n > 1)}, equal {schedule} ({steps} steps)"
              for n, schedule, _, steps in points[:-len(suite.scaling.schedules)]]
    header.append(f"{points[-1][0]} scenes ({suite.dator.max_steps} steps)")
    lines = ["## Data scaling", "",
             "DATOR trained again on the first N training scenes, for as many steps as the "
             "suite's own training (equal steps) or for as many epochs (equal epochs), mAP (%) on "
             "each held-out set; the last column is the suite's own DATOR.", "",
             "![data scaling](scaling.png)", "",
             "| held-out set | " + " | ".join(header) + " |",
             "|---|" + "---:|" * len(header)]
    names = [name for _, _, name, _ in points[:-len(suite.scaling.schedules)]] + ["dator"]
    for heldout in suite.heldout:
        values = [fmt_value(run.figures.get(f"{heldout.prefix()}reid.{name}.mAP"), "mAP")
                  for name in names]
        lines.append(f"| {heldout.name} | " + " | ".join(values) + " |")
    return [*lines, ""]


def report_markdown(suite: Suite, run: SuiteRun, rows: tuple[FigureComparison, ...],
                    baseline_path: Path, baseline: FigureFile | None) -> str:
    from simgen_eval.localize_cmd import markdown_table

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
        lines += [f"| {r['embedder']} | {fmt_value(r['mAP'], 'mAP')} | "
                  f"{fmt_value(r['rank1'], 'mAP')} | {r['note']} |" for r in run.reid]
        lines += [""]
    lines += heldout_markdown(suite, run)
    lines += scaling_markdown(suite, run)
    lines += seed_markdown(suite, run, rows)
    lines += family_markdown(suite, run)
    lines += ["## Stages", "", "| stage | cached | seconds | folder |", "|---|---|---:|---|"]
    lines += [f"| {s.name} | {'yes' if s.cached else 'no'} | {s.seconds:.1f} | `{s.folder}` |"
              for s in run.stages]
    lines += ["", f"Total: {run.seconds:.1f} s.", "", "## Environment", "", "```",
              json.dumps(environment(), indent=2, sort_keys=True), "```", ""]
    return "\n".join(lines)


def write_outputs(out: Path, suite: Suite, run: SuiteRun, rows: tuple[FigureComparison, ...],
                  baseline_path: Path, baseline: FigureFile | None) -> None:
    from simgen_eval.pose_metrics import plot_error_cdf

    out.mkdir(parents=True, exist_ok=True)
    series = {}
    for protocol in suite.localize.protocols:
        for embedder in expand(suite.localize.embedders, training_seeds(suite.dator)):
            series[f"{embedder} / {protocol}"] = [
                q for results in run.localize.values() for q in results["queries"]
                if q["protocol"] == protocol and q["embedder"] == embedder]
    plot_error_cdf(series, out / "cdf.png", suite.localize.thresholds())
    success_plot(run.figures, baseline.figures if baseline else {}, suite.localize,
                 out / "success.png")
    if suite.heldout:
        heldout_plot(suite, run.figures, out / "heldout.png")
    if suite.scaling is not None:
        scaling_plot(suite, run, out / "scaling.png")
    doc = {**baseline_document(suite, run.figures, run.seed_figures),
           "verdict": verdict(rows),
           "comparison": [{**jsonable(r), "delta": r.delta} for r in rows],
           "suite_definition": jsonable(suite),
           "localize_summaries": {str(seed): r["summaries"] for seed, r in run.localize.items()},
           "reid": run.reid,
           "heldout": run.heldout,
           "scaling_steps": run.scaling_steps,
           "families": {name: {"sensor": f["sensor"], "reid": f["reid"],
                               "localize_summaries": {str(seed): r["summaries"]
                                                      for seed, r in f["localize"].items()}}
                        for name, f in run.families.items()},
           "stages": [{**jsonable(s), "seconds": round(s.seconds, 2)} for s in run.stages],
           "seconds": round(run.seconds, 2)}
    write_json(out / "results.json", doc)
    text = report_markdown(suite, run, rows, baseline_path, baseline)
    write_text_atomic(out / "report.md", text)
