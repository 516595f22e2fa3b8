"""`simgen train --resume` and where it stops, and what the next start does with the files a
SIGKILL-ed `--overwrite` set aside (issue 33, defect 5).

--max-steps counts the run's optimiser steps from its start: a resume goes on to global step N
in total, never past it, and one whose checkpoint is already there trains nothing (exit 0, "already
at step S"); without --max-steps a resume runs to the end of its schedule. A killed --overwrite
leaves the old run's files under `.NAME.overwritten-PID`: the next start puts every one back
(log.jsonl and loss.png too, replacing what the killed run had begun) while the killed run had no
checkpoint of its own, and removes them once it had."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from pids import dead_pid

from simgen_dator.checkpoint import (
    BEST,
    BEST_IS_LAST,
    LAST,
    LOG,
    LOSS_PLOT,
    read_checkpoint,
    recover_checkpoints,
)
from simgen_dator.cli import main as train_main
from simgen_dator.toyset import make_toy_reid_set, toy_config
from simgen_dator.train import train

REPO = Path(__file__).resolve().parents[1]
RUN_FILES = [BEST, LAST, LOG, LOSS_PLOT]

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def toy_root(tmp_path_factory):
    return make_toy_reid_set(tmp_path_factory.mktemp("toy_reid"))


@pytest.fixture(scope="module")
def stopped(toy_root, tmp_path_factory):
    """The toy config (5 steps an epoch) for 2 epochs, stopped at --max-steps 2, no evaluation."""
    out = tmp_path_factory.mktemp("stopped")
    train(toy_root, toy_config(), out, epochs=2, max_steps=2, eval_every=0, progress=False)
    return out


def _copy(run: Path, out: Path) -> Path:
    out.mkdir()
    for name in RUN_FILES:
        (out / name).write_bytes((run / name).read_bytes())
    return out


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def _steps(out: Path) -> list[int]:
    return [json.loads(line)["global_step"] for line in (out / LOG).read_text().splitlines()]


# --- where a resume stops ------------------------------------------------------------------


@pytest.mark.parametrize("max_steps", [2, 1])
def test_a_resume_at_or_past_max_steps_trains_nothing(toy_root, stopped, tmp_path, capsys,
                                                      max_steps):
    out = _copy(stopped, tmp_path / "ckpt")
    before = _snapshot(out)
    assert train_main([str(toy_root), "--out", str(out), "--resume", "--max-steps",
                       str(max_steps), "--quiet"]) == 0
    captured = capsys.readouterr()
    assert f"last.pt is already at step 2 (--max-steps {max_steps}" in captured.err
    assert "nothing more to train" in captured.err
    assert json.loads(captured.out)["global_step"] == 2
    assert _snapshot(out) == before  # no step taken, nothing rewritten


def test_a_resume_with_max_steps_stops_at_that_global_step(toy_root, stopped, tmp_path):
    out = _copy(stopped, tmp_path / "ckpt")
    result = train(toy_root, None, out, max_steps=3, resume=True, progress=False)
    assert result["global_step"] == 3 and read_checkpoint(out / LAST)["global_step"] == 3
    assert read_checkpoint(out / BEST)["global_step"] == 3
    assert _steps(out) == [2, 3]


def test_a_resume_without_max_steps_runs_to_the_end_of_the_schedule(toy_root, stopped, tmp_path,
                                                                    capsys):
    out = _copy(stopped, tmp_path / "ckpt")
    result = train(toy_root, None, out, resume=True, progress=False)
    assert result["epochs_done"] == 2 and result["steps_in_epoch"] == 0
    assert result["global_step"] == result["total_steps"] == 10
    assert _steps(out) == [2, 5, 10]
    finished = _snapshot(out)
    capsys.readouterr()
    again = train(toy_root, None, out, resume=True, progress=False)
    assert "already at step 10, the end of its 2 epochs" in capsys.readouterr().err
    assert again["global_step"] == 10 and again["total_steps"] == 10
    assert again["parameters"] == result["parameters"]
    assert _snapshot(out) == finished


def test_an_idle_resume_still_completes_what_the_stopped_run_left(toy_root, stopped, tmp_path):
    """Killed after its last save: best.pt not yet written, a log line past last.pt (a save cut
    short), loss.png not drawn. A resume with nothing to train writes them as the run's end would."""
    out = _copy(stopped, tmp_path / "ckpt")
    reference = _snapshot(out)
    (out / BEST).unlink()
    (out / LOSS_PLOT).unlink()
    with open(out / LOG, "a") as log:
        log.write(json.dumps({"epoch": 1, "global_step": 3, "loss": 1.0}) + "\n")
    train(toy_root, None, out, max_steps=2, resume=True, progress=False)
    assert sorted(p.name for p in out.iterdir()) == RUN_FILES
    assert _snapshot(out)[LOG] == reference[LOG] and _steps(out) == [2]
    assert _snapshot(out)[LOSS_PLOT] == reference[LOSS_PLOT]
    best = read_checkpoint(out / BEST)
    assert best["best"] == BEST_IS_LAST["best"] and best["global_step"] == 2


def test_a_resume_with_a_differing_option_names_what_may_change(toy_root, stopped, capsys):
    before = _snapshot(stopped)
    assert train_main([str(toy_root), "--out", str(stopped), "--resume", "--seed", "4",
                       "--max-steps", "3", "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--seed 4 differs from the checkpoint's 0" in err
    assert "--max-steps" in err and err.endswith("leave --seed out")
    assert _snapshot(stopped) == before


# --- what a SIGKILL-ed --overwrite set aside ------------------------------------------------


def _set_aside(out: Path, pid: int, names=RUN_FILES) -> None:
    for name in names:
        os.replace(out / name, out / f".{name}.overwritten-{pid}")


def test_killed_before_its_first_checkpoint_every_file_goes_back(stopped, tmp_path):
    """As the kill during the first save leaves it: all four files set aside, the killed run's
    first log line and a torn temporary. Recovery gives back the old run's folder, byte for byte."""
    out = _copy(stopped, tmp_path / "ckpt")
    before, pid = _snapshot(out), dead_pid()
    _set_aside(out, pid)
    (out / LOG).write_text(json.dumps({"epoch": 1, "global_step": 4, "loss": 9.0}) + "\n")
    (out / f".{LAST}.tmp{pid}").write_bytes(b"PK\x03\x04 cut short")
    notes = recover_checkpoints(out)
    assert _snapshot(out) == before
    assert len(notes) == 5 and sum(n.startswith("restored") for n in notes) == 4
    assert any(f"{out / LOG} from .{LOG}.overwritten-{pid}" in n and "replacing" in n
               for n in notes)


def test_killed_while_setting_aside_the_rest_stays(stopped, tmp_path):
    """Killed just after it set last.pt aside (the first it moves): last.pt goes back, the files
    not yet moved are the old run's and stay as they are."""
    out = _copy(stopped, tmp_path / "ckpt")
    before = _snapshot(out)
    _set_aside(out, dead_pid(), [LAST])
    assert len(recover_checkpoints(out)) == 1 and _snapshot(out) == before


@pytest.mark.parametrize("committed", [0, 2, 3])
def test_killed_after_its_first_checkpoint_the_old_files_go(stopped, tmp_path, committed):
    """Killed once its first checkpoint was saved, before or while it removed the old files
    (`committed` of them, last.pt's aside last): its own checkpoint and log stand, and the old
    files left are removed."""
    out = _copy(stopped, tmp_path / "ckpt")
    pid = dead_pid()
    _set_aside(out, pid)
    for name in [LOSS_PLOT, LOG, BEST][:committed]:  # OverwriteGuard.commit's order
        (out / f".{name}.overwritten-{pid}").unlink()
    state = read_checkpoint(out / f".{LAST}.overwritten-{pid}")
    torch.save({**state, "global_step": 4}, out / LAST)  # the killed run's own
    (out / LOG).write_text(json.dumps({"epoch": 1, "global_step": 4, "loss": 9.0}) + "\n")
    ours = _snapshot(out)
    ours = {name: data for name, data in ours.items() if not name.startswith(".")}
    notes = recover_checkpoints(out)
    assert len(notes) == len(RUN_FILES) - committed and all(n.startswith("removed") for n in notes)
    assert _snapshot(out) == ours and sorted(ours) == [LAST, LOG]


def test_files_set_aside_by_a_live_run_are_left_alone(stopped, tmp_path):
    out = _copy(stopped, tmp_path / "ckpt")
    live = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        _set_aside(out, live.pid)
        before = _snapshot(out)
        assert recover_checkpoints(out) == [] and _snapshot(out) == before
    finally:
        live.kill()
        live.wait()


def test_sigkill_during_the_first_save_of_an_overwrite_then_resume(toy_root, stopped, tmp_path,
                                                                   capsys):
    """A real `simgen train --overwrite` SIGKILL-ed in its first save: its temporary last.pt is a
    link to a FIFO no one reads, so torch.save blocks in it until the kill (the test then puts
    the torn file a cut save leaves in its place). The next --resume (at --max-steps 2: nothing to
    train) puts the old run's four files back, byte for byte, and leaves no hidden file."""
    out = _copy(stopped, tmp_path / "ckpt")
    before = _snapshot(out)
    fifo = tmp_path / "never_read"
    os.mkfifo(fifo)
    proc = subprocess.Popen(
        [sys.executable, "-m", "simgen.cli", "train", str(toy_root), "--out", str(out),
         "--overwrite", "--max-steps", "4", "--seed", "9", "--eval-every", "0", "--quiet",
         "--threads", "1", "--device", "cpu"],
        cwd=REPO, env={**os.environ, "OMP_NUM_THREADS": "1"}, stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True)
    temporary = out / f".{LAST}.tmp{proc.pid}"
    try:
        temporary.symlink_to(fifo)
        deadline = time.monotonic() + 240
        aside = out / f".{LOG}.overwritten-{proc.pid}"
        while not (aside.is_file() and (out / LOG).is_file()):  # its log line: just before the save
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "the first save did not come"
            time.sleep(0.02)
        proc.send_signal(signal.SIGKILL)
        proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == -signal.SIGKILL
    assert sorted(p.name for p in out.glob(".*.overwritten-*")) == sorted(
        f".{name}.overwritten-{proc.pid}" for name in RUN_FILES)
    assert not (out / LAST).exists()
    temporary.unlink()
    temporary.write_bytes(b"PK\x03\x04 cut short")
    capsys.readouterr()
    assert train_main([str(toy_root), "--out", str(out), "--resume", "--max-steps", "2",
                       "--quiet"]) == 0
    err = capsys.readouterr().err
    assert f"a killed --overwrite run (pid {proc.pid})" in err and "already at step 2" in err
    assert _snapshot(out) == before
