"""DATOR checkpoint files: atomic writes, validated reads, and `--overwrite` that loses nothing.

A checkpoint is a torch.save'd dict (loaded with weights_only=True):

    format "dator-checkpoint", format_version, config_name, config (full dict), num_classes,
    model (state dict), optimizer, scheduler, epoch (0-based epoch in progress), step_in_epoch,
    global_step, seed, best_map, rng (how the data randomness is derived: nothing mutable),
    and since they were added (older checkpoints lack them and still load):
    backbone (simgen_dator.backbone.BackboneWeights as a dict), run (the run's other options:
    eval_every, random_backbone), schedule (total_steps, warmup_steps of the LR schedule) and
    train_set (train_set_digest of the crops it learnt from: a resume must see the same ones).
    best.pt holds one entry more when no evaluation chose it: best = BEST_IS_LAST["best"] (it is
    then the run's last checkpoint; one chosen by the full-mode mAP is a byte copy of last.pt).

Reads check every counter's range (FIELD_RANGES); a write that fails (a full disk) is a one-line
error, not a traceback; and recover_checkpoints, run when a run opens its folder (holding its
writer lock, simgen.io.staging.output_lock), clears what a killed run left: torn temporaries, and
the files an `--overwrite` run had set aside (put back, or removed once it had saved its own
first checkpoint: restore_overwritten).
"""

from __future__ import annotations

import errno
import os
import re
import shutil
from pathlib import Path

import torch

from simgen.errors import UserError
from simgen.io.atomic import atomic_path
from simgen.io.staging import LOCK_NAME, lock_holder, process_alive
from simgen_dator.config import MAX_EPOCHS, SEED_RANGE, DatorConfig, config_from_dict, config_to_dict

FORMAT = "dator-checkpoint"
FORMAT_VERSION = 1
LAST = "last.pt"
BEST = "best.pt"
LOG = "log.jsonl"
LOSS_PLOT = "loss.png"  # drawn from LOG when a run ends (simgen_dator.loss_plot)


# What torch.save's archive writer says when it cannot write the file (a full disk, a quota, no
# folder): a RuntimeError of its C++ writer, not the OSError underneath, worded by where it failed.
TORCH_WRITE_FAILURES = ("PytorchStreamWriter failed", "file write failed", "unexpected pos",
                        "iostream error", "Parent directory")


def save_error(exc: BaseException, path: Path) -> UserError:
    """The one-line UserError for a checkpoint that could not be written (the temporary is gone
    by then and `path` is as it was)."""
    path = Path(path)
    if isinstance(exc, OSError):
        full = exc.errno in (errno.ENOSPC, errno.EDQUOT)
        reason = exc.strerror or type(exc).__name__
    else:
        try:
            full = os.statvfs(path.parent).f_bavail == 0
        except OSError:
            full = False
        reason = "the write failed" if path.parent.is_dir() else "its folder does not exist"
    hint = "disk full or over quota: free some space" if full else "check the disk and the folder"
    return UserError(f"cannot write checkpoint {path} ({reason}): {hint}, then rerun with --resume "
                     "(the checkpoint there, if any, is unchanged)")


def _torch_write_failure(exc: RuntimeError) -> bool:
    return any(text in str(exc) for text in TORCH_WRITE_FAILURES)


def save_atomic(state: dict, path: Path) -> None:
    """torch.save to a temporary name, then rename: a crash never leaves a half file. The
    temporary name keeps no extension of its own: torch.save records the file's name less its
    last extension inside the file, so the bytes do not depend on the PID. A failed write (a full
    disk, any OSError) is a one-line UserError naming `path`; the temporary is removed."""
    try:
        with atomic_path(path, keep_extension=False) as tmp:
            torch.save(state, tmp)
    except OSError as exc:
        raise save_error(exc, path) from None
    except RuntimeError as exc:
        if not _torch_write_failure(exc):
            raise
        raise save_error(exc, path) from None


def copy_atomic(source: Path, path: Path) -> None:
    """A byte copy of `source` at `path`, written atomically (a failure: as save_atomic)."""
    try:
        with atomic_path(path) as tmp:
            shutil.copyfile(source, tmp)
    except OSError as exc:
        raise save_error(exc, path) from None


# What reading a checkpoint needs: for inference, and for resuming its training.
INFERENCE_KEYS = {"config": dict, "num_classes": int, "model": dict}
RESUME_KEYS = {**INFERENCE_KEYS, "optimizer": dict, "scheduler": dict, "epoch": int,
               "step_in_epoch": int, "global_step": int, "best_map": float, "seed": int}


# The ranges of a checkpoint's counters: a value outside is a damaged or foreign file.
FIELD_RANGES = {"num_classes": (1, None), "epoch": (0, MAX_EPOCHS), "step_in_epoch": (0, None),
                "global_step": (0, None), "seed": SEED_RANGE}


def check_ranges(state: dict, required: dict[str, type], path: Path) -> None:
    """UserError naming the first field of `required` (FIELD_RANGES) whose value is out of range."""
    for key, (lo, hi) in FIELD_RANGES.items():
        if key not in required:
            continue
        value = state[key]
        if value < lo or (hi is not None and value > hi):
            bounds = f"{lo}..{hi}" if hi is not None else f">= {lo}"
            raise UserError(f"checkpoint {path}: {key!r} is {value}, outside {bounds}: not a "
                            "usable DATOR checkpoint")


def check_keys(state: dict, required: dict[str, type], path: Path) -> None:
    """UserError naming the first missing or mistyped entry of a checkpoint."""
    missing = [key for key in required if key not in state]
    if missing:
        raise UserError(f"checkpoint {path} lacks {', '.join(repr(k) for k in missing)}: "
                        "not a complete DATOR checkpoint")
    for key, kind in required.items():
        value = state[key]
        ok = isinstance(value, kind) and not (kind is int and isinstance(value, bool))
        if kind is float:
            ok = isinstance(value, int | float) and not isinstance(value, bool)
        if not ok:
            raise UserError(f"checkpoint {path}: {key!r} should be {kind.__name__}, got "
                            f"{type(value).__name__}")


def read_checkpoint(path: Path, required: dict[str, type] = INFERENCE_KEYS) -> dict:
    path = Path(path)
    if not path.is_file():
        raise UserError(f"DATOR checkpoint not found: {path}")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # any unreadable file is the user's input error
        name = type(exc).__name__
        raise UserError(f"not a DATOR checkpoint (unreadable: {name}): {path}") from None
    if not isinstance(state, dict) or state.get("format") != FORMAT:
        raise UserError(f"not a DATOR checkpoint (no '{FORMAT}' marker): {path}")
    if state.get("format_version") != FORMAT_VERSION:
        raise UserError(
            f"DATOR checkpoint format version {state.get('format_version')} is not supported "
            f"(expected {FORMAT_VERSION}): {path}"
        )
    check_keys(state, required, path)
    check_ranges(state, required, path)
    return state


def _first_detail(exc: Exception) -> str:
    """The first informative line of a torch loading error (its first line is a header)."""
    lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
    return (lines[1] if len(lines) > 1 else lines[0]) if lines else type(exc).__name__


def load_model_state(model: torch.nn.Module, weights: dict, path: Path) -> None:
    """model.load_state_dict(weights), or a UserError naming the first key that does not fit."""
    try:
        result = model.load_state_dict(weights, strict=False)
    except (RuntimeError, TypeError, AttributeError, ValueError) as exc:
        raise UserError(f"checkpoint {path} does not match its own config: "
                        f"{_first_detail(exc)}") from None
    problems = [f"missing {k}" for k in result.missing_keys]
    problems += [f"unexpected {k}" for k in result.unexpected_keys]
    if problems:
        raise UserError(f"checkpoint {path} does not match its own config: {problems[0]} "
                        f"({len(problems)} key(s) in all)")


def load_training_state(optimizer, scheduler, state: dict, path: Path) -> None:
    """Optimizer and scheduler state from a checkpoint, or a one-line UserError."""
    try:
        optimizer.load_state_dict(state["optimizer"])
        scheduler.load_state_dict(state["scheduler"])
    except (RuntimeError, ValueError, KeyError, TypeError, AttributeError) as exc:
        raise UserError(f"checkpoint {path}: its optimizer / scheduler state does not fit the "
                        f"model: {_first_detail(exc)}") from None


def checkpoint_config(state: dict) -> DatorConfig:
    return config_from_dict(state["config"])


# Fields a run sets besides its config: the epoch count (a run option of its own, --epochs) and
# the colour statistics (from the backbone weights' family).
RUN_FIELDS = (("train", "epochs"), ("data", "rgb_mean"), ("data", "rgb_std"))


def _without_run_fields(config: DatorConfig) -> dict:
    data = config_to_dict(config)
    for section, key in RUN_FIELDS:
        data[section].pop(key)
    return data


def check_same_config(state: dict, config: DatorConfig, path: Path) -> None:
    """UserError unless the checkpoint was made with `config` (RUN_FIELDS aside)."""
    stored = checkpoint_config(state)
    if stored.name != config.name:
        raise UserError(
            f"checkpoint {path} is from config {stored.name!r}, not {config.name!r}"
        )
    if _without_run_fields(stored) != _without_run_fields(config):
        stored_dict, wanted = _without_run_fields(stored), _without_run_fields(config)
        changed = [
            f"{section}.{key}"
            for section in ("model", "data", "train")
            for key in stored_dict[section]
            if stored_dict[section][key] != wanted[section][key]
        ]
        raise UserError(
            f"checkpoint {path} is from a different {config.name!r} config "
            f"(differs in {', '.join(changed)})"
        )


def train_set_digest(pids, rgb, depth) -> str:
    """sha256 of a training split's identities and decoded crops, in order: what its classifier
    rows mean (two sets of as many identities still differ here)."""
    import hashlib

    digest = hashlib.sha256()
    for array in (pids, rgb, depth):
        digest.update(memoryview(array.tobytes()))
    return digest.hexdigest()


def check_same_train_set(state: dict, digest: str, path: Path) -> None:
    """UserError when the checkpoint records another training set (older ones record none)."""
    recorded = state.get("train_set")
    if recorded is not None and recorded != digest:
        raise UserError(f"checkpoint {path} was trained on another ReID set (its training crops "
                        "or identities differ): resume with that set, or pass --overwrite")


def trim_log(path: Path, global_step: int) -> int:
    """Drop log.jsonl's lines past the checkpoint (global_step above its own: written by a run
    killed before it saved the checkpoint), so a resume logs those steps once; returns how many
    were dropped. Rewritten atomically, and only when there is something to drop."""
    import json

    from simgen.io.atomic import write_text_atomic

    if not path.is_file():
        return 0
    lines = path.read_text().splitlines(keepends=True)

    def past(line: str) -> bool:
        try:
            record = json.loads(line)
        except json.JSONDecodeError:
            return False
        return isinstance(record, dict) and isinstance(record.get("global_step"), int) \
            and record["global_step"] > global_step

    kept = [line for line in lines if not past(line)]
    if len(kept) != len(lines):
        write_text_atomic(path, "".join(kept))
    return len(lines) - len(kept)


def checkpoint_state(model, optimizer, scheduler, config: DatorConfig, num_classes: int, progress,
                     run, schedule: dict, train_set: str | None = None) -> dict:
    """The checkpoint dict of a run (the format above): progress is simgen_dator.train.Progress, run
    simgen_dator.run_options.RunOptions, train_set its train_set_digest (None: not recorded)."""
    return {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "config_name": config.name,
        "config": config_to_dict(config),
        "num_classes": num_classes,
        "model": model.state_dict(),
        "optimizer": optimizer.state_dict(),
        "scheduler": scheduler.state_dict(),
        "epoch": progress.epoch,
        "step_in_epoch": progress.step_in_epoch,
        "global_step": progress.global_step,
        "best_map": progress.best_map,
        "seed": run.seed,
        "backbone": run.backbone.to_dict(),
        "run": run.to_dict(),
        "schedule": dict(schedule),
        "rng": {"scheme": "numpy default_rng([seed, epoch, step, sample]); no mutable state"},
        **({} if train_set is None else {"train_set": train_set}),
    }


# What best.pt records when no evaluation ran in its run (eval_every 0): it is the last checkpoint.
BEST_IS_LAST = {"best": {"chosen_as": "last", "reason": "no evaluation ran"}}


def save_best_as_last(state: dict, out_dir: Path) -> None:
    """best.pt as the run's last checkpoint `state` (what last.pt holds), marked BEST_IS_LAST:
    a finished run leaves a best.pt whether or not it evaluated."""
    save_atomic({**state, **BEST_IS_LAST}, Path(out_dir) / BEST)


def complete_best(out_dir: Path, state: dict) -> str | None:
    """best.pt again where a killed run left last.pt (`state`) without it though an evaluation
    had chosen one (best_map >= 0): best.pt is copied right after the save of the checkpoint
    that set best_map, so that checkpoint is last.pt. Returns a line saying so, or None (with
    no evaluation yet best.pt is written when the run ends)."""
    out_dir = Path(out_dir)
    if (out_dir / BEST).exists() or state["best_map"] < 0:
        return None
    copy_atomic(out_dir / LAST, out_dir / BEST)
    return (f"wrote {out_dir / BEST}: a copy of {LAST}, whose mAP {state['best_map']:.2f} is the "
            "run's best (a killed run had not copied it yet)")


def best_choice(best_map: float) -> str:
    """The summary's line on how best.pt was chosen (best_map < 0: no evaluation gave one)."""
    if best_map < 0:
        return f"{BEST} = {LAST}: {BEST_IS_LAST['best']['reason']}"
    return f"{BEST}: the checkpoint of the best full-mode mAP ({best_map:.2f})"


class OverwriteGuard:
    """`--overwrite` that loses nothing: the old run's files (SET_ASIDE) are set aside under
    hidden names, deleted once the new run has written its first checkpoint (commit), and put
    back if the run ends before that (an error, Ctrl-C). A run killed meanwhile leaves them to
    restore_overwritten, which tells the two cases apart by the order kept here."""

    NAMES = (LAST, BEST, LOG)  # the old run's checkpoints and log
    # They and the figure drawn from the log, set aside in this order, last.pt first: once its
    # aside exists, a last.pt is the new run's own first checkpoint. commit() deletes in the
    # reverse order, last.pt's aside last: any aside left after that save includes last.pt's.
    SET_ASIDE = (*NAMES, LOSS_PLOT)

    def __init__(self, out_dir: Path, active: bool) -> None:
        self.out_dir = out_dir
        self.active = active
        self.aside: list[tuple[Path, Path]] = []

    def _aside_name(self, path: Path) -> Path:
        return path.with_name(f".{path.name}.overwritten-{os.getpid()}")

    def __enter__(self) -> OverwriteGuard:
        if not self.active:
            return self
        try:
            for name in self.SET_ASIDE:
                path = self.out_dir / name
                if path.exists():
                    aside = self._aside_name(path)
                    os.replace(path, aside)
                    self.aside.append((path, aside))
        except BaseException:  # an interrupt half way: put back what was set aside
            self._restore()
            raise
        return self

    def _restore(self) -> None:
        for path, aside in self.aside:
            path.unlink(missing_ok=True)
            os.replace(aside, path)
        self.aside = []

    def commit(self) -> None:
        for _, aside in reversed(self.aside):
            aside.unlink(missing_ok=True)
        self.aside = []

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.commit()
            return
        if self.aside:  # no new checkpoint yet: drop the new run's files, put the old ones back
            for name in self.SET_ASIDE:
                (self.out_dir / name).unlink(missing_ok=True)
            self._restore()


# ---------------------------------------------------------------- what killed runs left

# The temporaries this module writes (simgen.io.atomic.temporary_name): save_atomic's of last.pt
# and copy_atomic's of best.pt. Only names of exactly these forms are ever removed.
TEMPORARY_NAMES = (
    re.compile(rf"^\.{re.escape(LAST)}\.tmp(?P<pid>\d+)$"),
    re.compile(rf"^\.{re.escape(Path(BEST).stem)}\.tmp(?P<pid>\d+){re.escape(Path(BEST).suffix)}$"),
)
ASIDE_NAME = re.compile(rf"^\.(?P<name>{'|'.join(map(re.escape, OverwriteGuard.SET_ASIDE))})"
                        r"\.overwritten-(?P<pid>\d+)$")


def _of_dead_process(path: Path, pid: str) -> bool:
    """`path` is a regular file (not a link) named for process `pid`, which no longer runs."""
    return not path.is_symlink() and path.is_file() and not process_alive(int(pid))


def clean_torn_temporaries(out_dir: Path) -> list[str]:
    """Remove the checkpoint temporaries killed runs left in `out_dir` (TEMPORARY_NAMES, their
    pid dead: a torch.save cut short); returns one line per file removed."""
    notes = []
    for path in sorted(Path(out_dir).iterdir()):
        match = next((m for pattern in TEMPORARY_NAMES if (m := pattern.match(path.name))), None)
        if match is not None and _of_dead_process(path, match["pid"]):
            path.unlink(missing_ok=True)
            notes.append(f"removed {path}: a checkpoint half written by a killed run "
                         f"(pid {match['pid']})")
    return notes


def _asides_of_dead_runs(out_dir: Path) -> dict[str, dict[str, Path]]:
    """pid -> {NAME: its `.NAME.overwritten-PID`} of the OverwriteGuard files in `out_dir` whose
    run is dead (a live run's, or a link, is never touched)."""
    found: dict[str, dict[str, Path]] = {}
    for path in sorted(Path(out_dir).iterdir()):
        match = ASIDE_NAME.match(path.name)
        if match is not None and _of_dead_process(path, match["pid"]):
            found.setdefault(match["pid"], {})[match["name"]] = path
    return found


def _replaced_by_killed_run(out_dir: Path, aside: dict[str, Path]) -> bool:
    """Whether the killed --overwrite run that set the files `aside` had saved its first
    checkpoint. It sets last.pt aside first and deletes that aside last, so a last.pt beside
    last.pt's aside is its own. A last.pt beside no aside of it is the old run's (killed before
    it set it aside), unless the old run had none: then a file of the killed run's own standing
    where an old one was set aside (its log.jsonl) tells it had trained."""
    if not (out_dir / LAST).exists():
        return False
    return LAST in aside or any((out_dir / name).exists() for name in aside)


def restore_overwritten(out_dir: Path) -> list[str]:
    """Settle what killed `--overwrite` runs set aside (OverwriteGuard: `.NAME.overwritten-PID`,
    the pid dead). Killed before their first checkpoint was saved: every file set aside is put
    back, replacing the one that run had begun (its log.jsonl), so the folder is the old run's
    again. Killed after: the new run's checkpoint stands, as it would have once it committed,
    and the old files set aside are removed. Returns one line per file restored or removed."""
    out_dir = Path(out_dir)
    notes = []
    for pid, aside in _asides_of_dead_runs(out_dir).items():
        run = f"a killed --overwrite run (pid {pid})"
        if _replaced_by_killed_run(out_dir, aside):
            for name, path in aside.items():
                path.unlink(missing_ok=True)
                notes.append(f"removed {path}: the old {name} {run} had set aside; that run "
                             f"had saved its own {LAST}, which stands")
            continue
        for name, path in aside.items():
            target = out_dir / name
            begun = " (replacing the one that run had begun)" if target.exists() else ""
            os.replace(path, target)
            notes.append(f"restored {target} from {path.name}: {run} had set it aside{begun}")
    return notes


def recover_checkpoints(out_dir: Path) -> list[str]:
    """Before a run looks at the checkpoints in `out_dir`: remove killed runs' torn temporaries
    and put back the checkpoints a killed --overwrite run set aside. Returns one line per thing
    done, for the caller to print; nothing when `out_dir` is not a folder yet. The caller holds
    OUT/.lock (or no one does): a UserError naming the pid when another live process holds it."""
    out_dir = Path(out_dir)
    if out_dir.is_symlink() or not out_dir.is_dir():
        return []
    holder = lock_holder(out_dir)
    if holder is not None and holder != str(os.getpid()):  # a live writer's files are not leftovers
        raise UserError(f"another writer (pid {holder}) holds {out_dir / LOCK_NAME}: its "
                        "checkpoints are not recovered while it runs")
    return clean_torn_temporaries(out_dir) + restore_overwritten(out_dir)
