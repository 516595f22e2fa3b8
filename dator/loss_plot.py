"""loss.png beside a run's log.jsonl: the training losses per logged epoch against the optimiser
step, and the full-mode mAP where the run evaluated. Drawn from log.jsonl alone (matplotlib's
Agg canvas, no pyplot), written atomically (simgen.io.atomic)."""

from __future__ import annotations

import io
import json
import warnings
from pathlib import Path

from simgen.io.atomic import write_bytes_atomic
from simgen_dator.checkpoint import LOG, LOSS_PLOT

LOSSES = ("loss", "ce", "triplet", "path_loss")  # log.jsonl's loss fields (simgen_dator.train)


def read_log(path: Path) -> list[dict]:
    """log.jsonl's records (one JSON object per line)."""
    return [json.loads(line) for line in Path(path).read_text().splitlines() if line.strip()]


def loss_figure_png(records: list[dict], title: str) -> bytes:
    """The PNG of the losses (and the full-mode mAP, when evaluated) of `records`."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7, 4), dpi=100)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    steps = [r["global_step"] for r in records]
    for name in LOSSES:
        if all(name in r for r in records):
            ax.plot(steps, [r[name] for r in records], marker="o", ms=3, label=name)
    ax.set_xlabel("optimiser step (end of each logged epoch)")
    ax.set_ylabel("loss (mean over the epoch's steps)")
    ax.grid(alpha=0.3)
    evaluated = [(r["global_step"], r["eval"]["full"]["mAP"]) for r in records
                 if "full" in r.get("eval", {})]
    handles, labels = ax.get_legend_handles_labels()
    top = ax  # the legend goes on the axes drawn last, so that no line crosses it
    if evaluated:
        twin = top = ax.twinx()
        line, = twin.plot(*zip(*evaluated, strict=True), color="black", ls="--", marker="s",
                          ms=3, label="full mAP (%)")
        twin.set_ylabel("mAP (%)")
        handles, labels = handles + [line], labels + [line.get_label()]
    top.legend(handles, labels, fontsize=8, loc="best", framealpha=0.9)
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    out = io.BytesIO()
    canvas.print_png(out)
    return out.getvalue()


def write_loss_plot(out_dir: Path, title: str = "DATOR training") -> Path | None:
    """OUT_DIR/loss.png from OUT_DIR/log.jsonl; None (nothing written) when the log has no
    record yet."""
    log = Path(out_dir) / LOG
    records = read_log(log) if log.is_file() else []
    if not records:
        return None
    path = Path(out_dir) / LOSS_PLOT
    with warnings.catch_warnings():
        # Training on a CPU flushes subnormals (simgen_dator.train), and numpy then warns, as matplotlib
        # first asks for float64's limits, that the smallest subnormal is zero.
        warnings.filterwarnings("ignore", message="The value of the smallest subnormal")
        png = loss_figure_png(records, title)
    write_bytes_atomic(path, png)
    return path
