"""Faults, interruptions and bad files around `simgen build` and the dataset readers: each case
exits with the documented code, says what is wrong in exactly one line, and leaves what was on
disk byte-identical."""

import errno
import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from simgen.cli import main
from simgen.io import dataset as dataset_mod
from simgen.io import staging
from simgen.pipeline import build as build_mod

TINY = ["--rooms", "2", "--frames", "4", "--size", "96x72", "--sequences", "2", "--workers", "1",
        "--seed", "5", "--quiet"]


def tree_digest(root: Path) -> dict[str, str]:
    """Every file under root (hidden ones too) -> sha256; folders as empty entries."""
    digest = {}
    for path in sorted(Path(root).rglob("*")):
        rel = str(path.relative_to(root))
        digest[rel] = hashlib.sha256(path.read_bytes()).hexdigest() if path.is_file() else "dir"
    return digest


def one_error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


def exit_code(argv: list[str]) -> int:
    """main()'s return value, or the code of the SystemExit argparse raises for a bad flag."""
    try:
        return main(argv)
    except SystemExit as exc:
        return exc.code


def cli(args, cwd=None, **kw):
    env = {**os.environ, "PYOPENGL_PLATFORM": "egl"}
    return subprocess.Popen([sys.executable, "-m", "simgen.cli", *args], cwd=cwd, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


@pytest.fixture(scope="module")
def built(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("faults") / "scene"
    assert main(["build", *TINY, "--out", str(out)]) == 0
    return out


@pytest.fixture
def scene_copy(built, tmp_path) -> Path:
    copy = tmp_path / "scene"
    shutil.copytree(built, copy)
    return copy


# --- --overwrite replaces only what simgen built ------------------------------------------------


def test_overwrite_refuses_a_folder_simgen_did_not_build(tmp_path, capsys):
    x = tmp_path / "x"
    (x / "sub").mkdir(parents=True)
    (x / "notes.txt").write_text("hi\n")
    before = tree_digest(tmp_path)
    rc = main(["build", *TINY, "--out", str(x), "--overwrite"])
    line = one_error_line(capsys)
    assert rc == 2
    assert f"--overwrite: {x} is not a folder simgen built" in line
    assert tree_digest(tmp_path) == before


def test_overwrite_replaces_a_simgen_build(scene_copy, built, capsys):
    (scene_copy / "seq_00" / "rgb.txt").write_text("edited\n")
    rc = main(["build", *TINY, "--out", str(scene_copy), "--overwrite"])
    assert rc == 0, capsys.readouterr().err
    assert tree_digest(scene_copy) == tree_digest(built)
    assert [p.name for p in scene_copy.parent.iterdir()] == ["scene"]  # no staging, no trash


def test_overwrite_refuses_a_foreign_staging_folder(tmp_path, capsys):
    stage = tmp_path / ".out.partial"
    stage.mkdir()
    (stage / "mine.txt").write_text("not simgen's")
    before = tree_digest(tmp_path)
    rc = main(["build", *TINY, "--out", str(tmp_path / "out"), "--overwrite"])
    assert rc == 2
    assert "is not a staging folder simgen made" in one_error_line(capsys)
    assert tree_digest(tmp_path) == before


# --- locks, dead workers, --resume ----------------------------------------------------------------


def test_a_held_lock_refuses_a_second_writer_naming_its_pid(tmp_path, capsys):
    stage = tmp_path / ".out.partial"
    stage.mkdir()
    (stage / staging.BUILD_MARKER).write_text(staging.BUILD_MARKER_TEXT)
    holder = subprocess.Popen(
        [sys.executable, "-c",
         "import fcntl, os, sys, time\n"
         f"fd = os.open({str(stage / '.lock')!r}, os.O_RDWR | os.O_CREAT)\n"
         "fcntl.flock(fd, fcntl.LOCK_EX)\n"
         "os.write(fd, f'{os.getpid()}\\n'.encode())\n"
         "print('locked', flush=True)\n"
         "time.sleep(60)\n"], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline() == "locked\n"
        before = tree_digest(tmp_path)
        rc = main(["build", *TINY, "--out", str(tmp_path / "out"), "--resume"])
        line = one_error_line(capsys)
        assert rc == 2
        assert f"another simgen build (pid {holder.pid}) is writing {stage}" in line
        assert tree_digest(tmp_path) == before
    finally:
        holder.kill()
        holder.wait()


def test_two_builds_into_one_out_at_once(tmp_path):
    """Whichever wins, and however fast it is: the loser either gives up while the winner still
    holds the lock (naming its pid) or finds the folder it published, even when the winner
    publishes while the loser waits for the lock."""
    args = ["build", *TINY, "--frames", "24", "--out", "out"]
    procs = [cli(args, cwd=tmp_path) for _ in range(2)]
    results = [(p, *p.communicate(timeout=300)) for p in procs]
    codes = sorted(p.returncode for p, _, _ in results)
    assert codes == [0, 2], [(p.returncode, err) for p, _, err in results]
    (winner, _, _), = [r for r in results if r[0].returncode == 0]
    (_, _, loser_err), = [r for r in results if r[0].returncode == 2]
    lines = loser_err.strip().splitlines()
    assert len(lines) == 1, loser_err
    assert lines[0].startswith((
        f"simgen build: error: another simgen build (pid {winner.pid}) is writing .out.partial:",
        "simgen build: error: output folder exists: out (")), lines[0]
    for seq in ("seq_00", "seq_01"):
        for name in ("rgb.txt", "depth.txt", "groundtruth.txt"):
            rows = [ln for ln in (tmp_path / "out" / seq / name).read_text().splitlines()
                    if not ln.startswith("#")]
            assert len(rows) == 24, (seq, name, len(rows))
        assert len((tmp_path / "out" / seq / "frames.jsonl").read_text().splitlines()) == 24
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]  # no .partial, no .old
    assert not (tmp_path / "out" / staging.LOCK_NAME).exists()
    assert staging.is_simgen_build(tmp_path / "out")


def _children(pid: int) -> list[int]:
    import psutil

    return [c.pid for c in psutil.Process(pid).children(recursive=True)]


def _alive(pid: int) -> bool:
    import psutil

    try:
        return psutil.Process(pid).status() != psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return False


def test_sigkill_mid_render_then_resume_matches_an_uninterrupted_build(tmp_path):
    frames = 30
    args = ["build", *TINY, "--frames", str(frames), "--workers", "2"]
    ref = cli([*args, "--out", "ref"], cwd=tmp_path)
    assert ref.wait(timeout=300) == 0, ref.stderr.read()
    main_proc = cli([*args, "--out", "out"], cwd=tmp_path)
    stage = tmp_path / ".out.partial"
    deadline = time.monotonic() + 240
    while len(list(stage.glob("seq_0*/rgb/*.png"))) < 6:
        assert main_proc.poll() is None and time.monotonic() < deadline, "build ended too soon"
        time.sleep(0.05)
    workers = _children(main_proc.pid)
    assert workers, "the build renders its two sequences in worker processes"
    main_proc.send_signal(signal.SIGKILL)
    main_proc.wait()
    deadline = time.monotonic() + 20
    while any(_alive(pid) for pid in workers):
        assert time.monotonic() < deadline, "render workers outlived the killed build"
        time.sleep(0.1)
    assert len(list(stage.glob("seq_0*/rgb/*.png"))) < 2 * frames
    resumed = cli([*args, "--out", "out", "--resume"], cwd=tmp_path)
    _, err = resumed.communicate(timeout=300)
    assert resumed.returncode == 0, err
    for seq in ("seq_00", "seq_01"):
        for name in ("rgb.txt", "depth.txt", "groundtruth.txt", "frames.jsonl"):
            rows = [ln for ln in (tmp_path / "out" / seq / name).read_text().splitlines()
                    if not ln.startswith("#")]
            assert len(rows) == frames, (seq, name, len(rows))
    assert tree_digest(tmp_path / "out") == tree_digest(tmp_path / "ref")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out", "ref"]


def _interrupt_at(monkeypatch, seq_name: str, index: int):
    real = build_mod.SequenceWriter.write_frame

    def write_frame(self, i, *a, **k):
        if self.folder.name == seq_name and i == index:
            raise KeyboardInterrupt
        return real(self, i, *a, **k)

    monkeypatch.setattr(build_mod.SequenceWriter, "write_frame", write_frame)
    return real


def test_resume_repairs_every_list_to_the_frames_on_disk(tmp_path, built, monkeypatch, capsys):
    out = tmp_path / "out"
    real = _interrupt_at(monkeypatch, "seq_01", 2)
    assert main(["build", *TINY, "--out", str(out)]) == 130
    assert one_error_line(capsys) == "simgen build: interrupted"
    monkeypatch.setattr(build_mod.SequenceWriter, "write_frame", real)
    stage = tmp_path / ".out.partial"
    done, partial = stage / "seq_00", stage / "seq_01"
    assert (done / staging.COMPLETE_MARKER).exists()
    # What a second writer or a torn write leaves: duplicated records, lists out of step.
    lines = (done / "frames.jsonl").read_text().splitlines(keepends=True)
    (done / "frames.jsonl").write_text("".join(lines + lines[:2]))
    (done / "rgb.txt").write_text((done / "rgb.txt").read_text() * 2)
    (done / "groundtruth.txt").write_text("# truncated\n")
    (done / "depth.txt").unlink()
    first = (partial / "frames.jsonl").read_text().splitlines(keepends=True)[0]
    with open(partial / "frames.jsonl", "a") as f:
        f.write(first + '{"index": 2, "timest')
    assert main(["build", *TINY, "--out", str(out), "--resume"]) == 0
    assert tree_digest(out) == tree_digest(built)


def test_stale_lock_of_a_dead_build_is_taken_over(tmp_path, built, monkeypatch, capsys):
    out = tmp_path / "out"
    real = _interrupt_at(monkeypatch, "seq_00", 1)
    assert main(["build", *TINY, "--out", str(out)]) == 130
    monkeypatch.setattr(build_mod.SequenceWriter, "write_frame", real)
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    (tmp_path / ".out.partial" / staging.LOCK_NAME).write_text(f"{dead.pid}\n")
    assert main(["build", *TINY, "--out", str(out), "--resume"]) == 0, capsys.readouterr().err
    assert tree_digest(out) == tree_digest(built)


def test_corrupt_staging_scene_json_on_resume(tmp_path, monkeypatch, capsys):
    out = tmp_path / "out"
    real = _interrupt_at(monkeypatch, "seq_00", 1)
    assert main(["build", *TINY, "--out", str(out)]) == 130
    monkeypatch.setattr(build_mod.SequenceWriter, "write_frame", real)
    capsys.readouterr()
    for bad, message in ((b'{"format": "simgen-scene/1",\n "config": {', "corrupt JSON at line 2"),
                         (b"\xff\xfe{}", "not UTF-8 text"), (b"[1, 2]", "no 'config' object")):
        (tmp_path / ".out.partial" / "scene.json").write_bytes(bad)
        before = tree_digest(tmp_path)
        rc = main(["build", *TINY, "--out", str(out), "--resume"])
        line = one_error_line(capsys)
        assert rc == 2
        assert "scene.json" in line and message in line and "--overwrite" in line, line
        assert tree_digest(tmp_path) == before


# --- disks ------------------------------------------------------------------------------------------


def test_out_under_a_file(tmp_path, capsys):
    (tmp_path / "afile").write_text("x")
    before = tree_digest(tmp_path)
    rc = main(["build", *TINY, "--out", str(tmp_path / "afile" / "deeper" / "out")])
    line = one_error_line(capsys)
    assert rc == 2
    assert f"is under a file, not a folder: {tmp_path / 'afile'}" in line
    assert tree_digest(tmp_path) == before


@pytest.mark.parametrize("out", [".", "..", "sub/.."])
def test_out_must_name_a_folder(tmp_path, capsys, monkeypatch, out):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "sub").mkdir()
    before = tree_digest(tmp_path)
    rc = main(["build", *TINY, "--out", out, "--overwrite"])
    assert rc == 2
    assert f"--out: {out!r} does not name a folder" in one_error_line(capsys)
    assert tree_digest(tmp_path) == before


def _read_only_folder(tmp_path: Path) -> Path:
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o555)
    if os.access(folder, os.W_OK):  # root ignores modes: use a read-only mount if there is one
        folder = Path("/proc/sys")
        if not folder.is_dir() or os.access(folder, os.W_OK):
            pytest.skip("no read-only folder available")
    return folder


def test_out_on_a_read_only_disk(tmp_path, capsys):
    folder = _read_only_folder(tmp_path)
    before = tree_digest(tmp_path)
    rc = main(["build", *TINY, "--out", str(folder / "out")])
    line = one_error_line(capsys)
    assert rc == 2
    assert f"--out: cannot write under {folder} (read-only or no permission)" in line
    assert tree_digest(tmp_path) == before


def _fail_frame_writes(monkeypatch, error, after: int = 0) -> None:
    """Make the dataset writer's frame files (opened "wb") raise `error(path)` once `after` of
    them are written; monkeypatch.undo() or the test's end restores open."""
    written = []

    def open_or_fail(path, mode="r", *args, **kwargs):
        if mode == "wb" and str(path).endswith(".png"):
            if len(written) == after:
                raise error(path)
            written.append(path)
        return open(path, mode, *args, **kwargs)

    monkeypatch.setattr(dataset_mod, "open", open_or_fail, raising=False)


def test_full_disk_keeps_a_resumable_staging_folder(tmp_path, built, monkeypatch, capsys):
    out = tmp_path / "out"
    _fail_frame_writes(monkeypatch, lambda path: OSError(errno.ENOSPC, "No space left on device",
                                                         str(path)), after=7)
    rc = main(["build", *TINY, "--out", str(out)])
    line = one_error_line(capsys)
    stage = tmp_path / ".out.partial"
    assert rc == 2
    assert line.startswith("simgen build: error: disk full writing ") and str(stage) in line
    assert "rerun with --resume" in line
    monkeypatch.undo()
    assert main(["build", *TINY, "--out", str(out), "--resume"]) == 0
    assert tree_digest(out) == tree_digest(built)


def test_an_os_error_is_one_line_naming_the_path(tmp_path, monkeypatch, capsys):
    _fail_frame_writes(monkeypatch, lambda path: PermissionError(errno.EACCES, "Permission denied",
                                                                 str(path)))
    rc = main(["build", *TINY, "--out", str(tmp_path / "out")])
    line = one_error_line(capsys)
    assert rc == 2
    assert "cannot write " in line and "000000.png: Permission denied" in line


# --- bounds and empty scenes ----------------------------------------------------------------------


@pytest.mark.parametrize("flag, value, message", [
    ("--frames", "10000000000", "argument --frames: 10000000000 is outside 2..100000"),
    ("--seed", "-1", "argument --seed: -1 is outside 0..4294967295"),
    ("--sequences", "100000", "argument --sequences: 100000 is outside 1..64"),
    ("--workers", "100000", "argument --workers: 100000 is outside 1..64"),
    ("--size", "5000x5000", "--size: 5000x5000 is outside 64x48 .. 4096x4096"),
    ("--rooms", "99", "--rooms: 99 is outside 1..32"),
])
def test_numeric_flags_are_bounded_before_any_work(tmp_path, capsys, flag, value, message):
    t0 = time.monotonic()
    assert exit_code(["build", "--out", str(tmp_path / "out"), flag, value]) == 2
    assert message in one_error_line(capsys)
    assert time.monotonic() - t0 < 30  # refused before generating anything
    assert list(tmp_path.iterdir()) == []


def test_a_scene_with_no_instances_says_so(tmp_path, capsys):
    preset = tmp_path / "empty.toml"
    preset.write_text("rooms = 2\n[[room_programs]]\ntype = 'office'\nsize = [[7.0, 8.0], [6.0, 7.0]]\n")
    rc = main(["build", *TINY, "--preset", str(preset), "--out",
               str(tmp_path / "out")])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    assert "0 instances" in captured.out
    assert "warning: the scene has 0 instances" in captured.out
    assert json.loads((tmp_path / "out" / "scene.json").read_text())["instances"] == []


# --- the readers: camera.json, groundtruth.txt, rgb.txt, frames.jsonl, scene.json --------------


def _set_json(path: Path, key: str, value_text: str) -> None:
    data = json.loads(path.read_text())
    data[key] = "__VALUE__"
    path.write_text(json.dumps(data).replace('"__VALUE__"', value_text))


def _replace_line(path: Path, number: int, new: str) -> None:
    lines = path.read_text().splitlines(keepends=True)
    lines[number - 1] = new + "\n"
    path.write_text("".join(lines))


READER_FAULTS = {
    "camera fx abc": (lambda s: _set_json(s / "seq_00/camera.json", "fx", '"abc"'),
                      "seq_00/camera.json: fx: 'abc' is not a number"),
    "camera fx 0": (lambda s: _set_json(s / "seq_00/camera.json", "fx", "0"),
                    "seq_00/camera.json: fx: 0 is outside (0, 1e+06]"),
    "camera fy NaN": (lambda s: _set_json(s / "seq_00/camera.json", "fy", "NaN"),
                      "seq_00/camera.json: non-finite number NaN"),
    "camera cx 1e400": (lambda s: _set_json(s / "seq_00/camera.json", "cx", "1e400"),
                        "seq_00/camera.json: cx: inf is not finite"),
    "camera width 0.5": (lambda s: _set_json(s / "seq_00/camera.json", "width", "0.5"),
                         "seq_00/camera.json: width: 0.5 is not an integer"),
    "camera not an object": (lambda s: (s / "seq_00/camera.json").write_text("[]"),
                             "seq_00/camera.json: expected a JSON object, got list"),
    "groundtruth nan": (lambda s: _replace_line(s / "seq_00/groundtruth.txt", 4,
                                                "0.033333 nan 0 0 0 0 0 1"),
                        "seq_00/groundtruth.txt line 4: tx: 'nan' is not finite"),
    "groundtruth short row": (lambda s: _replace_line(s / "seq_00/groundtruth.txt", 3, "0.0 1 2"),
                              "seq_00/groundtruth.txt line 3: expected 8 fields"),
    "groundtruth zero quaternion": (lambda s: _replace_line(s / "seq_00/groundtruth.txt", 3,
                                                            "0.0 1 2 3 0 0 0 0"),
                                    "groundtruth.txt line 3: qx qy qz qw: the quaternion has zero"),
    "rgb.txt escapes": (lambda s: _replace_line(s / "seq_00/rgb.txt", 3, "0.000000 ../../x.png"),
                        "seq_00/rgb.txt line 3: filename '../../x.png' points outside"),
    "depth.txt absolute": (lambda s: _replace_line(s / "seq_00/depth.txt", 4, "0.033333 /etc/passwd"),
                           "seq_00/depth.txt line 4: filename '/etc/passwd' points outside"),
    "rgb.txt inf stamp": (lambda s: _replace_line(s / "seq_00/rgb.txt", 3, "inf rgb/000000.png"),
                          "seq_00/rgb.txt line 3: timestamp: 'inf' is not finite"),
    "frames.jsonl torn": (lambda s: _replace_line(s / "seq_00/frames.jsonl", 2, '{"index": 1, "po'),
                          "seq_00/frames.jsonl line 2: malformed JSON"),
    "frames.jsonl not an object": (lambda s: _replace_line(s / "seq_00/frames.jsonl", 1, "7"),
                                   "seq_00/frames.jsonl line 1: expected a JSON object, got int"),
    "frames.jsonl index": (lambda s: _replace_line(s / "seq_00/frames.jsonl", 2, '{"index": 5}'),
                           "seq_00/frames.jsonl line 2: index: 5, expected 1"),
    "scene.json not UTF-8": (lambda s: (s / "scene.json").write_bytes(b'{"a": "\xe9"}'),
                             "scene.json: not UTF-8 text (byte 7)"),
    "scene.json corrupt": (lambda s: (s / "scene.json").write_text('{"instances": [\n'),
                           "scene.json: malformed JSON at line 2"),
    "scene.json instances": (lambda s: (s / "scene.json").write_text('{"instances": 3}'),
                             "scene.json: instances: expected a list"),
}


@pytest.mark.parametrize("case", sorted(READER_FAULTS))
def test_readers_refuse_bad_files_in_one_line(scene_copy, tmp_path, capsys, case):
    """Through `simgen reid`, which reads every file of the dataset it is given."""
    corrupt, message = READER_FAULTS[case]
    corrupt(scene_copy)
    before = tree_digest(tmp_path)
    rc = main(["reid", str(scene_copy), "--out", str(tmp_path / "reid"), "--quiet"])
    line = one_error_line(capsys)
    assert rc == 2
    assert message in line, line
    assert tree_digest(tmp_path) == before


@pytest.mark.parametrize("case", ["frames.jsonl torn", "groundtruth nan", "camera fx 0",
                                  "rgb.txt escapes"])
def test_localize_refuses_bad_files_in_one_line(scene_copy, tmp_path, capsys, case):
    corrupt, message = READER_FAULTS[case]
    corrupt(scene_copy)
    before = tree_digest(tmp_path)
    rc = main(["localize", str(scene_copy), "--embedder", "oracle", "--out",
               str(tmp_path / "loc"), "--quiet"])
    line = one_error_line(capsys)
    assert rc == 2
    assert message in line, line
    assert tree_digest(tmp_path) == before
