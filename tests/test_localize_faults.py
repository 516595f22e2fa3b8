"""Faults of `simgen localize`: two writers of one --out, frame files that are not regular files
of the dataset (a FIFO, a device, a folder, a link leading outside it, one too large),
embedders that give NaN, and a --feature-threads above the CPUs. Each is one line, exit 2, and
nothing of another run is lost."""

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from writer_race import second_while_first_holds, two_at_once

from simgen import cli
from simgen.errors import UserError
from simgen.io.dataset import CameraModel
from simgen_eval import embedders as E
from simgen_eval.synthetic import write_box_dataset

LOCALIZE = ["--map-every", "4", "--query-every", "8", "--query-offset", "2", "--k-best", "2",
            "--quiet"]
HANG_S = 90  # a run that blocks on a frame file is stopped here (the fixed one exits in seconds)


@pytest.fixture(scope="module")
def boxds(tmp_path_factory):
    return write_box_dataset(tmp_path_factory.mktemp("boxds") / "scene", frames=24,
                             camera=CameraModel.from_fov(200, 150, 70.0))


def _command(dataset: Path, out: Path, *embedders: str) -> list[str]:
    return [sys.executable, "-m", "simgen.cli", "localize", str(dataset), "--embedder",
            *(embedders or ("oracle",)), *LOCALIZE, "--out", str(out)]


def _one_line(text: str) -> str:
    lines = text.strip().splitlines()
    assert len(lines) == 1, lines
    return lines[0]


def _queries(out: Path) -> int:
    return len(json.loads((out / "results.json").read_text())["queries"])


# ---------------------------------------------------------------------------- one writer per --out


def test_a_second_writer_of_the_same_out_exits_2_naming_the_first(boxds, tmp_path):
    out = tmp_path / "loc"
    first, stdout, stderr, second = second_while_first_holds(
        _command(boxds, out, "oracle", "random", "colorhist"), _command(boxds, out),
        out / ".lock")
    assert second.returncode == 2
    line = _one_line(second.stderr)
    assert f"another simgen localize (pid {first.pid}) is writing {out}" in line
    assert "wrote" not in second.stdout
    assert first.returncode == 0, stderr[-2000:]
    assert f"wrote {out / 'results.json'}" in stdout
    assert _queries(out) == 3 * 3  # the first's three embedders: nothing of it lost
    assert not (out / ".lock").exists()


def test_two_writers_at_once_one_wins_and_the_other_exits_2(boxds, tmp_path):
    out = tmp_path / "loc"
    winner, won, lost_out, line = two_at_once(_command(boxds, out))
    # the loser met the winner's lock, or came after it had written its results
    assert f"(pid {winner.pid}) is writing" in line or "already holds results" in line, line
    assert "wrote" in won and "wrote" not in lost_out
    assert _queries(out) == 3
    assert not (out / ".lock").exists()


def test_a_writer_that_outwaits_the_holder_takes_the_lock(tmp_path):
    """The holder finishes (removing its lock file) while the next writer waits for it: that
    one takes a fresh lock instead of failing (it then finds the holder's results)."""
    import threading

    from simgen.io.staging import StageLock
    from simgen_eval.runs import output_lock

    out = tmp_path / "loc"
    out.mkdir()
    held = StageLock.acquire(out, writer="test")

    def finish() -> None:
        time.sleep(0.2)
        (out / ".lock").unlink()
        held.release()

    holder = threading.Thread(target=finish)
    holder.start()
    with output_lock(out):
        assert (out / ".lock").read_text().strip() == str(os.getpid())
    holder.join()
    assert list(out.iterdir()) == []  # the lock went with the block; `out` was not made here


# ---------------------------------------------------------------------------- frame files


def _broken_copy(boxds: Path, tmp_path: Path) -> tuple[Path, Path]:
    """A copy of the dataset and the path of its first map frame's colour image (removed)."""
    copy = tmp_path / "scene"
    shutil.copytree(boxds, copy)
    frame = copy / "seq_00" / "rgb" / sorted(os.listdir(copy / "seq_00" / "rgb"))[0]
    frame.unlink()
    return copy, frame


def _refused(dataset: Path, out: Path, frame: Path) -> str:
    """Run localize in a process that is stopped if it hangs; its one-line error."""
    proc = subprocess.run(_command(dataset, out), capture_output=True, text=True, timeout=HANG_S)
    assert proc.returncode == 2, proc.stderr[-2000:]
    line = _one_line(proc.stderr)
    assert str(frame) in line
    assert not out.exists()
    return line


def test_a_fifo_frame_is_refused_without_blocking(boxds, tmp_path):
    dataset, frame = _broken_copy(boxds, tmp_path)
    os.mkfifo(frame)
    assert "is a FIFO, not a regular file" in _refused(dataset, tmp_path / "loc", frame)


def test_a_frame_linked_to_a_device_is_refused(boxds, tmp_path):
    dataset, frame = _broken_copy(boxds, tmp_path)
    frame.symlink_to("/dev/zero")
    assert "leads outside the dataset" in _refused(dataset, tmp_path / "loc", frame)


def test_a_frame_linked_outside_the_dataset_is_refused(boxds, tmp_path):
    dataset, frame = _broken_copy(boxds, tmp_path)
    outside = tmp_path / "elsewhere.png"
    shutil.copy(boxds / frame.relative_to(dataset), outside)  # a readable image, elsewhere
    frame.symlink_to(outside)
    line = _refused(dataset, tmp_path / "loc", frame)
    assert f"leads outside the dataset {dataset} (to {outside})" in line


def test_frame_files_must_be_regular_bounded_files_inside_the_dataset(tmp_path):
    from simgen_eval.perception import MAX_FRAME_BYTES, check_frame_file

    dataset = tmp_path / "scene"
    (dataset / "seq_00" / "rgb").mkdir(parents=True)
    frame = dataset / "seq_00" / "rgb" / "000000.png"
    frame.mkdir()
    with pytest.raises(UserError, match=f"^frame file {frame} is a folder, not a regular file$"):
        check_frame_file(frame, dataset)
    frame.rmdir()
    with open(frame, "wb") as f:
        f.truncate(MAX_FRAME_BYTES + 1)  # sparse: nothing written
    with pytest.raises(UserError, match=f"is {MAX_FRAME_BYTES + 1} bytes, more than a frame"):
        check_frame_file(frame, dataset)
    os.truncate(frame, MAX_FRAME_BYTES)
    check_frame_file(frame, dataset)
    inside = dataset / "seq_00" / "rgb" / "000001.png"
    inside.symlink_to(frame)  # a link that stays inside the dataset is read
    check_frame_file(inside, dataset)
    check_frame_file(dataset / "seq_00" / "rgb" / "missing.png", dataset)  # the reader says so


# ---------------------------------------------------------------------------- non-finite embeddings

NAN = "nan-test"


class _NanEmbedder(E.Embedder):
    """NaN rows for every observation of the sequences in `bad` (all of them when empty)."""

    dim = 4
    name = NAN

    def __init__(self, argument=None, seed: int = 0) -> None:
        self.bad = set(argument.split(",")) if argument else set()

    def embed(self, objects):
        rows = np.tile(np.float32([1, 0, 0, 0]), (len(objects), 1))
        for i, o in enumerate(objects):
            if not self.bad or o.sequence in self.bad:
                rows[i] = np.nan
        return rows


@pytest.fixture
def nan_embedder():
    E.register_embedder(NAN, label="NaN", summary="NaN rows (tests/test_localize_faults.py)",
                        argument="SEQS")(_NanEmbedder)
    yield NAN
    E.unregister_embedder(NAN)


@pytest.mark.parametrize("where, spec, protocol", [
    ("map", f"{NAN}:seq_00", "same"),  # NaN in the map: before its clustering
    ("query", f"{NAN}:seq_01", "cross"),  # a finite map, NaN queries
])
def test_non_finite_embeddings_are_one_line_naming_the_embedder(nan_embedder, boxds, tmp_path,
                                                                capsys, where, spec, protocol):
    out = tmp_path / "loc"
    code = cli.main(["localize", str(boxds), "--embedder", spec, "--protocol", protocol,
                     *LOCALIZE, "--out", str(out)])
    assert code == 2, where
    line = _one_line(capsys.readouterr().err)
    assert f"embedder {spec} gave embeddings that are not finite" in line
    seq = spec.split(":")[1]
    assert f"of {seq})" in line
    assert not out.exists()


def test_messages_name_the_embedder_and_a_dator_checkpoint():
    assert E.embedder_name(E.OracleEmbedder()) == "oracle"

    class Plugin:
        def embed(self, objects):
            return np.zeros((len(objects), 2))

    assert E.embedder_name(Plugin()) == "Plugin"
    with pytest.raises(UserError, match=r"^embedder dator:ckpt/last\.pt gave embeddings that are "
                                        r"not finite \(NaN or infinity\) for 0 of 0 objects"):
        E.check_finite_embeddings(np.full((1, 3), np.inf), [], "dator:ckpt/last.pt")


# ---------------------------------------------------------------------------- --feature-threads


def test_feature_threads_above_the_cpus_is_one_line_naming_the_flag(boxds, tmp_path, capsys):
    from simgen.threads import available_cpus

    cpus = available_cpus()
    if cpus >= 64:
        pytest.skip("the flag's range (at most 64) already bounds it on this machine")
    out = tmp_path / "loc"
    assert cli.main(["localize", str(boxds), "--embedder", "oracle", *LOCALIZE,
                     "--feature-threads", str(cpus + 1), "--out", str(out)]) == 2
    line = _one_line(capsys.readouterr().err)
    assert f"--feature-threads: {cpus + 1} is more than the {cpus} CPUs" in line
    assert not out.exists()
    assert cli.main(["localize", str(boxds), "--embedder", "oracle", *LOCALIZE,
                     "--feature-threads", str(cpus), "--out", str(out)]) == 0
