"""`simgen evaluate` (simgen_eval.evaluate, simgen_eval.evaluate_tables): figures, outputs, errors."""

from __future__ import annotations

import json
import re
import shutil
import sys

import numpy as np
import pytest

from simgen import cli
from simgen.cli.common import OneLineParser, report_errors
from simgen.export.reid_format import CropKey
from simgen_eval.commands import EVALUATE
from simgen_eval.evaluate_tables import CONFUSIONS, METRICS, breakdown, confusion_kind, rank1_items
from simgen_eval.perception import CropLabels, ObjectObservation
from simgen_eval.reid_table import SplitCrops

pytestmark = pytest.mark.usefixtures("one_torch_thread")
CEILINGS = ["class-oracle", "model-oracle", "appearance-oracle", "oracle"]


@pytest.fixture(scope="module")
def reid_set(tmp_path_factory):
    """A ReID set of a real two-room build."""
    root = tmp_path_factory.mktemp("evaluate")
    build = ["build", "--rooms", "2", "--frames", "120", "--size", "160x120",
             "--out", str(root / "S")]
    assert cli.main(build) == 0
    assert cli.main(["reid", str(root / "S"), "--out", str(root / "R")]) == 0
    return root / "R"


def _evaluate(capsys, *args) -> tuple[int, str, str]:
    """`simgen evaluate ARGS --quiet` as simgen.cli.main runs it (its parser class, its error
    tail); (exit code, stdout, stderr)."""
    parser = OneLineParser(prog="simgen evaluate")
    EVALUATE.add_arguments(parser)
    try:
        args = parser.parse_args([*map(str, args), "--quiet"])
        code = report_errors("simgen evaluate", lambda: EVALUATE.run(args))
    except SystemExit as exc:  # a flag's bad value
        code = exc.code
    out, err = capsys.readouterr()
    return code, out, err


def test_registered_as_a_simgen_command():
    from simgen.cli.registry import command_sources, load_command

    assert command_sources()["evaluate"] == "simgen_eval.commands:EVALUATE"
    assert load_command("simgen_eval.commands:EVALUATE") is EVALUATE


# ---------------------------------------------------------------------------- hand-computed


def _crops(rows: list[tuple[int, int, str, str]]) -> SplitCrops:
    """SplitCrops from (pid, sequence, class, lighting profile) rows."""
    keys = [CropKey(pid, seq, 0, n, 0) for n, (pid, seq, _, _) in enumerate(rows)]
    obs = [ObjectObservation(instance_id=pid, frame=n, sequence=f"seq_{seq:02d}",
                             bbox=(0, 0, 1, 1), rgb=np.zeros((1, 1, 3), np.uint8),
                             depth=np.ones((1, 1), np.float32), mask=np.ones((1, 1), bool),
                             points=np.zeros((0, 3)), colors=np.zeros((0, 3), np.float32),
                             pixel_count=1, labels=CropLabels(cls, f"{cls}/m", "x"))
           for n, (pid, seq, cls, _) in enumerate(rows)]
    return SplitCrops(keys, obs, [profile for *_, profile in rows])


def test_breakdown_per_class_and_profile_pair_by_hand():
    """q0 (pid 1, class a, day) ranks g0 g2 g1 g3: matches at 1 and 3, AP 5/6, INP 2/3;
    q1 (pid 2, class b, night) ranks g0 g3 g2 g1: matches at 2 and 3, AP 7/12, INP 2/3.
    Per profile pair, the gallery holds that profile's crops only."""
    query = _crops([(1, 0, "a", "day"), (2, 0, "b", "night")])
    gallery = _crops([(1, 1, "a", "day"), (1, 1, "a", "night"), (2, 1, "b", "day"),
                      (2, 1, "b", "night")])
    dist = np.array([[0.1, 0.5, 0.3, 0.9], [0.2, 0.8, 0.6, 0.4]], np.float32)
    figures = breakdown(dist, query, gallery, tie_seed=0)

    def check(got, m_ap, rank1, rank5, m_inp, queries):
        assert [got[k] for k in METRICS] == pytest.approx([m_ap, rank1, rank5, rank5, m_inp])
        assert got["num_valid_queries"] == queries

    check(figures["overall"], 100 * (5 / 6 + 7 / 12) / 2, 50, 100, 100 * 2 / 3, 2)
    check(figures["per_class"]["a"], 100 * 5 / 6, 100, 100, 100 * 2 / 3, 1)
    check(figures["per_class"]["b"], 100 * 7 / 12, 0, 100, 100 * 2 / 3, 1)
    pairs = figures["per_profile_pair"]
    assert sorted(pairs) == ["day -> day", "day -> night", "night -> day", "night -> night"]
    check(pairs["day -> day"], 100, 100, 100, 100, 1)
    check(pairs["day -> night"], 100, 100, 100, 100, 1)
    check(pairs["night -> day"], 50, 0, 100, 50, 1)
    check(pairs["night -> night"], 100, 100, 100, 100, 1)


def test_a_group_without_a_countable_match_is_left_out():
    """The day query's only gallery view of its pid comes from its own sequence (excluded)."""
    query = _crops([(1, 0, "a", "day"), (2, 0, "b", "day")])
    gallery = _crops([(1, 0, "a", "day"), (2, 1, "b", "night"), (1, 1, "a", "night")])
    figures = breakdown(np.array([[0.1, 0.2, 0.3], [0.3, 0.2, 0.1]]), query, gallery, 0)
    assert sorted(figures["per_profile_pair"]) == ["day -> night"]
    assert figures["overall"]["num_valid_queries"] == 2


def test_rank1_confusions_by_hand():
    """Each query's first gallery crop, by kind. Query pid 1 is model chair/a in oak. Gallery:
    g0 its own view from its own sequence (left out by the protocol), g1 its twin (pid 2, same
    model and material), g2 the same model in walnut (pid 3), g3 another chair model (pid 4), g4
    a table (pid 5), g5 its own view from the other sequence. Each query row puts one of them
    first; the last row ties g1 and g5, which the seeded order breaks."""
    def crops(rows):
        split = _crops([(pid, seq, cls, "day") for pid, seq, cls, _, _ in rows])
        for o, (_, _, cls, model, material) in zip(split.observations, rows, strict=True):
            object.__setattr__(o, "labels", CropLabels(cls, model, material))
        return split

    query = crops([(1, 0, "chair", "chair/a", "oak")] * 6)
    gallery = crops([(1, 0, "chair", "chair/a", "oak"), (2, 1, "chair", "chair/a", "oak"),
                     (3, 1, "chair", "chair/a", "walnut"), (4, 1, "chair", "chair/b", "oak"),
                     (5, 1, "table", "table/a", "oak"), (1, 1, "chair", "chair/a", "oak")])
    far = 0.9
    dist = np.full((6, 6), far, np.float32)
    for row, first in enumerate((1, 2, 3, 4, 5)):
        dist[row, first] = 0.1
    dist[:, 0] = 0.0  # the left-out own-sequence view, nearest of all
    dist[5, [1, 5]] = 0.2  # a tie
    firsts = rank1_items(dist, query.pids, gallery.pids, query.cameras, gallery.cameras, 0)
    assert list(firsts[:5]) == [1, 2, 3, 4, 5] and firsts[5] in (1, 5)
    kinds = [confusion_kind(query.observations[i].labels, gallery.observations[j].labels,
                            query.pids[i] == gallery.pids[j]) for i, j in enumerate(firsts)]
    assert kinds[:5] == ["twin", "same model", "same class", "other class", "right"]
    figures = breakdown(dist, query, gallery, tie_seed=0)
    confusions = figures["rank1_confusions"]
    assert confusions["queries"] == 6 and sum(confusions[k] for k in CONFUSIONS) == 6
    assert 100 * confusions["right"] / 6 == pytest.approx(figures["overall"]["rank1"])
    # another tie seed may break the tie the other way; rank-1 and the count follow together
    for seed in range(8):
        other = breakdown(dist, query, gallery, tie_seed=seed)
        assert 100 * other["rank1_confusions"]["right"] / 6 == pytest.approx(
            other["overall"]["rank1"])


def test_per_size_groups_queries_by_visible_pixels():
    query = _crops([(1, 0, "a", "day"), (2, 0, "a", "day")])
    object.__setattr__(query.observations[1], "mask", np.ones((80, 80), bool))  # 6,400 px
    gallery = _crops([(1, 1, "a", "day"), (2, 1, "a", "day")])
    figures = breakdown(np.array([[0.1, 0.2], [0.1, 0.2]], np.float32), query, gallery, 0)
    assert figures["per_size"]["0 - 1,000 px"]["rank1"] == 100.0
    assert figures["per_size"]["4,000 - 16,000 px"]["rank1"] == 0.0
    assert sorted(figures["per_size"]) == ["0 - 1,000 px", "4,000 - 16,000 px"]


# ---------------------------------------------------------------------------- the command


def _table_rows(text: str) -> dict[tuple[str, ...], list[str]]:
    """Every row of table.md's tables: (set, section, *names) -> the figure cells."""
    rows, set_name, section = {}, None, "overall"
    for line in text.splitlines():
        if line.startswith("## "):
            set_name, section = line[3:], "overall"
        elif line.startswith("### "):
            section = next(name for word, name in (("class", "class"), ("size", "size"),
                                                    ("first", "first"), ("profile", "profile"))
                           if word in line)
        elif line.startswith("| ") and "mAP (%)" not in line and "right (%)" not in line \
                and not line.startswith("| ---"):
            cells = [c.strip() for c in line.strip("|").split("|")]
            rows[(set_name, section, *cells[:-6])] = cells[-6:]
    return rows


def _json_cells(figures: dict) -> list[str]:
    return [f"{figures[k]:.1f}" for k in METRICS] + [str(figures["num_valid_queries"])]


def test_results_json_holds_table_md_numbers(reid_set, tmp_path, capsys):
    out = tmp_path / "ev"
    code, printed, _ = _evaluate(capsys, reid_set, "--embedder", "colorhist", *[
        a for name in CEILINGS for a in ("--embedder", name)], "--out", out)
    assert code == 0
    text = (out / "table.md").read_text()
    assert printed.startswith(text) and f"wrote {out / 'table.md'}" in printed
    doc = json.loads((out / "results.json").read_text())
    (entry,) = doc["sets"]
    assert entry["path"] == str(reid_set.resolve()) and re.fullmatch(r"[0-9a-f]{64}",
                                                                     entry["digest"])
    assert [e["spec"] for e in doc["embedders"]] == ["colorhist", *CEILINGS]
    assert [e["ground_truth"] for e in doc["embedders"]] == [False, True, True, True, True]
    assert (doc["seed"], doc["tie_seed"]) == (0, 0)
    expected = {}
    for e in doc["embedders"]:
        shown = e["spec"] + (" (ground truth)" if e["ground_truth"] else "")
        result = entry["results"][e["spec"]]
        expected[(entry["name"], "overall", shown)] = _json_cells(result["overall"])
        for cls, figures in result["per_class"].items():
            expected[(entry["name"], "class", cls, shown)] = _json_cells(figures)
        for pair, figures in result["per_profile_pair"].items():
            expected[(entry["name"], "profile", *pair.split(" -> "), shown)] = \
                _json_cells(figures)
        for size, figures in result["per_size"].items():
            expected[(entry["name"], "size", size, shown)] = _json_cells(figures)
        c = result["rank1_confusions"]
        expected[(entry["name"], "first", shown)] = [
            f"{100 * c[k] / c['queries']:.1f}" for k in CONFUSIONS] + [str(c["queries"])]
        assert c["queries"] == result["overall"]["num_valid_queries"]
        assert 100 * c["right"] / c["queries"] == pytest.approx(result["overall"]["rank1"])
        assert sum(result["per_size"][z]["num_valid_queries"] for z in result["per_size"]) == \
            c["queries"]
    assert _table_rows(text) == expected
    assert len([k for k in expected if k[1] == "class"]) >= 5 * 2


def test_oracle_ceilings_order_on_a_real_set(reid_set, tmp_path, capsys):
    """class <= model <= appearance <= oracle = 100 in mAP, overall and in every class."""
    out = tmp_path / "ceilings"
    assert _evaluate(capsys, reid_set, *[a for n in CEILINGS for a in ("--embedder", n)],
                     "--out", out)[0] == 0
    results = json.loads((out / "results.json").read_text())["sets"][0]["results"]
    overall = [results[name]["overall"]["mAP"] for name in CEILINGS]
    assert overall[0] <= overall[1] <= overall[2] <= overall[3] == 100.0
    assert overall[0] < 100.0  # the set has same-class instances to confuse
    for cls in results["oracle"]["per_class"]:
        per = [results[name]["per_class"][cls]["mAP"] for name in CEILINGS]
        assert per[0] <= per[1] <= per[2] <= per[3] == 100.0


def test_train_on_one_set_evaluate_a_checkpoint_on_two_others(reid_set, tmp_path, capsys,
                                                               monkeypatch):
    """dator:CKPT trained on the toy set, evaluated on the real set and a copy of it, default
    --out runs/evaluate/R+R2; the copy has the same digest, evaluated on its own."""
    from simgen_dator.toyset import make_toy_reid_set, toy_config
    from simgen_dator.train import train

    train(make_toy_reid_set(tmp_path / "toy"), toy_config(), tmp_path / "ckpt", epochs=1,
          eval_every=0, progress=False)
    copy = tmp_path / "R2"
    shutil.copytree(reid_set, copy)
    monkeypatch.chdir(tmp_path)
    spec = f"dator:{tmp_path / 'ckpt' / 'last.pt'}"
    assert _evaluate(capsys, reid_set, copy, "--embedder", spec)[0] == 0
    doc = json.loads((tmp_path / "runs" / "evaluate" / "R+R2" / "results.json").read_text())
    first, second = doc["sets"]
    assert first["digest"] == second["digest"] and first["path"] != second["path"]
    assert first["results"] == second["results"]
    assert 0.0 < first["results"][spec]["overall"]["mAP"] <= 100.0
    assert doc["embedders"][0]["checkpoint"]["sha256"]


def test_existing_results_need_overwrite(reid_set, tmp_path, capsys):
    out = tmp_path / "ev"
    assert _evaluate(capsys, reid_set, "--embedder", "oracle", "--out", out)[0] == 0
    code, _, err = _evaluate(capsys, reid_set, "--embedder", "oracle", "--out", out)
    assert code == 2 and "already holds results (use --overwrite" in err
    assert _evaluate(capsys, reid_set, "--embedder", "oracle", "--out", out, "--overwrite")[0] == 0
    assert not (out / ".lock").exists()


NAN_PLUGIN = '''
import numpy as np


class NanEmbedder:
    name = "nan"

    def embed(self, objects):
        return np.full((len(objects), 4), np.nan, np.float32)
'''


@pytest.fixture
def nan_plugin(tmp_path, monkeypatch):
    (tmp_path / "h5_nan_plugin.py").write_text(NAN_PLUGIN)
    monkeypatch.syspath_prepend(str(tmp_path))
    yield "h5_nan_plugin:NanEmbedder"
    sys.modules.pop("h5_nan_plugin", None)


def test_bad_input_is_one_line_exit_2(reid_set, tmp_path, capsys, nan_plugin):
    plain = tmp_path / "plain"
    plain.mkdir()
    no_query = tmp_path / "no_query"
    shutil.copytree(reid_set, no_query)
    shutil.rmtree(no_query / "query")
    empty_query = tmp_path / "empty_query"
    shutil.copytree(reid_set, empty_query)
    for path in (empty_query / "query").iterdir():
        path.unlink()
    out = ["--out", tmp_path / "ev"]
    cases = [
        ((reid_set, "--embedder", "sift", *out), "unknown embedder 'sift' (known: oracle,"),
        ((plain, "--embedder", "oracle", *out), f"not a ReID set (no simgen-reid meta.json): "
                                                 f"{plain}"),
        ((no_query, "--embedder", "oracle", *out), "not a ReID set (no query/ folder)"),
        ((empty_query, "--embedder", "oracle", *out), "ReID set has no crops in query/"),
        ((reid_set, "--embedder", nan_plugin, *out), f"embedder {nan_plugin} gave embeddings "
                                                      "that are not finite"),
        ((reid_set, "--embedder", "oracle", "--out", reid_set / "x"), "is inside the ReID set"),
        ((reid_set, "--embedder", "oracle", "--out", reid_set.parent / "S" / "x"),
         "is inside the simgen build"),
        ((reid_set, "--embedder", "oracle", "--seed", "-1", *out), "outside [0, 4294967295]"),
    ]
    for args, message in cases:
        code, _, err = _evaluate(capsys, *args)
        assert code == 2 and message in err and err.count("\n") == 1, (args, err)
    assert not (tmp_path / "ev").exists()
