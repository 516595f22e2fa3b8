"""bench/dataloader.py: its flags, checked before any work, and a tiny run of its own build that
writes the results files with both worker counts."""

from __future__ import annotations

import argparse
import importlib
import json

import pytest


@pytest.fixture
def script(monkeypatch, tmp_path):
    from bench import common

    monkeypatch.setattr(common, "RESULTS", tmp_path / "results")
    monkeypatch.chdir(tmp_path)
    return importlib.import_module("bench.dataloader")


def test_arguments(script, tmp_path):
    args = script.parse_args(["--rooms", "1", "--frames", "3", "--size", "64x48",
                              "--workers", "0,2,4", "--batch-size", "2"])
    assert args.workers == [0, 2, 4] and args.batch_size == 2 and args.passes == 3
    assert script.build_flags(args) == ["--rooms", "1", "--frames", "3", "--size", "64x48"]
    defaults = script.parse_args([])
    assert defaults.workers == [0, 2] and script.build_flags(defaults) == []
    assert defaults.out == tmp_path / "results"  # common.RESULTS, as monkeypatched
    assert script.worker_counts("0") == [0]
    for bad in ("0,x", "-1", "65"):
        with pytest.raises(argparse.ArgumentTypeError):
            script.worker_counts(bad)


@pytest.mark.parametrize(("argv", "message"), [
    (["--workers", "0,x"], "'0,x' is not a comma-separated list of integers"),
    (["--batch-size", "0"], "0 is outside 1..4096"),
    (["--rooms", "0"], "--rooms: 0 is outside 1..32"),
    (["--size", "big"], "--size: 'big' is not WIDTHxHEIGHT"),
    (["--scene", "x", "--rooms", "1"], "--scene reads a built folder"),
    (["--name", "../x"], "--name: '../x' is not a file stem"),
])
def test_bad_flags_are_one_line_before_any_work(script, argv, message, tmp_path, capsys):
    try:
        code = script.main(argv)
    except SystemExit as exc:  # argparse's own errors exit from the parser
        code = exc.code
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("bench/dataloader.py: error: ") and message in err[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_a_tiny_run_writes_both_worker_counts(script, tmp_path):
    out = tmp_path / "figures"
    assert script.main(["--rooms", "1", "--frames", "3", "--size", "64x48", "--passes", "1",
                        "--out", str(out)]) == 0
    results = json.loads((out / "dataloader.json").read_text())
    assert results["frames"] == 6 and results["size"] == [64, 48]
    assert results["dataset"] == "FrameDataset(scene 'scene', 2 sequences, 6 frames)"
    assert set(results["loaders"]) == {"0", "2"}
    for row in results["loaders"].values():
        assert len(row["seconds"]) == 1 and row["frames_per_s"] == pytest.approx(6 / row["seconds"][0])
    table = (out / "dataloader.md").read_text()
    assert "| workers | frames/s | seconds per pass |" in table and "| 2 |" in table
