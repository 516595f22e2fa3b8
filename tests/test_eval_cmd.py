"""`simgen localize` (simgen_eval.localize_cmd) end to end on a small ray-cast box dataset, and on a
built scene (slow)."""

import argparse
import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from simgen.errors import UserError
from simgen.io.dataset import CameraModel
from simgen_eval.localize_cmd import add_localize_arguments, run_localize
from simgen_eval.synthetic import write_box_dataset


@pytest.fixture(scope="module")
def boxds(tmp_path_factory):
    return write_box_dataset(tmp_path_factory.mktemp("boxds") / "scene", frames=24,
                             camera=CameraModel.from_fov(200, 150, 70.0))


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser()
    add_localize_arguments(p)
    return p


def _args(*argv):
    return _parser().parse_args([str(a) for a in argv])


def test_localize_writes_results_table_and_plot(boxds, tmp_path, capsys):
    out = tmp_path / "loc"
    argv = [boxds, "--embedder", "oracle", "random", "--protocol", "both", "--map-every", "4",
            "--query-every", "8", "--query-offset", "2", "--k-best", "2", "--out", out,
            "--quiet"]
    assert run_localize(_args(*argv)) == 0
    res = json.loads((out / "results.json").read_text())
    assert len(res["queries"]) == 2 * 2 * 3  # embedders x protocols x frames 2, 10, 18
    assert {(q["protocol"], q["query_seq"]) for q in res["queries"]} == {
        ("same", "seq_00"), ("cross", "seq_01")}
    assert [q["frame"] for q in res["queries"][:3]] == [2, 10, 18]
    summ = {(s["embedder"], s["protocol"]): s for s in res["summaries"]}
    for proto in ("same", "cross"):
        assert summ[("oracle", proto)]["success_rate"] == 100.0
        assert summ[("random", proto)]["success_rate"] < 100.0
    oracle = [q for q in res["queries"] if q["embedder"] == "oracle"]
    assert all(q["assignment_correct"] and q["te"] < 0.05 for q in oracle)
    assert res["config"]["localizer"]["memory"]["every"] == 4
    table = (out / "table.md").read_text()
    assert table.count("| oracle |") == 2 and table.count("| random |") == 2
    assert "Success (%)" in table and "p95 latency" in table
    assert (out / "cdf.png").read_bytes()[:4] == b"\x89PNG"
    row = "| oracle | same (seq_00 -> seq_00) | 3 | 100.0 | 100.0 (3) | 100.0 (3) |"
    assert row in capsys.readouterr().out
    with pytest.raises(UserError, match="already holds results"):
        run_localize(_args(*argv))


def test_feature_threads_reach_the_localizer_and_leave_the_poses_as_they_are(boxds, tmp_path):
    argv = [boxds, "--embedder", "random", "--map-every", "4", "--query-every", "8",
            "--query-offset", "2", "--k-best", "2", "--quiet"]
    docs = {}
    for threads in (None, 1):
        flag = [] if threads is None else ["--feature-threads", threads]
        assert run_localize(_args(*argv, *flag, "--out", tmp_path / f"t{threads}")) == 0
        docs[threads] = json.loads((tmp_path / f"t{threads}" / "results.json").read_text())
    registration = {t: d["config"]["localizer"]["registration"] for t, d in docs.items()}
    assert registration[None]["feature_threads"] == 2 and registration[1]["feature_threads"] == 1
    assert [(q["te"], q["re"]) for q in docs[None]["queries"]] == \
        [(q["te"], q["re"]) for q in docs[1]["queries"]]


def test_localize_errors(boxds, tmp_path):
    out = ["--out", tmp_path / "o", "--quiet"]
    with pytest.raises(UserError, match="unknown embedder 'sift'"):
        run_localize(_args(boxds, "--embedder", "sift", *out))
    with pytest.raises(UserError, match="unknown sequence 'seq_07'.*seq_00, seq_01"):
        run_localize(_args(boxds, "--embedder", "oracle", "--query-seq", "seq_07", *out))
    with pytest.raises(UserError, match="no query frames"):
        run_localize(_args(boxds, "--embedder", "oracle", "--query-offset", "500", *out))
    with pytest.raises(UserError, match=r"--map-every: 0 is outside \[1, 1000000\]"):
        run_localize(_args(boxds, "--embedder", "oracle", "--map-every", "0", *out))
    with pytest.raises(UserError, match=r"--te-threshold: 0\.0 is outside \[1e-06, 1000\.0\]"):
        run_localize(_args(boxds, "--embedder", "oracle", "--te-threshold", "0", *out))
    with pytest.raises(UserError, match=r"--re-threshold: nan is not a finite number"):
        run_localize(_args(boxds, "--embedder", "oracle", "--re-threshold", "nan", *out))
    with pytest.raises(UserError, match=r"--seed: -1 is outside \[0, 4294967295\]"):
        run_localize(_args(boxds, "--embedder", "oracle", "--seed", "-1", *out))
    with pytest.raises(UserError, match=r"--feature-threads: 0 is outside \[1, 64\]"):
        run_localize(_args(boxds, "--embedder", "oracle", "--feature-threads", "0", *out))
    with pytest.raises(UserError, match=r"--embedder: unknown embedder 'sift' \(known: oracle, "):
        run_localize(_args(boxds, "--embedder", "oracle", "sift", *out))
    with pytest.raises(UserError, match="bad --noise item"):
        run_localize(_args(boxds, "--embedder", "oracle", "--noise", "fog=1", *out))
    with pytest.raises(UserError, match="not a simgen dataset"):
        run_localize(_args(tmp_path, "--embedder", "oracle", *out))
    broken = tmp_path / "broken"
    shutil.copytree(boxds, broken)
    shutil.rmtree(broken / "seq_00" / "instance")
    with pytest.raises(UserError, match="seq_00 has no instance masks"):
        run_localize(_args(broken, "--embedder", "oracle", *out))
    (broken / "seq_01" / "groundtruth.txt").unlink()
    with pytest.raises(UserError, match="seq_01 has no poses"):
        run_localize(_args(broken, "--embedder", "oracle", "--map-seq", "seq_01", *out))
    assert not (tmp_path / "o").exists()  # nothing written on error


def test_localize_cli_exit_code(boxds, tmp_path):
    from simgen import cli

    parser = cli.make_parser()
    if "localize" not in parser.format_help():
        pytest.skip("simgen.cli does not wire `localize` yet")
    code = cli.main(["localize", str(boxds), "--embedder", "nope", "--out",
                     str(tmp_path / "o")])
    assert code == 2


@pytest.mark.slow
def test_built_scene_oracle_beats_random(tmp_path):
    """A real `simgen build` scene: the oracle localizes >= 90% of the paper-protocol queries,
    the random embedder clearly fewer (a benchmark that cannot tell them apart is broken)."""
    scene = tmp_path / "scene"
    build = subprocess.run([sys.executable, "-m", "simgen.cli", "build", "--rooms", "2",
                            "--frames", "300", "--size", "320x240", "--out", str(scene),
                            "--quiet"], capture_output=True, text=True, timeout=1200)
    assert build.returncode == 0, build.stderr[-2000:]
    out = tmp_path / "loc"
    assert run_localize(_args(scene, "--embedder", "oracle", "random", "--protocol", "same",
                              "--out", out, "--quiet")) == 0
    summ = {s["embedder"]: s for s in json.loads((out / "results.json").read_text())["summaries"]}
    # Frames that see fewer than 3 objects (walls, corridors) cannot be localized by any
    # embedder; the bar is on the others.
    assert summ["oracle"]["count_localizable"] >= 5
    assert summ["oracle"]["success_rate_localizable"] >= 90.0
    assert summ["oracle"]["success_rate_mappable"] >= 90.0
    assert (summ["random"]["success_rate_localizable"]
            <= summ["oracle"]["success_rate_localizable"] - 30.0)


def test_localize_help_states_every_range_and_default():
    import dataclasses

    from simgen_eval.localize_cmd import LocalizeOptions
    from simgen_eval.localizer import LocalizerConfig

    parser = argparse.ArgumentParser()
    add_localize_arguments(parser)
    helps = {opt: a.help for a in parser._actions for opt in a.option_strings}
    ranged = [f for f in dataclasses.fields(LocalizeOptions) if "range" in f.metadata]
    assert len(ranged) >= 11
    for f in ranged:
        lo, hi = f.metadata["range"]
        shown = f"{lo} to {hi}" if isinstance(lo, int) else f"{lo:g} to {hi:g}"
        text = helps[f.metadata["flag"]]
        assert shown in text and "default" in text, (f.name, text)
    loc = LocalizerConfig()
    assert f"(default: the localizer's, {loc.k_best})" in helps["--k-best"]
    assert f"(default: the localizer's, {loc.top_m})" in helps["--top-m"]
    assert f"(default: the localizer's, {loc.registration.feature_threads};" in \
        helps["--feature-threads"]
    assert "1 to 1000000 (default 30)" in helps["--map-every"]
    assert "0 to 4294967295 (default 0)" in helps["--seed"]


def test_results_default_outside_the_build_and_survive_a_rebuild(tmp_path, monkeypatch, capsys):
    """`simgen build` (default --out out), `simgen localize out` with the default --out, then
    `simgen build --overwrite`: the results, in runs/localize/out, are still there. An --out
    inside the build is refused in one line before any work."""
    from simgen import cli

    monkeypatch.chdir(tmp_path)
    build = ["build", "--rooms", "1", "--frames", "8", "--size", "80x60", "--sequences", "1",
             "--quiet"]
    assert cli.main(build) == 0
    localize = ["localize", "out", "--embedder", "oracle", "--map-every", "2", "--query-every",
                "4", "--query-offset", "1", "--quiet"]
    assert cli.main(localize) == 0
    results = tmp_path / "runs" / "localize" / "out" / "results.json"
    written = results.read_bytes()
    assert json.loads(written)["config"]["dataset"] == "out"
    assert cli.main([*build, "--overwrite"]) == 0
    assert results.read_bytes() == written
    capsys.readouterr()
    for out in ("out", "out/loc", "out/seq_00/loc"):
        assert cli.main([*localize, "--out", out]) == 2
        err = capsys.readouterr().err.strip()
        assert "\n" not in err and f"--out: {out} is" in err and "simgen build" in err
        assert str(tmp_path / "out") in err
    assert not (tmp_path / "out" / "loc").exists()
    assert not (tmp_path / "out" / "seq_00" / "loc").exists()


def test_default_out_is_named_after_the_dataset_folder(tmp_path, monkeypatch):
    from simgen_eval.runs import default_localize_out

    monkeypatch.chdir(tmp_path)
    assert default_localize_out(Path("data/scene_3")) == Path("runs/localize/scene_3")
    assert default_localize_out(Path("data/scene_3/")) == Path("runs/localize/scene_3")
    (tmp_path / "here").mkdir()
    monkeypatch.chdir(tmp_path / "here")
    assert default_localize_out(Path(".")) == Path("runs/localize/here")
    helps = {opt: a.help for a in _parser()._actions for opt in a.option_strings}
    assert "runs/localize/DATASET" in helps["--out"] and "simgen build" in helps["--out"]
