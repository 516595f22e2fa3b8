"""bench.reid_context: margins read from their runs folders, paired by seed against the smallest,
held-out figures from the one held-out set each run was evaluated on; an object model fused with
a context model against the control of two object models."""

import json
import shutil
from types import SimpleNamespace

import numpy as np
import pytest

from bench import reid_context, reid_twins
from simgen.errors import UserError


def _metrics(full: float) -> dict:
    confusions = {"right": 3, "twin": 1, "same model": 0, "same class": 0, "other class": 0,
                  "queries": 4}
    return {mode: {"mAP": full - k, "rank1": 50.0, "confusions": confusions}
            for k, mode in enumerate(("full", "rgb", "depth"))}


def _run(folder, seed: int, full: float, heldout: dict | None = None) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    doc = {"variant": "baseline", "overrides": {}, "seed": seed, "steps": 400, "epochs": 25,
           "global_step": 400, "train_seconds": 120.0, "started": f"2026-12-25 0{seed}:00 UTC",
           "date": f"2026-12-25 0{seed}:02 UTC", "load_start": "1 1 1", "load_end": "2 2 2",
           "metrics": _metrics(full)}
    if heldout:
        doc["heldout"] = heldout
    (folder / f"baseline_s{seed}.json").write_text(json.dumps(doc))


def test_margins_are_paired_by_seed_against_the_smallest(tmp_path):
    for seed, (small, wide) in enumerate([(48.0, 45.5), (46.0, 47.0)]):
        _run(tmp_path / "runs_m0.1", seed, small)
        _run(tmp_path / "runs_m1", seed, wide, {"H_m1": _metrics(30.0)})
    (tmp_path / "runs_mx").mkdir()  # not a margin: ignored
    groups = reid_context.margin_runs(tmp_path)
    assert [m for m, _ in groups] == [0.1, 1.0]
    assert reid_context.paired_differences(groups, lambda d: d["metrics"]) == [
        "- margin 1 against 0.1: -2.5, +1.0 (mean -0.8)"]
    lines = reid_context.report_lines(groups, tmp_path, "")
    assert "| **margin 0.1** | mean | **47.0** | 46.0 | 45.0 | 50.0 | 25.0 | | |" in lines
    assert "| **margin 1** | mean | **30.0** | 29.0 | 28.0 | 50.0 | 25.0 | | |" in lines
    assert (f"python -m bench.reid_twins train R_m1_val --variant baseline --seed 1 --steps 400 "
            f"--runs {tmp_path}/runs_m1") in lines


def test_a_run_evaluated_on_two_heldout_sets_is_refused(tmp_path):
    _run(tmp_path / "runs_m0.5", 0, 40.0, {"A": _metrics(1.0), "B": _metrics(2.0)})
    doc = reid_context.margin_runs(tmp_path)[0][1][0]
    with pytest.raises(UserError, match="several held-out sets"):
        reid_context.heldout_metrics(doc)


def test_a_root_without_runs_is_refused(tmp_path):
    with pytest.raises(UserError, match="no runs_mM folder"):
        reid_context.margin_runs(tmp_path)


# --- fuse ------------------------------------------------------------------------------------

def test_seeds_are_paired_each_with_the_next():
    assert reid_context.seed_pairs([2, 0, 1]) == [(0, 1), (1, 2), (2, 0)]
    assert reid_context.seed_pairs([4, 7]) == [(4, 7), (7, 4)]
    with pytest.raises(UserError, match="at least two seeds, found 1"):
        reid_context.seed_pairs([3])


def test_fused_distance_weighs_the_two_similarities():
    q1, g1 = np.array([[1.0, 0.0]]), np.array([[1.0, 0.0], [0.0, 1.0]])
    q2, g2 = np.array([[0.0, 1.0]]), g1
    dist = reid_context.fused_distance([(0.7, q1, g1), (0.3, q2, g2)])
    np.testing.assert_allclose(dist, [[1 - 0.7, 1 - 0.3]])


def _twin_split():
    """Four twins (one model and material): one query each in sequence 1, one gallery crop each
    in sequence 2. The object embedding is the same for all (ties), the context one is each
    instance's own axis."""
    pids = np.arange(1, 5)
    query = SimpleNamespace(pids=pids, seqs=np.ones(4, np.int64))
    gallery = SimpleNamespace(pids=pids, seqs=np.full(4, 2, np.int64))
    attr = np.zeros((4, 3), np.int64)
    labels = (attr, attr, np.arange(4))
    same = np.full((4, 4), 0.5)
    own = np.eye(4)
    embeddings = {}
    for seed in (0, 1):
        for kind in ("validation", "held-out"):
            embeddings[("0.1", seed, kind)] = (same, same)
            embeddings[("1", seed, kind)] = (own, own)
    splits = {kind: (query, gallery, labels) for kind in ("validation", "held-out")}
    return embeddings, splits


def test_a_context_model_that_knows_the_instance_lifts_twins_to_100():
    embeddings, splits = _twin_split()
    variants = reid_context.fusion_variants("0.1", ["1"])
    assert variants == {"object": (None, False), "object + object": ("0.1", False),
                        "object + context 1": ("1", False), "object, class given": (None, True),
                        "object + object, class given": ("0.1", True),
                        "object + context 1, class given": ("1", True)}
    results = reid_context.fusion_study(embeddings, splits, [(0, 1), (1, 0)], "0.1", variants,
                                        [0.3, 0.5])
    for kind in ("validation", "held-out"):
        fused = results[kind]["object + context 1"]
        assert [r["pair"] for r in fused["0.5"]] == ["0+1", "1+0"]
        assert all(r["mAP"] == 100.0 and r["twin"] == 0.0 for w in fused for r in fused[w])
        alone = results[kind]["object"]["1"]
        # every gallery crop ties for the object model: a random one of four comes first
        assert all(r["mAP"] < 100.0 and r["twin"] > 0.0 for r in alone)
        # two object models that embed alike rank alike
        assert results[kind]["object + object"]["0.5"] == alone
    # all four are twins of one class: the class gate changes nothing
    assert results[kind]["object, class given"] == results[kind]["object"]
    assert reid_context.chosen_weights(results) == {
        "object": "1", "object + object": "0.3", "object + context 1": "0.3",
        "object, class given": "1", "object + object, class given": "0.3",
        "object + context 1, class given": "0.3"}


def test_the_class_gate_ranks_the_querys_class_first():
    """Two classes; the object model puts the other class's crop nearest; given the class, the
    query's own crop is first."""
    query = SimpleNamespace(pids=np.array([1, 2]), seqs=np.ones(2, np.int64))
    gallery = SimpleNamespace(pids=np.array([1, 2]), seqs=np.full(2, 2, np.int64))
    attr = np.array([[0, 0, 0], [1, 1, 1]])
    labels = (attr, attr, np.arange(2))
    np.testing.assert_array_equal(reid_context.class_gate(labels),
                                  [[0, reid_context.CLASS_GATE], [reid_context.CLASS_GATE, 0]])
    swapped = np.array([[0.0, 1.0], [1.0, 0.0]])  # each query nearest the other's crop
    embeddings = {("0.1", s, k): (np.eye(2), swapped) for s in (0, 1)
                  for k in ("validation", "held-out")}
    splits = {k: (query, gallery, labels) for k in ("validation", "held-out")}
    variants = {"object": (None, False), "object, class given": (None, True)}
    results = reid_context.fusion_study(embeddings, splits, [(0, 1)], "0.1", variants, [0.5])
    assert results["validation"]["object"]["1"][0]["mAP"] == 50.0  # the right crop second
    assert results["validation"]["object, class given"]["1"][0]["mAP"] == 100.0


def test_the_fusion_report_has_each_weight_on_validation_and_the_chosen_one_held_out():
    embeddings, splits = _twin_split()
    variants = reid_context.fusion_variants("0.1", ["1"])
    results = reid_context.fusion_study(embeddings, splits, [(0, 1), (1, 0)], "0.1", variants,
                                        [0.3, 0.5])
    none = {name: {"mAP": None, "rank1": None} for name in ("class-oracle", "appearance-oracle")}
    doc = {"results": results, "chosen": reid_context.chosen_weights(results), "seeds": [0, 1],
           "object_margin": "0.1", "context_margins": ["1"], "started": "s", "date": "d",
           "cpus": 2, "load_start": "1", "load_end": "2", "command": "python -m bench.x",
           "ceilings": {"validation": none, "held-out": none}}
    lines = reid_context.fusion_lines(doc)
    row = "| object + context 1 | {} | 100.0 | 100.0 | **100.0** | 100.0 | 0.0 |"
    held = lines.index("## Held-out scenes, at the weight chosen on validation (a look only)")
    assert row.format("0.3") in lines[:held] and row.format("0.5") in lines[:held]
    assert row.format("0.3") in lines[held:] and row.format("0.5") not in lines[held:]
    assert ("Ceilings (ground truth) on the same test scenes: class-oracle mAP -, rank-1 -; "
            "appearance-oracle mAP -, rank-1 -.") in lines


# Test ids of the toy set: 9 and 10 twins, 11 and 12 one of a kind each.
TOY_LABELS = {pid: ("chair", "chair/a", "red") for pid in (1, 2, 9, 10)} | {
    pid: ("desk", f"desk/{pid}", "grey") for pid in (3, 4, 5, 6, 7, 8, 11, 12)}


def _labelled_toy(root):
    from simgen_dator.toyset import make_toy_reid_set

    make_toy_reid_set(root)
    meta = json.loads((root / "meta.json").read_text())
    meta["pids"] = {str(p): dict(zip(("class", "model", "material"), v, strict=True))
                    for p, v in TOY_LABELS.items()}
    (root / "meta.json").write_text(json.dumps(meta) + "\n")
    return root


@pytest.mark.usefixtures("one_torch_thread")
def test_fuse_runs_on_checkpoints_and_its_object_row_is_the_checkpoints_own(tmp_path):
    from simgen_dator.toyset import toy_config
    from simgen_dator.train import train

    toy = _labelled_toy(tmp_path / "toy")
    sets = tmp_path / "sets"
    for seed in (0, 1):  # one checkpoint per seed serves both margins: the sets are alike too
        train(toy, toy_config(), tmp_path / f"train_{seed}", epochs=1, max_steps=2, seed=seed,
              eval_every=0, progress=False)
    for margin in ("0.1", "1"):
        for name in reid_context.FUSE_SETS.values():
            shutil.copytree(toy, sets / name.format(margin))
        (tmp_path / f"runs_m{margin}").mkdir()
        for seed in (0, 1):
            shutil.copyfile(tmp_path / f"train_{seed}" / "last.pt",
                            tmp_path / f"runs_m{margin}" / f"baseline_s{seed}.pt")
    args = ["fuse", "--runs-root", str(tmp_path), "--sets-root", str(sets), "--context-margins",
            "1", "--weights", "0.5", "--out", str(tmp_path / "report")]
    assert reid_context.main(args) == 0
    doc = json.loads((tmp_path / "report" / "reid_context_fusion.json").read_text())
    assert doc["pairs"] == ["0+1", "1+0"] and doc["chosen"]["object + context 1"] == "0.5"
    own = reid_twins.evaluate_checkpoint(sets / "R_m0.1_val", tmp_path / "runs_m0.1" /
                                         "baseline_s1.pt")["full"]
    alone = doc["results"]["validation"]["object"]["1"][1]
    assert (alone["pair"], alone["mAP"], alone["rank1"]) == ("1+0", own["mAP"], own["rank1"])
    text = (tmp_path / "report" / "reid_context_fusion.md").read_text()
    assert "| object + context 1 | 0.5 |" in text and "python -m bench.reid_context fuse" in text


def test_fuse_refuses_bad_weights_and_sets_that_differ(tmp_path, capsys):
    from simgen_dator.toyset import make_toy_reid_set

    base = ["fuse", "--runs-root", str(tmp_path), "--sets-root", str(tmp_path),
            "--context-margins", "1", "--out", str(tmp_path / "report")]
    for bad in ("1.5", "nan", "-0.5"):
        assert reid_context.main([*base, "--weights", bad]) == 2
        assert f"--weights: {bad} is outside (0, 1)" in capsys.readouterr().err
    assert reid_context.main(base) == 2
    assert f"no ReID set at {tmp_path}/R_m0.1_val" in capsys.readouterr().err
    for margin, per_id in (("0.1", 6), ("1", 5)):
        for name in reid_context.FUSE_SETS.values():
            make_toy_reid_set(tmp_path / name.format(margin), crops_per_id=per_id)
    assert reid_context.main(base) == 2
    err = capsys.readouterr().err
    assert f"{tmp_path}/R_m1_val does not hold the crops of {tmp_path}/R_m0.1_val" in err
    assert not (tmp_path / "report").exists()
