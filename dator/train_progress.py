"""The progress a training run shows (rank 0, unless quiet): one bar over the whole run, whose
ETA is the run's, and a line per logged epoch and at the end, in the words the summary uses
(epochs_done counts complete epochs; a stop inside an epoch says how far it got)."""

from __future__ import annotations

import sys

# Every epoch's steps up to max_steps: the bar's ETA is the run's ({desc} ends in ": ").
RUN_BAR_FORMAT = ("{desc}{percentage:3.0f}%|{bar}| {n_fmt}/{total_fmt} steps "
                  "[{elapsed}, ETA {remaining}{postfix}]")


def log_line(message: str, ctx, progress: bool) -> None:
    """`message` on stderr above the bar, from rank 0 of `ctx` (simgen_dator.train.DistContext) when
    progress is shown."""
    if ctx.is_main and progress:
        from tqdm import tqdm

        tqdm.write(message, file=sys.stderr)


def run_bar(total_steps: int, max_steps: int | None, global_step: int, shown: bool):
    """The run's tqdm bar (None when not `shown`): the schedule's steps, or max_steps when it
    stops earlier, from the step the run starts at."""
    if not shown:
        return None
    from simgen.io.progress import progress_bar

    planned = total_steps if max_steps is None else min(total_steps, max_steps)
    return progress_bar(total=max(planned, global_step), initial=global_step, unit="step", leave=False,
                bar_format=RUN_BAR_FORMAT, file=sys.stderr)


def epoch_summary(record: dict, metrics: dict | None, step_in_epoch: int, epoch_steps: int
                  ) -> str:
    """The line of a logged epoch (a log.jsonl record); one stopped before its end says how far
    it got (it is not counted in the summary's epochs_done)."""
    stopped = "" if record["complete"] else f" (stopped after {step_in_epoch} of {epoch_steps} steps)"
    text = (f"epoch {record['epoch']}{stopped}: loss {record['loss']:.4f} (ce {record['ce']:.3f}, "
            f"triplet {record['triplet']:.3f}), {record['images_per_s']:.1f} img/s")
    if metrics is not None:
        text += "; " + ", ".join(
            f"{m} mAP {r['mAP']:.1f} R1 {r['rank1']:.1f}" for m, r in metrics.items()
        )
    return text


def run_end(state, epochs: int) -> str:
    """The last line: the epochs complete (the summary's epochs_done) and, after a stop inside
    an epoch, how far into the next one (`state`: simgen_dator.train.Progress)."""
    done = f"{state.epoch} of {epochs} epoch{'' if epochs == 1 else 's'} complete"
    partial = (f", stopped at step {state.step_in_epoch} of epoch {state.epoch + 1}"
               if state.step_in_epoch else "")
    return f"{done}{partial} ({state.global_step} steps in all)"


def run_summary(out_dir, is_main: bool, config, progress, last_eval: dict | None,
                images_per_s: float, parameters: dict, schedule: dict) -> dict:
    """What train() returns about the run it made (`is_main`: its process writes the outputs,
    `progress`: simgen_dator.train.Progress); "best" says how best.pt was chosen
    (simgen_dator.checkpoint.best_choice); total_steps is None for a checkpoint that did not record
    its schedule, summed up without its data (a resume with nothing to train)."""
    from simgen_dator.checkpoint import best_choice

    return {
        "out_dir": str(out_dir),
        "is_main": is_main,
        "config": config.name,
        "epochs_done": progress.epoch,  # complete epochs
        "steps_in_epoch": progress.step_in_epoch,  # steps into the next one, after a stop in it
        "global_step": progress.global_step,
        "best_mAP": progress.best_map,
        "best": best_choice(progress.best_map),
        "last_eval": last_eval,
        "images_per_s": images_per_s,
        "parameters": parameters,
        "total_steps": schedule["total_steps"],
    }
