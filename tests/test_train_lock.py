"""`simgen train` is the one writer of its --out: OUT/.lock (simgen.io.staging.output_lock) is held
for the whole run, a second writer exits 2 naming the live holder's pid and touches nothing, and a
lock left by a killed run does not block the next one. Real processes throughout."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from pids import dead_pid

from simgen.io.staging import LOCK_NAME, StageLock
from simgen_dator.checkpoint import read_checkpoint
from simgen_dator.cli import main as train_main
from simgen_dator.toyset import make_toy_reid_set

REPO = Path(__file__).resolve().parents[1]
BUSY = "another simgen train (pid {pid}) is writing {out}: wait for it to finish"

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def toy_root(tmp_path_factory):
    """Tiny's P = 8 identities, K = 4 views: 10 PK batches an epoch."""
    return make_toy_reid_set(tmp_path_factory.mktemp("toy_reid"), crops_per_id=40)


@pytest.fixture(scope="module")
def finished(toy_root, tmp_path_factory):
    """A finished 2-step tiny run: last.pt, best.pt, log.jsonl, loss.png."""
    out = tmp_path_factory.mktemp("finished")
    assert _train(toy_root, "--out", out, "--max-steps", "2", "--eval-every", "0") == 0
    return out


def _train(*args) -> int:
    """`python -m simgen_dator.cli ARGS --quiet` in this process."""
    return train_main([*map(str, args), "--quiet", "--threads", "1"])


def _start(toy_root: Path, out: Path, *args: str) -> subprocess.Popen:
    """`simgen train` in a process of its own."""
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    return subprocess.Popen(
        [sys.executable, "-m", "simgen.cli", "train", str(toy_root), "--out", str(out), "--quiet",
         "--threads", "1", *args],
        cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _copy_run(source: Path, out: Path) -> dict[str, bytes]:
    out.mkdir()
    for item in source.iterdir():
        (out / item.name).write_bytes(item.read_bytes())
    return _snapshot(out)


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def _epochs(out: Path) -> list[int]:
    return [json.loads(line)["epoch"] for line in (out / "log.jsonl").read_text().splitlines()]


def _one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def _wait_training(proc: subprocess.Popen, out: Path) -> None:
    """Until `proc` holds out/.lock and has written its first checkpoint: it is training."""
    deadline = time.monotonic() + 240
    while not ((out / "last.pt").is_file() and (out / LOCK_NAME).is_file()
               and (out / LOCK_NAME).read_text().strip() == str(proc.pid)):
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "training did not start"
        time.sleep(0.02)


def _stop(proc: subprocess.Popen, sig: int) -> tuple[int, str]:
    try:
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return proc.returncode, err


def test_a_held_lock_refuses_every_second_writer_and_nothing_is_touched(finished, toy_root,
                                                                         tmp_path, capsys):
    """A live writer holds OUT/.lock: a new run, --resume and --overwrite (another process, and
    this one) each exit 2 with one line naming its pid. Nothing in OUT changes, not even what a
    killed --overwrite run set aside: recovery waits for the lock too."""
    out = tmp_path / "ckpt"
    _copy_run(finished, out)
    aside = out / f".last.pt.overwritten-{dead_pid()}"
    aside.write_bytes((out / "last.pt").read_bytes())
    holder = StageLock.acquire(out, writer="test")
    try:
        before = _snapshot(out)
        proc = _start(toy_root, out, "--max-steps", "3")
        _, err = proc.communicate(timeout=300)
        assert proc.returncode == 2, err
        line = _one_line(err)
        assert line.startswith("simgen train: error: ")
        assert BUSY.format(pid=os.getpid(), out=out) in line
        for flags in ((), ("--resume",), ("--overwrite",)):
            assert _train(toy_root, "--out", out, "--max-steps", "3", *flags) == 2
            assert BUSY.format(pid=os.getpid(), out=out) in _one_line(capsys.readouterr().err)
        assert _snapshot(out) == before
    finally:
        holder.release()


def test_a_lock_file_of_a_dead_writer_is_taken_over(finished, toy_root, tmp_path, capsys):
    """OUT/.lock naming a dead pid, nobody holding it: --resume goes ahead, recovers what the
    killed run set aside, and removes the lock when it ends."""
    out = tmp_path / "ckpt"
    _copy_run(finished, out)
    dead = dead_pid()
    (out / LOCK_NAME).write_text(f"{dead}\n")
    os.replace(out / "best.pt", out / f".best.pt.overwritten-{dead}")
    assert _train(toy_root, "--out", out, "--max-steps", "3", "--resume") == 0
    assert "restored" in capsys.readouterr().err
    assert read_checkpoint(out / "last.pt")["global_step"] == 3
    assert sorted(p.name for p in out.iterdir()) == ["best.pt", "last.pt", "log.jsonl", "loss.png"]
    steps = [json.loads(line)["global_step"] for line in (out / "log.jsonl").read_text().splitlines()]
    assert steps == [2, 3]  # the old run's line, then the resumed one's


def test_a_refused_start_leaves_no_folder_behind(toy_root, tmp_path, capsys):
    """The lock makes --out (and its missing parents) and removes them when the run wrote
    nothing: a run refused after taking the lock leaves the disk as it was."""
    out = tmp_path / "new" / "ckpt"
    assert _train(toy_root, "--out", out, "--resume") == 2
    assert "nothing to resume" in _one_line(capsys.readouterr().err)
    assert list(tmp_path.iterdir()) == []


def test_ctrl_c_releases_the_lock(toy_root, tmp_path):
    out = tmp_path / "ckpt"
    proc = _start(toy_root, out, "--eval-every", "0")  # 60 epochs: stopped long before the end
    _wait_training(proc, out)
    code, err = _stop(proc, signal.SIGINT)
    assert code == 130, err
    assert err.strip().splitlines()[-1] == "simgen train: interrupted"
    assert not (out / LOCK_NAME).exists()
    step = read_checkpoint(out / "last.pt")["global_step"]
    assert _train(toy_root, "--out", out, "--max-steps", step + 1, "--resume") == 0


def test_a_killed_writers_stale_lock_does_not_block_the_next_run(toy_root, tmp_path):
    """SIGKILL leaves OUT/.lock with the dead pid in it (the kernel dropped its flock): the next
    run takes the lock over, and removes it at its end."""
    out = tmp_path / "ckpt"
    proc = _start(toy_root, out, "--eval-every", "0")
    _wait_training(proc, out)
    code, _ = _stop(proc, signal.SIGKILL)
    assert code == -signal.SIGKILL
    assert (out / LOCK_NAME).read_text().strip() == str(proc.pid)
    step = read_checkpoint(out / "last.pt")["global_step"]
    assert _train(toy_root, "--out", out, "--max-steps", step + 1, "--resume") == 0
    assert read_checkpoint(out / "last.pt")["global_step"] == step + 1
    assert not (out / LOCK_NAME).exists()


def test_two_runs_into_one_folder_at_once(toy_root, tmp_path):
    """The defect: both exited 0 and log.jsonl read 1,1,2,2. Now exactly one trains; the other
    exits 2 with one line: the winner's pid while it runs, or (when it came too late to see it
    running) the winner's checkpoints, which it does not touch."""
    out = tmp_path / "ckpt"
    procs = [_start(toy_root, out, "--epochs", "2", "--eval-every", "0") for _ in range(2)]
    results = []
    for proc in procs:
        stdout, err = proc.communicate(timeout=600)
        results.append((proc.returncode, stdout, err, proc.pid))
    assert sorted(code for code, *_ in results) == [0, 2], [r[2][-2000:] for r in results]
    (_, stdout, _, winner), = [r for r in results if r[0] == 0]
    (_, _, loser_err, _), = [r for r in results if r[0] == 2]
    line = _one_line(loser_err)
    assert (BUSY.format(pid=winner, out=out) in line
            or f"{out} already holds checkpoints (last.pt, best.pt); use --resume" in line), line
    assert _epochs(out) == [1, 2]
    assert read_checkpoint(out / "last.pt")["global_step"] == 20
    assert json.loads(stdout)["global_step"] == 20
    assert sorted(p.name for p in out.iterdir()) == ["best.pt", "last.pt", "log.jsonl", "loss.png"]
