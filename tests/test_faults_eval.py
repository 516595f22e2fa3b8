"""Faults in the evaluation front end (`simgen bench`, `simgen localize`): non-finite figures,
suite numbers out of range, an --out that is a file, non-finite poses. Each case checks the exit
code, that the error is one line naming what is wrong, and that existing files are unchanged."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from simgen import cli
from simgen.errors import UserError
from simgen_eval.pose_metrics import query_errors, summarize

SUITE_TOML = """
description = "fault suite"
[scenes]
preset = "default"
rooms = 1
seeds = [0]
sequences = 2
frames = 40
size = "160x120"
[localize]
embedders = ["oracle", "colorhist"]
protocols = ["same", "cross"]
map_every = 10
query_every = 10
query_offset = 5
[tolerance]
success_rate = 10.0
median_te = 0.05
median_re = 0.03
mAP = 3.0
"""

FIGURES = {f"localize.{p}.{e}.{m}": v for p in ("same", "cross") for e in ("oracle", "colorhist")
           for m, v in (("success_rate", 50.0), ("median_te", 0.1), ("median_re", 0.05))}


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file()}


def _error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


@pytest.fixture()
def suite_file(tmp_path):
    path = tmp_path / "t.toml"
    path.write_text(SUITE_TOML)
    return path


# ---------------------------------------------------------------------------- figure files


@pytest.mark.parametrize("which", ["baseline", "results"])
@pytest.mark.parametrize("bad", ["NaN", "Infinity", "-Infinity"])
def test_non_finite_figure_exits_2_naming_file_and_figure(suite_file, tmp_path, capsys, which,
                                                          bad):
    figure = "localize.same.colorhist.median_te"
    good = json.dumps({"suite": "t", "figures": FIGURES})
    broken = good.replace(f'"{figure}": 0.1', f'"{figure}": {bad}')
    assert broken != good
    base, results = tmp_path / "base.json", tmp_path / "cur.json"
    base.write_text(broken if which == "baseline" else good)
    results.write_text(broken if which == "results" else good)
    before = _snapshot(tmp_path)
    code = cli.main(["bench", "--suite", str(suite_file), "--baseline", str(base), "--results",
                     str(results)])
    assert code == 2
    line = _error_line(capsys)
    named = base if which == "baseline" else results
    assert str(named) in line and repr(figure) in line and "not finite" in line
    assert _snapshot(tmp_path) == before


def test_nan_baseline_is_refused_even_with_update_baseline_off(suite_file, tmp_path, capsys):
    """The case of the issue: a NaN baseline mAP used to switch its check off (exit 0 with a
    mAP of 0); now the comparison never runs."""
    base = tmp_path / "base.json"
    base.write_text(json.dumps({"suite": "t", "figures": {**FIGURES, "reid.colorhist.mAP":
                                                          float("nan")}}))
    results = tmp_path / "cur.json"
    results.write_text(json.dumps({"suite": "t", "figures": {**FIGURES,
                                                             "reid.colorhist.mAP": 0.0}}))
    assert cli.main(["bench", "--suite", str(suite_file), "--baseline", str(base), "--results",
                     str(results)]) == 2
    assert "'reid.colorhist.mAP' = nan is not finite" in _error_line(capsys)


# ---------------------------------------------------------------------------- suite numbers


@pytest.mark.parametrize("edit, message", [
    (("success_rate = 10.0", "success_rate = nan"),
     r"\[tolerance\] success_rate: nan must be a finite number in \[0, 1e\+06\]"),
    (("median_te = 0.05", "median_te = inf"), r"\[tolerance\] median_te: inf must be a finite"),
    (("mAP = 3.0", "mAP = 1e300"), r"\[tolerance\] mAP: 1e\+300 must be a finite number in"),
    (("query_offset = 5", "query_offset = 5\nte_threshold = nan"),
     r"localize\.te_threshold: nan is not a finite number"),
    (("query_offset = 5", "query_offset = 5\nre_threshold = 4.0"),
     r"localize\.re_threshold: 4\.0 is outside \[1e-06, 3\.14159"),
    (("query_offset = 5", "query_offset = 5\nseed = -1"), r"localize\.seed: -1 is outside \[0, 4294967295\]"),
    (("map_every = 10", "map_every = 10000000"), r"localize\.map_every: 10000000 is outside \[1, 1000000\]"),
    (("frames = 40", "frames = 1000000000"), r"scenes\.frames: 1000000000 is outside \[2, 100000\]"),
    (("seeds = [0]", "seeds = [-3]"), r"scenes\.seeds\[0\]: -3 is outside \[0, "),
    (("sequences = 2", "sequences = 1000"), r"scenes\.sequences: 1000 is outside \[1, 16\]"),
    (('description = "fault suite"', 'fault = "fx_scale=inf"'), r"fault: fx_scale = inf must be in"),
    (('description = "fault suite"', 'fault = "fx_scale=nan"'), r"fault: fx_scale = nan must be in"),
    (("[localize]", "[reid]\nmargin = nan\n[localize]"), r"reid\.margin: nan is not a finite number"),
    (("[localize]", "[reid]\nseed = -2\nevaluate = [\"colorhist\"]\n[localize]"),
     r"reid\.seed: -2 is outside \[0, "),
    (("[localize]", "[reid]\nevaluate = [\"no-such\"]\n[localize]"),
     r"reid\.evaluate\[0\]: unknown embedder 'no-such' \(known: oracle, random, colorhist, random-vit, "
     r"dator, class-oracle, model-oracle, appearance-oracle\)"),
])
def test_bad_suite_numbers_exit_2_before_any_work(tmp_path, capsys, edit, message):
    import re

    path = tmp_path / "bad.toml"
    path.write_text(SUITE_TOML.replace(*edit))
    assert path.read_text() != SUITE_TOML
    out = tmp_path / "out"
    assert cli.main(["bench", "--suite", str(path), "--out", str(out), "--quiet"]) == 2
    line = _error_line(capsys)
    assert re.search(message, line), line
    assert str(path) in line
    assert not out.exists()


@pytest.mark.parametrize("text, message", [
    (SUITE_TOML.encode() + b'# caf\xe9\n', f"is not UTF-8 text (byte {len(SUITE_TOML) + 5})"),
    (b"[scenes\n", "malformed suite"),
])
def test_suite_not_utf8_or_not_toml_exits_2_before_any_work(tmp_path, capsys, text, message):
    path = tmp_path / "bad.toml"
    path.write_bytes(text)
    out = tmp_path / "out"
    assert cli.main(["bench", "--suite", str(path), "--out", str(out), "--quiet"]) == 2
    line = _error_line(capsys)
    assert message in line and "bad.toml" in line, line
    assert not out.exists()


def test_bench_out_naming_a_file_exits_2(suite_file, tmp_path, capsys):
    base = tmp_path / "base.json"
    base.write_text(json.dumps({"suite": "t", "figures": FIGURES}))
    out = tmp_path / "report.txt"
    out.write_text("keep me\n")
    for target, named in ((out, out), (out / "sub", out)):
        code = cli.main(["bench", "--suite", str(suite_file), "--baseline", str(base), "--out",
                         str(target), "--overwrite", "--quiet"])
        assert code == 2
        line = _error_line(capsys)
        assert str(named) in line and ("file" in line)
    assert out.read_text() == "keep me\n"


# ---------------------------------------------------------------------------- localize


@pytest.fixture(scope="module")
def boxds(tmp_path_factory):
    from simgen.io.dataset import CameraModel
    from simgen_eval.synthetic import write_box_dataset

    return write_box_dataset(tmp_path_factory.mktemp("faults_boxes") / "scene", frames=24,
                             camera=CameraModel.from_fov(160, 120, 70.0))


LOCALIZE = ["--embedder", "oracle", "--map-every", "4", "--query-every", "8", "--query-offset",
            "2", "--k-best", "2", "--quiet"]


def test_localize_out_naming_a_file_fails_before_any_work(tmp_path, capsys, monkeypatch):
    import simgen_eval.localize_cmd as localize_cmd

    def must_not_open(*args, **kwargs):
        raise AssertionError("the dataset was opened")

    monkeypatch.setattr("simgen.io.dataset.open_scene", must_not_open)
    out = tmp_path / "results.json"
    out.write_text("{}\n")
    for target in (out, out / "deeper"):
        assert cli.main(["localize", str(tmp_path / "no_dataset"), *LOCALIZE, "--out",
                         str(target)]) == 2
        line = _error_line(capsys)
        assert line.startswith("simgen localize: error: --out: ") and str(out) in line
        assert "is a file, not a folder" in line
    assert out.read_text() == "{}\n"
    assert localize_cmd.DEFAULTS.embedders  # module imported, flags resolved from its defaults


def test_localize_nan_pose_in_groundtruth_exits_2(boxds, tmp_path, capsys):
    import shutil

    scene = tmp_path / "scene"
    shutil.copytree(boxds, scene)
    gt = scene / "seq_00" / "groundtruth.txt"
    lines = gt.read_text().splitlines()
    rows = [i for i, line in enumerate(lines) if line and not line.startswith("#")]
    parts = lines[rows[10]].split()  # frame 10: a query frame (2, 10, 18)
    parts[1] = "nan"
    lines[rows[10]] = " ".join(parts)
    gt.write_text("\n".join(lines) + "\n")
    before = _snapshot(scene)
    out = tmp_path / "loc"
    assert cli.main(["localize", str(scene), *LOCALIZE, "--out", str(out)]) == 2
    line = _error_line(capsys)
    assert "groundtruth.txt" in line
    assert not out.exists()
    assert _snapshot(scene) == before


def test_localize_non_finite_estimate_is_a_failure_not_a_nan_row(boxds, tmp_path, monkeypatch,
                                                                  capsys):
    """The localizer's pose made non-finite for one query: that query fails with status
    non_finite_pose, its te / re are null, and no figure or table cell is NaN."""
    import simgen_eval.localizer as localizer

    real = localizer.localize
    calls = []

    def corrupting(*args, **kwargs):
        res = real(*args, **kwargs)
        calls.append(res.status)
        if len(calls) == 2 and res.pose is not None:
            res.pose = np.full((4, 4), np.nan)
        return res

    monkeypatch.setattr(localizer, "localize", corrupting)
    out = tmp_path / "loc"
    assert cli.main(["localize", str(boxds), *LOCALIZE, "--out", str(out)]) == 0
    text = (out / "results.json").read_text()
    assert "NaN" not in text and "Infinity" not in text
    res = json.loads(text)
    second = res["queries"][1]
    assert second["status"] == "non_finite_pose" and second["te"] is None
    assert second["success"] is False and second["pose_est"] is None
    summary = res["summaries"][0]
    assert summary["count"] == 3 and summary["success_count"] == 2
    assert summary["failures_by_reason"] == {"non_finite_pose": 1}
    table = (out / "table.md").read_text()
    assert "nan" not in table.lower()
    assert "| oracle | same (seq_00 -> seq_00) | 3 | 66.7 |" in capsys.readouterr().out


# ---------------------------------------------------------------------------- pose metrics


def test_query_errors_non_finite_estimate_fails_non_finite_truth_is_an_error():
    gt = np.eye(4)
    est = np.eye(4)
    est[0, 3] = 0.25
    assert query_errors(est, gt) == pytest.approx((0.25, 0.0))
    assert query_errors(None, gt) == (None, None)
    for bad in (np.nan, np.inf):
        broken = est.copy()
        broken[1, 1] = bad
        assert query_errors(broken, gt) == (None, None)
        with pytest.raises(UserError, match="ground-truth pose is not a finite 4x4 matrix"):
            query_errors(est, np.where(np.eye(4) > 0, bad, 0.0))


def test_summarize_counts_non_finite_errors_as_failures():
    records = [{"status": "ok", "te": 0.1, "re": 0.01},
               {"status": "ok", "te": float("nan"), "re": 0.01},
               {"status": "ok", "te": 0.2, "re": float("inf")},
               {"status": "too_few_objects", "te": None, "re": None}]
    s = summarize(records)
    assert s["count"] == 4 and s["count_with_pose"] == 1 and s["success_count"] == 1
    assert s["success_rate"] == 25.0
    assert s["te_median"] == pytest.approx(0.1) and s["re_mean"] == pytest.approx(0.01)
    assert all(v is None or math.isfinite(v) for k, v in s.items()
               if isinstance(v, float))
    assert s["failures_by_reason"] == {"non_finite_pose": 2, "too_few_objects": 1}


def test_python_options_are_checked_like_the_flags(boxds, tmp_path):
    """LocalizeOptions built in Python go through the same loader: a bad field is a one-line
    error naming it, before anything is written."""
    from simgen_eval.localize_cmd import LocalizeOptions, localize_dataset

    out = tmp_path / "api"
    for options, message in ((LocalizeOptions(map_every=0), "map_every: 0 is outside [1, "),
                             (LocalizeOptions(te_threshold=math.inf),
                              "te_threshold: inf is not a finite number"),
                             (LocalizeOptions(embedders=("oracle", "oracle")),
                              "embedders: ['oracle', 'oracle'] has duplicates")):
        with pytest.raises(UserError) as exc:
            localize_dataset(boxds, options, out, progress=False, echo=False)
        assert message in str(exc.value) and "\n" not in str(exc.value)
    assert not out.exists()


def test_script_mains_share_one_error_tail(capsys):
    from simgen_eval.entry import report_user_errors

    def bad() -> int:
        raise UserError("--fraction must be in (0, 1), got 2.0")

    assert report_user_errors("reid_val_split", bad) == 2
    assert _error_line(capsys) == "reid_val_split: error: --fraction must be in (0, 1), got 2.0"
    assert report_user_errors("x", lambda: None) == 0


def test_script_mains_exit_130_on_ctrl_c_and_2_on_a_disk_error(capsys, tmp_path):
    from simgen_eval.entry import report_user_errors

    def interrupted() -> int:
        raise KeyboardInterrupt

    def unwritable() -> int:
        (tmp_path / "missing" / "out.md").write_text("x")
        return 0

    assert report_user_errors("bench/scale.py", interrupted) == 130
    assert _error_line(capsys) == "bench/scale.py: interrupted"
    assert report_user_errors("reid_ties", unwritable) == 2
    assert _error_line(capsys) == (f"reid_ties: error: No such file or directory: "
                                   f"{tmp_path / 'missing' / 'out.md'}")
