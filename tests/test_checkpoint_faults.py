"""DATOR checkpoints under faults ("Nothing lost, part 2": defects 5, 13, 17): torn temporaries
of killed runs, a full disk during a save, counters out of range, and the checkpoints an
`--overwrite` run set aside when it was killed before its first checkpoint."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import torch
from pids import dead_pid

from simgen.errors import UserError
from simgen_dator.checkpoint import (
    BEST,
    FORMAT,
    FORMAT_VERSION,
    LAST,
    LOG,
    RESUME_KEYS,
    OverwriteGuard,
    copy_atomic,
    read_checkpoint,
    recover_checkpoints,
    save_atomic,
)
from simgen_dator.train import train


def state(**changes) -> dict:
    """A checkpoint dict with every field a resume reads (a tiny model's worth of tensors)."""
    base = {"format": FORMAT, "format_version": FORMAT_VERSION, "config": {}, "num_classes": 3,
            "model": {"w": torch.arange(6.0)}, "optimizer": {}, "scheduler": {}, "epoch": 2,
            "step_in_epoch": 0, "global_step": 40, "best_map": 0.5, "seed": 7}
    return {**base, **changes}


def names(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir())


# --- torn temporaries of killed runs (defect 13) --------------------------------------------


def test_torn_temporaries_of_dead_runs_are_removed_and_nothing_else(tmp_path):
    dead, alive = dead_pid(), os.getpid()
    torn = [f".last.pt.tmp{dead}", f".best.tmp{dead}.pt"]
    kept = [f".last.pt.tmp{alive}",  # a run saving right now
            f".last.pt.tmp{dead}x", f"last.pt.tmp{dead}", f".last.pt.tmp{dead}.bak",
            f".other.pt.tmp{dead}", f".best.pt.tmp{dead}", LAST]
    for name in torn + kept:
        (tmp_path / name).write_bytes(os.urandom(1 << 20))
    (tmp_path / f".last.pt.tmp{dead}.d").mkdir()
    (tmp_path / f".best.tmp{dead + 1}.pt").symlink_to(tmp_path / LAST)  # a link: left alone
    notes = recover_checkpoints(tmp_path)
    assert len(notes) == 2 and all("half written by a killed run" in n for n in notes)
    assert names(tmp_path) == sorted(kept + [f".last.pt.tmp{dead}.d", f".best.tmp{dead + 1}.pt"])


def test_recover_in_a_folder_that_does_not_exist_yet(tmp_path):
    assert recover_checkpoints(tmp_path / "new") == [] and names(tmp_path) == []


# --- a save that fails (defect 17): one line naming the path, no temporary ---------------------


def test_a_save_on_a_full_disk_is_one_line_and_leaves_no_temporary(tmp_path):
    path = tmp_path / LAST
    save_atomic(state(), path)
    before = path.read_bytes()
    # The temporary this process would write, linked to /dev/full: every write of it fails with
    # ENOSPC, which torch.save reports as a RuntimeError of its archive writer.
    (tmp_path / f".{LAST}.tmp{os.getpid()}").symlink_to("/dev/full")
    with pytest.raises(UserError, match=rf"cannot write checkpoint {path} \(the write failed\)") \
            as info:
        save_atomic(state(epoch=3), path)
    assert "\n" not in str(info.value)
    assert names(tmp_path) == [LAST] and path.read_bytes() == before


def test_a_copy_on_a_full_disk_is_one_line_naming_enospc(tmp_path):
    save_atomic(state(), tmp_path / LAST)
    (tmp_path / f".best.tmp{os.getpid()}.pt").symlink_to("/dev/full")
    with pytest.raises(UserError, match=rf"cannot write checkpoint {tmp_path / BEST} \(No space "
                                        r"left on device\): disk full or over quota"):
        copy_atomic(tmp_path / LAST, tmp_path / BEST)
    assert names(tmp_path) == [LAST]


def test_other_save_errors_stay_errors(tmp_path):
    with pytest.raises(UserError, match=rf"cannot write checkpoint {tmp_path / 'no' / LAST} "
                                        r"\(its folder does not exist\)"):
        save_atomic(state(), tmp_path / "no" / LAST)
    with pytest.raises(Exception) as info:  # not a write failure: not turned into a UserError
        save_atomic({"f": lambda: 0}, tmp_path / LAST)
    assert not isinstance(info.value, UserError)
    assert names(tmp_path) == []


# --- counters out of range on read (defect 17) ---------------------------------------------


@pytest.mark.parametrize("field, value, bounds", [
    ("epoch", -1, "0..100000"), ("seed", -5, "0..4294967295"), ("seed", 2**32, "0..4294967295"),
    ("epoch", 100_001, "0..100000"), ("global_step", -1, ">= 0"), ("step_in_epoch", -3, ">= 0"),
    ("num_classes", 0, ">= 1"),
])
def test_resume_from_counters_out_of_range_is_one_line(tmp_path, field, value, bounds):
    out = tmp_path / "run"
    out.mkdir()
    save_atomic(state(**{field: value}), out / LAST)
    message = rf"checkpoint {out / LAST}: '{field}' is {value}, outside {bounds}"
    with pytest.raises(UserError, match=message):
        read_checkpoint(out / LAST, RESUME_KEYS)
    with pytest.raises(UserError, match=message) as info:  # what `train --resume` meets
        train(tmp_path / "reid", None, out, resume=True, progress=False)
    assert "\n" not in str(info.value)


def test_counters_in_range_read(tmp_path):
    save_atomic(state(epoch=0, seed=2**32 - 1), tmp_path / LAST)
    assert read_checkpoint(tmp_path / LAST, RESUME_KEYS)["seed"] == 2**32 - 1


# --- what a killed --overwrite run set aside (defect 5) --------------------------------------


def killed_overwrite(out: Path) -> tuple[int, dict[str, bytes]]:
    """out/ as a run killed before its first checkpoint leaves it: the old files set aside by
    OverwriteGuard under the (now dead) pid of that run."""
    out.mkdir()
    save_atomic(state(), out / LAST)
    copy_atomic(out / LAST, out / BEST)
    (out / LOG).write_text('{"epoch": 0}\n')
    old = {name: (out / name).read_bytes() for name in OverwriteGuard.NAMES}
    pid = dead_pid()
    for name in OverwriteGuard.NAMES:
        os.replace(out / name, out / f".{name}.overwritten-{pid}")
    return pid, old


def test_checkpoints_set_aside_by_a_killed_overwrite_are_put_back(tmp_path):
    out = tmp_path / "run"
    pid, old = killed_overwrite(out)
    notes = recover_checkpoints(out)
    assert len(notes) == 3 and all(f"killed --overwrite run (pid {pid})" in n for n in notes)
    assert {name: (out / name).read_bytes() for name in OverwriteGuard.NAMES} == old
    assert names(out) == sorted(OverwriteGuard.NAMES)
    assert read_checkpoint(out / LAST, RESUME_KEYS)["global_step"] == 40


def test_a_log_the_killed_run_had_begun_is_replaced_by_the_old_one(tmp_path):
    """The killed run had not saved its first checkpoint, so the old run's files, its log
    included, all go back: no `.*.overwritten-*` copy is left beside a log the killed run began."""
    out = tmp_path / "run"
    pid, old = killed_overwrite(out)
    (out / LOG).write_text('{"epoch": 0, "new": true}\n')  # the killed run wrote its first line
    notes = recover_checkpoints(out)
    assert len(notes) == 3 and any("replacing the one that run had begun" in n for n in notes)
    assert {name: (out / name).read_bytes() for name in OverwriteGuard.NAMES} == old
    assert names(out) == sorted(OverwriteGuard.NAMES)


def test_a_running_runs_files_set_aside_are_left_alone(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    aside = out / f".{LAST}.overwritten-{os.getpid()}"
    aside.write_bytes(b"in use")
    assert recover_checkpoints(out) == [] and names(out) == [aside.name]
