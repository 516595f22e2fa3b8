"""`simgen reid` under faults: killed exports, sets with no crops, malformed meta.json, flags.

Each case checks the exit code, the one-line message and that files on disk are as before."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from pids import dead_pid
from test_reid_export import all_files, make_scene

from simgen.errors import UserError
from simgen.export.reid import clean_stale, process_alive
from simgen.export.reid_folders import REID_MARKER, REID_MARKER_TEXT
from simgen.export.reid_format import SPLITS, read_meta

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def scene(tmp_path_factory) -> Path:
    return make_scene(tmp_path_factory.mktemp("faults") / "scene")


def simgen(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run([sys.executable, "-m", "simgen.cli", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=300)


def one_error_line(result: subprocess.CompletedProcess, match: str) -> str:
    lines = result.stderr.strip().splitlines()
    assert result.returncode == 2, result.stderr
    assert len(lines) == 1 and lines[0].startswith("simgen reid: error: "), result.stderr
    assert match in lines[0], lines[0]
    return lines[0]


def test_quiet_and_hidden_no_progress(scene, tmp_path):
    quiet = simgen("reid", str(scene), "--out", "A", "--min-pixels", "50", "--quiet", cwd=tmp_path)
    assert quiet.returncode == 0 and quiet.stderr == "", quiet.stderr  # no progress bars
    old = simgen("reid", str(scene), "--out", "B", "--min-pixels", "50", "--no-progress",
                 cwd=tmp_path)
    assert old.returncode == 0 and old.stderr == ""
    assert all_files(tmp_path / "A") == all_files(tmp_path / "B")
    loud = simgen("reid", str(scene), "--out", "C", "--min-pixels", "50", cwd=tmp_path)
    assert "reid scene/seq_00" in loud.stderr  # progress is on by default
    helptext = simgen("reid", "--help", cwd=tmp_path).stdout
    assert "--quiet" in helptext and "--no-progress" not in helptext


def test_stale_partials_of_dead_processes_are_cleaned(scene, tmp_path):
    dead = tmp_path / ".R.partial"  # what an export killed mid-way leaves: marked, lock not held
    (dead / "_staging").mkdir(parents=True)
    (dead / REID_MARKER).write_text(REID_MARKER_TEXT)
    (dead / ".lock").write_text(f"{dead_pid()}\n")
    (dead / "_staging" / "half.png").write_bytes(b"x")
    other = tmp_path / ".S.partial"  # another set's: left alone
    other.mkdir()
    (other / REID_MARKER).write_text(REID_MARKER_TEXT)
    result = simgen("reid", str(scene), "--out", "R", "--min-pixels", "50", "--quiet",
                    cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert not dead.exists() and other.is_dir()
    assert read_meta(tmp_path / "R")["format"] == "simgen-reid"
    assert not (tmp_path / "R" / ".lock").exists() and not (tmp_path / "R" / "_staging").exists()


def test_interrupted_swap_puts_the_old_set_back(scene, tmp_path):
    # Killed between moving the old set aside and moving the new one in: R is missing and
    # .R.old-PID holds the complete old set.
    first = simgen("reid", str(scene), "--out", "R", "--min-pixels", "50", "--quiet", cwd=tmp_path)
    assert first.returncode == 0
    before = all_files(tmp_path / "R")
    (tmp_path / "R").rename(tmp_path / f".R.old-{dead_pid()}")
    assert clean_stale(tmp_path / "R")
    assert all_files(tmp_path / "R") == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["R"]


def test_sigkilled_export_leaves_nothing_after_the_next_run(scene, tmp_path):
    big = tmp_path / "big"
    shutil.copytree(scene, big)
    for n in range(2, 6):
        shutil.copytree(big / "seq_00", big / f"seq_{n:02d}")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    args = [sys.executable, "-m", "simgen.cli", "reid", str(big), "--out", "R", "--quiet",
            "--frame-step", "1", "--min-pixels", "50"]
    proc = subprocess.Popen(args, cwd=tmp_path, env=env)
    deadline = time.monotonic() + 120
    partial = []
    while time.monotonic() < deadline and proc.poll() is None:
        partial = [p for p in tmp_path.glob(".R.partial") if any(p.rglob("*.png"))]
        if partial:
            break
        time.sleep(0.005)
    assert partial, "the export finished before it could be killed"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert partial[0].is_dir() and not process_alive(proc.pid)
    result = subprocess.run(args, cwd=tmp_path, env=env, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["R", "big"]


def test_no_crops_is_refused_and_writes_nothing(scene, tmp_path):
    (tmp_path / "keep").mkdir()
    result = simgen("reid", str(scene), "--out", "new/deeper/R", "--min-pixels", "100000", "--quiet",
                    cwd=tmp_path)
    one_error_line(result, "no crops: every sampled view was dropped")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep"]  # not even the parents


def test_no_crops_keeps_an_existing_set(scene, tmp_path):
    assert simgen("reid", str(scene), "--out", "R", "--min-pixels", "50", "--quiet",
                  cwd=tmp_path).returncode == 0
    before = all_files(tmp_path / "R")
    result = simgen("reid", str(scene), "--out", "R", "--min-pixels", "100000", "--overwrite", "--quiet",
                    cwd=tmp_path)
    one_error_line(result, "no crops")
    assert all_files(tmp_path / "R") == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["R"]


@pytest.mark.parametrize(("text", "match"), [
    ("[]", "expected an object, got list"),
    ('"set"', "expected an object, got str"),
    ('{"depth_scale": "abc"}', "depth_scale must be a number in (0, 1e6]"),
    ('{"depth_scale": 0}', "depth_scale must be a number in (0, 1e6]"),
    ('{"depth_scale": true}', "depth_scale must be a number"),
    ('{"depth_scale": NaN}', "non-finite number NaN"),
    ('{"depth_scale": 5000, "x": -Infinity}', "non-finite number -Infinity"),
    ('{"depth_scale": 1e999}', "non-finite number 1e999"),
    ('{"sources": {}}', "sources must be a list"),
    ('{"sources": [{"cameras": []}]}', "sources[0] must be an object"),
    ("{", "corrupt meta.json"),
])
def test_malformed_meta(tmp_path, text, match):
    for split in SPLITS:
        (tmp_path / split).mkdir()
    (tmp_path / "meta.json").write_text(text)
    before = all_files(tmp_path)
    with pytest.raises(UserError) as info:
        read_meta(tmp_path)
    assert match in str(info.value) and "\n" not in str(info.value)
    assert all_files(tmp_path) == before


def test_meta_not_utf8(tmp_path):
    (tmp_path / "meta.json").write_bytes(b'{"depth_scale": "\xff"}')
    with pytest.raises(UserError, match="not UTF-8"):
        read_meta(tmp_path)


def test_meta_of_a_real_set_reads(scene, tmp_path):
    assert simgen("reid", str(scene), "--out", "R", "--min-pixels", "50", "--quiet",
                  cwd=tmp_path).returncode == 0
    meta = read_meta(tmp_path / "R")
    assert meta["depth_scale"] == 5000.0 and json.loads((tmp_path / "R" / "meta.json").read_text())


# ------------------------------------------------------------------ bounded options (issue 10.7)

BAD_FLAGS = [
    (["--seed", "-1"], "argument --seed: -1 is outside 0..4294967295"),
    (["--seed", "99999999999999999999"], "argument --seed: 99999999999999999999 is outside"),
    (["--triplets-per-anchor", "1000000000"],
     "--triplets-per-anchor: 1000000000 is outside [0, 100]"),
    (["--triplets-per-anchor", "-1"], "--triplets-per-anchor: -1 is outside [0, 100]"),
    (["--min-pixels", "0"], "--min-pixels: 0 is outside [1, 16777216]"),
    (["--min-pixels", "16777217"], "--min-pixels: 16777217 is outside [1, 16777216]"),
    (["--frame-step", "100001"], "--frame-step: 100001 is outside [1, 100000]"),
    (["--margin", "2.5"], "--margin: 2.5 is outside [0.0, 2.0]"),
    (["--margin", "nan"], "--margin: nan is not a finite number"),
    (["--max-border-cut", "inf"], "--max-border-cut: inf is not a finite number"),
    (["--test-fraction", "1.01"], "--test-fraction: 1.01 is outside [0.0, 1.0]"),
    (["--test-fraction", "-0.1"], "--test-fraction: -0.1 is outside [0.0, 1.0]"),
    (["--query-seq", "cam_1"], "--query-seq: sequence name must be seq_00 ... seq_99"),
    ([a for _ in range(101) for a in ("--query-seq", "seq_01")],
     "--query-seq: has 101 entries, allowed 1 to 100"),
]


@pytest.mark.parametrize(("flags", "match"), BAD_FLAGS, ids=lambda v: " ".join(v)[:40]
                         if isinstance(v, list) else None)
def test_numeric_flags_are_bounded_before_any_work(scene, tmp_path, capsys, flags, match):
    from simgen import cli

    (tmp_path / "R").mkdir()
    (tmp_path / "R" / "keep.txt").write_text("mine\n")
    before = all_files(tmp_path)
    for out in (tmp_path / "R", tmp_path / "new" / "R"):
        try:
            code = cli.main(["reid", str(scene), "--out", str(out), "--overwrite", "--quiet",
                             *flags])
        except SystemExit as exc:  # a flag argparse itself refuses
            code = exc.code
        lines = capsys.readouterr().err.strip().splitlines()
        assert code == 2 and len(lines) == 1 and lines[0].startswith("simgen reid: error: ")
        assert match in lines[0], lines[0]
    assert all_files(tmp_path) == before and sorted(p.name for p in tmp_path.iterdir()) == ["R"]


def test_the_bounds_themselves_are_accepted(scene, tmp_path, capsys):
    from simgen import cli

    code = cli.main(["reid", str(scene), "--out", str(tmp_path / "R"), "--quiet",
                     "--min-pixels", "50", "--triplets-per-anchor", "100", "--seed", "4294967295"])
    assert code == 0, capsys.readouterr().err
    meta = read_meta(tmp_path / "R")
    train = meta["counts"]["splits"]["bounding_box_train"]["crops"]
    assert meta["seed"] == 4294967295 and meta["config"]["triplets_per_anchor"] == 100
    # every train crop has a second view of its identity in this scene
    assert meta["triplets"]["count"] == 100 * train > 0


def test_python_api_checks_config_and_seed_naming_the_field(scene, tmp_path):
    from simgen.export.reid import ReidExportConfig, export_reid

    for config, seed, match in [(ReidExportConfig(triplets_per_anchor=10**9), 0,
                                 r"^triplets_per_anchor: 1000000000 is outside \[0, 100\]$"),
                                (ReidExportConfig(min_pixels=2.5), 0,
                                 r"^min_pixels: expected an integer, got 2.5$"),
                                (ReidExportConfig(query_sequences=()), 0,
                                 r"^query_sequences: has 0 entries, allowed 1 to 100$"),
                                (ReidExportConfig(), -1, r"^seed: -1 is outside 0\.\.4294967295$"),
                                (ReidExportConfig(), True, r"^seed: expected an integer")]:
        with pytest.raises(UserError, match=match):
            export_reid([scene], tmp_path / "R", config, seed=seed, progress=False)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(("line", "match"), [
    ("triplets_per_anchor = 1000", "reid.triplets_per_anchor: 1000 is outside [0, 100]"),
    ("test_fraction = 2.0", "reid.test_fraction: 2.0 is outside [0.0, 1.0]"),
    ("min_pixels = nan", "reid.min_pixels: expected an integer, got nan"),
    ("margin = inf", "reid.margin: inf is not a finite number"),
    ('query_sequences = ["cam"]', "reid.query_sequences: sequence name must be seq_00"),
])
def test_suite_reid_section_is_checked_by_the_same_rules(line, match):
    import tomllib

    from simgen_eval.regression.suite import parse_suite

    text = (ROOT / "eval" / "suites" / "ci.toml").read_text()
    text = text.replace("[reid]\n", f"[reid]\n{line}\n", 1)
    if line.startswith("query_sequences"):
        text = text.replace('query_sequences = ["seq_01"]\n', "", 1)
    with pytest.raises(UserError) as info:
        parse_suite(tomllib.loads(text), "ci")
    assert match in str(info.value) and "\n" not in str(info.value), str(info.value)
