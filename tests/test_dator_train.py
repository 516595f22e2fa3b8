"""DATOR training: loss goes down, exact resume, checkpoints, errors, the embedding API, DDP."""

from __future__ import annotations

import dataclasses
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

import simgen_dator
from simgen.errors import UserError
from simgen_dator.checkpoint import read_checkpoint
from simgen_dator.config import TINY, get_config
from simgen_dator.toyset import TOY_FOCAL_PX, make_toy_reid_set, toy_config
from simgen_dator.train import train

REPO = Path(__file__).resolve().parents[1]


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def toy_root(tmp_path_factory):
    return make_toy_reid_set(tmp_path_factory.mktemp("toy_reid"))


@pytest.fixture(scope="module")
def trained(toy_root, tmp_path_factory):
    """A toy model trained for 2 epochs with evaluation: (out_dir, result)."""
    out = tmp_path_factory.mktemp("trained")
    result = train(toy_root, toy_config(), out, epochs=2, progress=False)
    return out, result


def _log(out: Path) -> list[dict]:
    return [json.loads(line) for line in (out / "log.jsonl").read_text().splitlines()]


def test_training_lowers_the_loss(toy_root, tmp_path):
    config = toy_config().replace(
        data={"erase_p": 0.0, "depth_holes_p": 0.0}, train={"p_rgb": 0.0, "p_depth": 0.0}
    )
    # 8 epochs: the tiny recipe's auxiliary per-path losses (part of "loss") fall more slowly.
    train(toy_root, config, tmp_path, epochs=8, eval_every=0, progress=False)
    losses = [r["loss"] for r in _log(tmp_path)]
    assert len(losses) == 8
    assert losses[-1] < 0.8 * losses[0], losses


def test_outputs_log_and_best_checkpoint(trained):
    out, result = trained
    records = _log(out)
    assert [r["epoch"] for r in records] == [1, 2]
    for record in records:
        assert {"loss", "ce", "triplet", "lr", "images_per_s"} <= set(record)
        assert set(record["eval"]) == {"full", "rgb", "depth"}
        assert {"mAP", "rank1"} <= set(record["eval"]["full"])
    assert (out / "last.pt").is_file() and (out / "best.pt").is_file()
    state = read_checkpoint(out / "last.pt")
    assert state["config_name"] == "toy" and state["config"]["model"]["embed_dim"] == 32
    assert state["epoch"] == 2 and state["step_in_epoch"] == 0
    assert {"model", "optimizer", "scheduler", "global_step", "seed", "rng"} <= set(state)
    assert result["best_mAP"] == max(r["eval"]["full"]["mAP"] for r in records)
    assert not list(out.glob(".*tmp*"))  # temporary names were renamed away


def test_resume_takes_the_same_next_step(toy_root, tmp_path):
    config = toy_config()  # 5 steps per epoch: stopping at 4 interrupts the first epoch
    straight, first, resumed = tmp_path / "straight", tmp_path / "part", tmp_path / "part"
    train(toy_root, config, straight, epochs=2, max_steps=8, eval_every=0, progress=False)
    train(toy_root, config, first, epochs=2, max_steps=4, eval_every=0, progress=False)
    mid = read_checkpoint(first / "last.pt")
    assert (mid["epoch"], mid["step_in_epoch"], mid["global_step"]) == (0, 4, 4)
    train(toy_root, config, resumed, max_steps=8, eval_every=0, resume=True, progress=False)

    a, b = read_checkpoint(straight / "last.pt"), read_checkpoint(resumed / "last.pt")
    assert a["global_step"] == b["global_step"] == 8
    for key, value in a["model"].items():
        assert torch.equal(value, b["model"][key]), key
    for key, value in a["optimizer"]["state"].items():
        for name, tensor in value.items():
            assert torch.equal(torch.as_tensor(tensor), torch.as_tensor(
                b["optimizer"]["state"][key][name])), (key, name)
    assert a["scheduler"] == b["scheduler"]
    # The loss of the second epoch's steps is the same in both runs.
    assert _log(straight)[-1]["loss"] == _log(resumed)[-1]["loss"]


def test_progress_and_summary_agree_on_a_stop_inside_an_epoch(toy_root, tmp_path, capsys):
    """5 steps per epoch, stopped at 7: the progress says epoch 2 stopped after 2 of its 5 steps
    and that 1 epoch is complete, which is the summary's epochs_done; the run's bar counts the 7
    steps of the whole run with its ETA."""
    result = train(toy_root, toy_config(), tmp_path, epochs=3, max_steps=7, eval_every=0)
    err = capsys.readouterr().err
    assert "epoch 1: loss" in err and "epoch 2 (stopped after 2 of 5 steps): loss" in err
    assert "1 of 3 epochs complete, stopped at step 2 of epoch 2 (7 steps in all)" in err
    assert (result["epochs_done"], result["steps_in_epoch"], result["global_step"]) == (1, 2, 7)
    assert [(r["epoch"], r["complete"]) for r in _log(tmp_path)] == [(1, True), (2, False)]
    assert re.search(r"epoch 2/3: +\d+%\|.*\| 7/7 steps \[[\d:]+, ETA [\d:]+", err), err
    assert "/5 steps" not in err  # no bar of one epoch alone


def test_loss_plot_is_written_from_the_log(trained):
    import cv2

    from simgen_dator.loss_plot import loss_figure_png, read_log

    out, _ = trained
    image = cv2.imread(str(out / "loss.png"))
    assert image is not None and image.shape == (400, 700, 3)
    assert not list(out.glob(".loss*"))  # written through a temporary name, renamed
    records = read_log(out / "log.jsonl")
    assert (out / "loss.png").read_bytes() == loss_figure_png(records, "DATOR toy: 10 steps")
    other = [{**r, "loss": 2 * r["loss"]} for r in records]
    assert loss_figure_png(other, "DATOR toy: 10 steps") != (out / "loss.png").read_bytes()


def test_adamw_is_fused_and_a_resumed_older_run_keeps_its_unfused_step():
    """The AdamW step is torch's fused kernel; its update is AdamW's (one step from the same
    state lands within float rounding of the unfused one), and an optimizer state saved before
    the change (fused unset) loads as unfused, so a resumed run keeps the step it began with."""
    from simgen_dator.model import build_model
    from simgen_dator.train import make_optimizer

    config = get_config("tiny")
    models = [build_model(config, 5, seed=0) for _ in range(2)]
    fused = make_optimizer(models[0], config)
    assert all(g["fused"] is True for g in fused.param_groups)
    old_state = fused.state_dict()
    for group in old_state["param_groups"]:
        group["fused"] = None  # what a checkpoint made with torch's default holds
    unfused = make_optimizer(models[1], config)
    unfused.load_state_dict(old_state)
    assert all(g["fused"] is None for g in unfused.param_groups)
    generator = torch.Generator().manual_seed(0)
    for model in models:
        for p in model.parameters():
            p.grad = torch.randn(p.shape, generator=generator)
        generator = torch.Generator().manual_seed(0)  # the same gradients for both
    fused.step()
    unfused.step()
    pairs = list(zip(models[0].parameters(), models[1].parameters(), strict=True))
    assert any(not torch.equal(a, b) for a, b in pairs)  # two kernels, not one
    for a, b in pairs:
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-7)


def test_existing_checkpoints_need_resume_or_overwrite(trained, toy_root, tmp_path):
    out, _ = trained
    before = (out / "last.pt").read_bytes()
    with pytest.raises(UserError, match="already holds checkpoints.*--resume.*--overwrite"):
        train(toy_root, toy_config(), out, epochs=1, progress=False)
    assert (out / "last.pt").read_bytes() == before
    with pytest.raises(UserError, match="nothing to resume"):
        train(toy_root, toy_config(), tmp_path, resume=True, progress=False)


def test_resume_with_another_config_is_refused(trained, toy_root):
    out, _ = trained
    with pytest.raises(UserError, match="is from config 'toy', not 'tiny'"):
        train(toy_root, "tiny", out, resume=True, progress=False)
    wider = toy_config().replace(model={"lora_rank": 3})
    with pytest.raises(UserError, match="different 'toy' config.*model.lora_rank"):
        train(toy_root, wider, out, resume=True, progress=False)


def test_bad_inputs(tmp_path, toy_root):
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(UserError, match="not a ReID set"):
        train(empty, toy_config(), tmp_path / "out", progress=False)
    with pytest.raises(UserError, match=r"unknown DATOR config 'big' \(known: paper, tiny\)"):
        train(toy_root, "big", tmp_path / "out", progress=False)
    with pytest.raises(UserError, match="backbone weights file not found"):
        train(toy_root, toy_config(), tmp_path / "out", backbone_weights=tmp_path / "no.pth",
              progress=False)
    assert not (tmp_path / "out").exists()  # nothing written on a refused start


def test_load_and_embed(trained):
    out, _ = trained
    embedder = simgen_dator.load(out / "best.pt")
    F = TOY_FOCAL_PX  # the toy config inherits tiny's "xyz" depth encoding
    rng = np.random.default_rng(0)
    sizes = [(40, 20), (73, 31), (16, 16)]
    rgb = [rng.integers(0, 256, size=(h, w, 3), dtype=np.uint8) for h, w in sizes]
    depth = [rng.uniform(0.5, 3, size=(h, w)).astype(np.float32) for h, w in sizes]
    for mode in ("full", "rgb", "depth"):
        emb = embedder.embed(rgb, depth, mode=mode, focal_px=F)
        assert emb.shape == (3, 32) and emb.dtype == np.float32
        assert np.allclose(np.linalg.norm(emb, axis=1), 1.0, atol=1e-5)
    assert np.array_equal(embedder.embed(rgb, depth, focal_px=F),
                          embedder.embed(rgb, depth, focal_px=F))
    assert embedder.embed([], []).shape == (0, 32)
    with pytest.raises(UserError, match="unknown embedding mode"):
        embedder.embed(rgb, depth, mode="both", focal_px=F)
    with pytest.raises(UserError, match="must be \\(h, w, 3\\) uint8"):
        embedder.embed([rgb[0].astype(np.float32)], depth[:1], focal_px=F)
    with pytest.raises(UserError, match="depth crop 0 has shape"):
        embedder.embed(rgb[:1], depth[1:2], focal_px=F)


def test_xyz_depth_model_embeds_with_focal(trained):
    out, _ = trained
    embedder = simgen_dator.load(out / "last.pt")
    assert embedder.needs_focal
    assert embedder.model.depth_backbone.patch_embed.proj.in_channels == 3
    rng = np.random.default_rng(1)
    rgb = [rng.integers(0, 256, size=(40, 20, 3), dtype=np.uint8) for _ in range(2)]
    depth = [rng.uniform(0.5, 3, size=(40, 20)).astype(np.float32) for _ in range(2)]
    with pytest.raises(UserError, match="pass focal_px"):
        embedder.embed(rgb, depth)
    near = embedder.embed(rgb, depth, mode="depth", focal_px=300.0)
    far = embedder.embed(rgb, depth, mode="depth", focal_px=[(600.0, 600.0)] * 2)
    assert near.shape == (2, 32) and not np.allclose(near, far)  # metric size is seen


def test_load_errors(trained, tmp_path):
    out, _ = trained
    with pytest.raises(UserError, match="is from config 'toy', not 'tiny'"):
        simgen_dator.load(out / "last.pt", config="tiny")
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"\x00not a checkpoint")
    with pytest.raises(UserError, match="not a DATOR checkpoint"):
        simgen_dator.load(junk)
    torch.save({"weights": torch.zeros(2)}, tmp_path / "other.pt")
    with pytest.raises(UserError, match="not a DATOR checkpoint"):
        simgen_dator.load(tmp_path / "other.pt")
    with pytest.raises(UserError, match="not found"):
        simgen_dator.load(tmp_path / "missing.pt")


def test_import_dator_is_cheap():
    code = "import sys, simgen_dator, simgen_dator.cli; assert 'torch' not in sys.modules, 'torch imported'"
    subprocess.run([sys.executable, "-c", code], check=True, cwd=REPO)


@pytest.mark.slow
def test_ddp_two_cpu_processes(toy_root, tmp_path):
    out = tmp_path / "ddp"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    # --standalone: a free port of torchrun's choosing, so that two runs of the suite on one
    # machine do not meet on a fixed one
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
           "-m", "simgen_dator.cli", str(toy_root), "--config", "tiny",
           "--out", str(out), "--max-steps", "3", "--eval-every", "0", "--no-progress"]
    done = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    state = read_checkpoint(out / "last.pt")
    assert state["global_step"] == 3
    # The toy set makes one PK batch per epoch (8 identities, P = 8, 4 per rank); rank 0 alone
    # writes the log, so each epoch appears once.
    assert [r["epoch"] for r in _log(out)] == [1, 2, 3]


def test_results_table(toy_root, tmp_path):
    from simgen_eval.reid_table import make_table

    out = tmp_path / "table.md"
    text = make_table(toy_root, toy_config(), out, epochs=1, baselines=["colorhist"],
                      progress=False)
    assert out.read_text() == text
    for row in ("colour histogram", "DATOR, RGB-D", "colour-only", "depth-only"):
        assert row in text
    dator_lines = [line for line in text.splitlines() if line.startswith("| DATOR")]
    assert len(dator_lines) == 3 and all(line.count("|") == 5 for line in dator_lines)
    assert re.search(r"^Training: \d+ steps in [\d.]+ min \(\d+ images/s", text, re.M)
    assert re.search(r"^Inference \(RGB-D, batch 64\): \d+ crop pairs/s", text, re.M)


def test_cli_glue(toy_root, tmp_path):
    import argparse

    from simgen_dator.cli import add_train_arguments, run_train

    parser = argparse.ArgumentParser()
    add_train_arguments(parser)
    args = parser.parse_args([str(toy_root), "--config", "tiny", "--out", str(tmp_path / "c"),
                              "--max-steps", "1", "--eval-every", "0", "--no-progress"])
    assert run_train(args) == 0
    assert read_checkpoint(tmp_path / "c" / "last.pt")["config_name"] == "tiny"
    args = parser.parse_args([str(toy_root), "--config", "nope", "--out", str(tmp_path / "d")])
    with pytest.raises(UserError, match="unknown DATOR config"):
        run_train(args)


def _bench_script(name: str):
    import importlib

    return importlib.import_module(f"bench.{name}")


def test_variant_driver_overrides_and_errors(toy_root, tmp_path, capsys):
    variant = _bench_script("dator_variant")
    assert variant.parse_override("train.epochs=60") == ("train", "epochs", 60)
    assert variant.parse_override("data.depth_encoding=relative") == \
        ("data", "depth_encoding", "relative")
    config = variant.variant_config("tiny", ["data.depth_encoding=relative", "train.epochs=2"])
    assert config.data.depth_encoding == "relative" and config.train.epochs == 2
    assert config.model == TINY.model  # nothing else changes
    with pytest.raises(UserError, match="expected SECTION.FIELD=VALUE"):
        variant.parse_override("epochs=3")
    with pytest.raises(UserError, match="train has no field 'epoch'"):
        variant.variant_config("tiny", ["train.epoch=3"])
    with pytest.raises(UserError, match=r"^data.depth_encoding: unknown depth encoding 'rgb' "
                                        r"\(known: relative, xyz\)$"):
        variant.variant_config("tiny", ["data.depth_encoding=rgb"])
    with pytest.raises(UserError, match=r"^train.epochs: 1000000000000 is outside \[1, 100000\]$"):
        variant.variant_config("tiny", ["train.epochs=1000000000000"])
    with pytest.raises(UserError, match=r"^train.lr: 1000.0 is outside \[1e-12, 100.0\]$"):
        variant.variant_config("tiny", ["train.lr=1e3"])
    out = tmp_path / "variant.md"
    assert variant.main([str(toy_root), "--set", "train.epochs=1", "--out", str(out)]) == 0
    assert "tiny[train.epochs=1], 1 epochs" in out.read_text()
    assert variant.main([str(toy_root), "--set", "train.epochs=x"]) == 2
    assert "--set 'train.epochs=x': expected a value like 60" in capsys.readouterr().err


# ---------------------------------------------------------------- faithful to the paper


def test_schedule_spans_the_steps_the_sampler_yields(toy_root, trained):
    from simgen_dator.data import pk_epoch_batches
    from simgen_dator.train import epoch_step_counts, nominal_steps_per_epoch, schedule_steps

    out, _ = trained
    pids = np.repeat(np.arange(1, 9), 6)  # the toy set: 8 identities x 6 crops
    counts = epoch_step_counts(pids, 4, 2, seed=0, epochs=2)
    assert counts == [len(pk_epoch_batches(pids, 4, 2, 0, e)) for e in range(2)] == [5, 5]
    assert sum(counts) < 2 * nominal_steps_per_epoch(pids, 4, 2)  # epochs end early
    assert schedule_steps([5, 5, 6], 0.5) == (16, 3) and schedule_steps([5, 5], 1.5) == (10, 8)
    state = read_checkpoint(out / "last.pt")
    assert state["schedule"] == {"total_steps": 10, "warmup_steps": 3} == {
        "total_steps": state["global_step"], "warmup_steps": 3}
    records = _log(out)
    assert records[-1]["lr"] == 0.0  # the cosine reaches 0 at the last step, not 5% short of it
    assert records[0]["lr"] > 0.5 * toy_config().train.lr


def _timm_weights(path: Path) -> Path:
    from simgen_dator.vit import VisionTransformer

    config = toy_config()
    vit = VisionTransformer(img_size=(config.data.height, config.data.width), patch_size=8,
                            embed_dim=32, depth=2, num_heads=2)
    vit.init_weights(torch.Generator().manual_seed(5))
    torch.save(vit.state_dict(), path)
    return path


def test_backbone_weights_set_and_record_the_normalisation(toy_root, tmp_path):
    import hashlib

    from simgen_dator.data import normalize_rgb

    weights = _timm_weights(tmp_path / "vit.pth")
    out = tmp_path / "google"
    train(toy_root, toy_config(), out, max_steps=1, eval_every=0, backbone_weights=weights,
          progress=False)
    state = read_checkpoint(out / "last.pt")
    assert state["backbone"] == {"family": "google-vit", "mean": (0.5, 0.5, 0.5),
                                 "std": (0.5, 0.5, 0.5), "file": "vit.pth",
                                 "sha256": hashlib.sha256(weights.read_bytes()).hexdigest()}
    embedder = simgen_dator.load(out / "last.pt")
    assert embedder.config.data.rgb_mean == (0.5, 0.5, 0.5)
    rgb = np.full((1, 4, 4, 3), 0.75, np.float32)
    plain = dataclasses.replace(embedder.config.data, rgb_norm="imagenet")
    assert np.allclose(normalize_rgb(rgb, plain), 0.5)  # (0.75 - 0.5) / 0.5
    # tiny's grey-world gains scale the crop mean to 0.45 first: (0.45 - 0.5) / 0.5
    assert np.allclose(normalize_rgb(rgb, embedder.config.data), -0.1)
    train(toy_root, toy_config(), tmp_path / "deit", max_steps=1, eval_every=0,
          backbone_weights=weights, backbone_family="imagenet", progress=False)
    deit = read_checkpoint(tmp_path / "deit" / "last.pt")
    assert deit["backbone"]["family"] == "imagenet"
    assert tuple(deit["config"]["data"]["rgb_std"]) == (0.229, 0.224, 0.225)
    random = read_checkpoint(_trained_random(toy_root, tmp_path / "random") / "last.pt")
    assert random["backbone"]["family"] == "random" and random["backbone"]["file"] is None
    other = _timm_weights(tmp_path / "other.pth")
    with torch.no_grad():  # different bytes
        state = torch.load(other, weights_only=True)
        state["norm.bias"] += 1.0
        torch.save(state, other)
    with pytest.raises(UserError, match="are not what the checkpoint started from"):
        train(toy_root, None, out, max_steps=2, resume=True, backbone_weights=other,
              progress=False)
    with pytest.raises(UserError, match="--backbone-family 'imagenet' differs"):
        train(toy_root, None, out, max_steps=2, resume=True, backbone_family="imagenet",
              progress=False)
    train(toy_root, None, out, max_steps=2, resume=True, backbone_weights=weights,
          progress=False)  # the same weights again are fine
    assert read_checkpoint(out / "last.pt")["global_step"] == 2


def _trained_random(toy_root, out: Path) -> Path:
    train(toy_root, toy_config(), out, max_steps=1, eval_every=0, progress=False)
    return out


def test_retrieval_feature_is_a_config_field(trained):
    from simgen_dator.embed import embed_arrays

    out, _ = trained
    assert get_config("paper").model.retrieval_feature == "pre_bn"
    assert get_config("tiny").model.retrieval_feature == "bn"
    embedder = simgen_dator.load(out / "last.pt")
    model = embedder.model
    rng = np.random.default_rng(3)
    config = embedder.config
    rgb = rng.normal(size=(3, 3, config.data.height, config.data.width)).astype(np.float32)
    depth = rng.normal(size=(3, 3, config.data.height, config.data.width)).astype(np.float32)
    with torch.no_grad():
        raw = model.eval()(torch.from_numpy(rgb), torch.from_numpy(depth))
    unit = torch.nn.functional.normalize
    bn = embed_arrays(model, rgb, depth)
    assert np.allclose(bn, unit(raw.bn_feat, dim=1).numpy(), atol=1e-5)
    model.retrieval_feature = "pre_bn"
    pre = embed_arrays(model, rgb, depth)
    assert np.allclose(pre, unit(raw.feat, dim=1).numpy(), atol=1e-5)
    assert not np.allclose(pre, bn, atol=1e-3)
    with pytest.raises(UserError, match=r"^model.retrieval_feature: unknown retrieval feature "
                                        r"'gap' \(known: bn, pre_bn\)$"):
        get_config("tiny").replace(model={"retrieval_feature": "gap"})


def test_paper_loss_and_modality_dropout_names():
    paper, tiny = get_config("paper"), get_config("tiny")
    assert paper.train.label_smoothing == 0.0  # L = L_CE + L_triplet
    # p_rgb: probability of (f_RGB, 0), colour only; tiny keeps only depth more often.
    assert (tiny.train.p_rgb, tiny.train.p_depth) == (0.15, 0.3)
    old_names = tiny.replace(train={"p_rgb_drop": 0.4, "p_depth_drop": 0.1})
    assert (old_names.train.p_depth, old_names.train.p_rgb) == (0.4, 0.1)
    with pytest.raises(UserError, match=r"^train.lr: nan is not a finite number$"):
        tiny.replace(train={"lr": float("nan")})
    with pytest.raises(UserError, match=r"^data.rgb_std\[1\]: 0.0 is outside \[1e-06, 1000.0\]$"):
        tiny.replace(data={"rgb_std": (0.5, 0.0, 0.5)})


def _as_old_checkpoint(state: dict) -> dict:
    """A checkpoint as the first format wrote it: old modality-dropout names, no normalisation,
    retrieval feature, backbone, run or schedule records."""
    old = {k: v for k, v in state.items() if k not in ("backbone", "run", "schedule")}
    config = {section: dict(values) if isinstance(values, dict) else values
              for section, values in state["config"].items()}
    train_section = config["train"]
    train_section["p_rgb_drop"] = train_section.pop("p_depth")
    train_section["p_depth_drop"] = train_section.pop("p_rgb")
    for key in ("rgb_mean", "rgb_std"):
        config["data"].pop(key)
    config["model"].pop("retrieval_feature")
    old["config"] = config
    return old


def test_old_checkpoints_still_load_and_resume(trained, toy_root, tmp_path):
    out, _ = trained
    state = read_checkpoint(out / "last.pt")
    legacy = tmp_path / "legacy"
    legacy.mkdir()
    torch.save(_as_old_checkpoint(state), legacy / "last.pt")
    old, new = simgen_dator.load(legacy / "last.pt"), simgen_dator.load(out / "last.pt")
    assert old.config == new.config  # names mapped, the missing fields' defaults are the old ways
    assert (old.config.train.p_rgb, old.config.train.p_depth) == (0.15, 0.3)
    assert old.config.data.rgb_mean == (0.485, 0.456, 0.406)
    rng = np.random.default_rng(0)
    rgb = [rng.integers(0, 256, size=(40, 20, 3), dtype=np.uint8)]
    depth = [rng.uniform(0.5, 3, size=(40, 20)).astype(np.float32)]
    assert np.array_equal(old.embed(rgb, depth, focal_px=TOY_FOCAL_PX),
                          new.embed(rgb, depth, focal_px=TOY_FOCAL_PX))
    # Resume an old checkpoint stopped mid-run (the fixture's run is complete): it records no
    # eval_every, so an explicit one cannot differ from it.
    partial = tmp_path / "partial"
    train(toy_root, toy_config(), partial, epochs=2, max_steps=2, eval_every=0, progress=False)
    torch.save(_as_old_checkpoint(read_checkpoint(partial / "last.pt")), partial / "last.pt")
    train(toy_root, None, partial, max_steps=3, eval_every=0, resume=True, progress=False)
    resumed = read_checkpoint(partial / "last.pt")
    assert resumed["global_step"] == 3 and resumed["seed"] == state["seed"]
    assert resumed["run"] == {"eval_every": 0, "random_backbone": False}
    # The schedule of a checkpoint without one is the one it was started with (nominal steps).
    assert resumed["schedule"] == {"total_steps": 2 * 6, "warmup_steps": 3}


# ---------------------------------------------------------------- speed without other results


def test_two_path_threads_give_the_same_bits_as_one(toy_root, tmp_path):
    config = toy_config()
    runs = {}
    for n in (1, 2):
        out = tmp_path / f"paths{n}"
        result = train(toy_root, config, out, epochs=2, max_steps=7, eval_every=0,
                       progress=False, path_threads=n, threads=1)
        assert result["global_step"] == 7
        runs[n] = read_checkpoint(out / "last.pt")
        runs[n]["log"] = [{k: r[k] for k in ("loss", "ce", "triplet", "lr")} for r in _log(out)]
    one, two = runs[1], runs[2]
    assert one["log"] == two["log"]
    assert one["model"].keys() == two["model"].keys()
    for key, value in one["model"].items():
        assert torch.equal(value, two["model"][key]), key
    moved = [k for k, v in one["model"].items()
             if v.is_floating_point() and "rgb_backbone" in k and "lora" not in k]
    initial = simgen_dator.model.build_model(config, 8, seed=0).state_dict()
    assert any(not torch.equal(one["model"][k], initial[k]) for k in moved)  # it trained
    with pytest.raises(UserError, match=r"^--path-threads: 3 is outside \[1, 2\]$"):
        train(toy_root, config, tmp_path / "bad", path_threads=3, progress=False)


def test_bf16_refused_on_a_cpu_without_it(toy_root, tmp_path, monkeypatch):
    import simgen_dator.train as train_module

    config = toy_config().replace(train={"bf16": True})
    monkeypatch.setattr(train_module, "cpu_has_bf16", lambda: False)
    with pytest.raises(UserError, match="sets train.bf16, but this CPU has no bf16 instructions"):
        train(toy_root, config, tmp_path / "bf16", max_steps=1, eval_every=0, progress=False,
              device="cpu")
    assert not (tmp_path / "bf16").exists()  # refused before anything was written


def test_channels_last_trains_the_same_model_in_nhwc(toy_root, tmp_path):
    """train.channels_last keeps the convolutions' weights (and the images) in NHWC: the same
    arithmetic in another layout, so the same losses and weights up to float rounding."""
    runs = {}
    for nhwc in (False, True):
        out = tmp_path / f"nhwc_{nhwc}"
        config = toy_config().replace(train={"channels_last": nhwc})
        train(toy_root, config, out, epochs=2, max_steps=7, eval_every=0, progress=False,
              threads=1)
        runs[nhwc] = read_checkpoint(out / "last.pt")
        runs[nhwc]["log"] = [r["loss"] for r in _log(out)]
    plain, nhwc = runs[False], runs[True]
    assert plain["config"]["train"]["channels_last"] is False
    assert nhwc["config"]["train"]["channels_last"] is True
    np.testing.assert_allclose(nhwc["log"], plain["log"], rtol=1e-4)
    convs = [k for k, v in nhwc["model"].items() if v.dim() == 4]
    assert any("patch_embed" in k for k in convs) and any("weighing" in k for k in convs), convs
    for key in convs:
        assert nhwc["model"][key].is_contiguous(memory_format=torch.channels_last), key
        if plain["model"][key].shape[-2:] != (1, 1):  # a 1x1 kernel is both layouts at once
            assert not plain["model"][key].is_contiguous(memory_format=torch.channels_last), key
    # AdamW scales each step by its own gradient's size, so near-zero gradients amplify the
    # rounding: compare how far the two runs are apart with how far training moved the weights
    initial = simgen_dator.model.build_model(toy_config(), 8, seed=0).state_dict()
    floats = [k for k, v in plain["model"].items() if v.is_floating_point()]
    apart = torch.cat([(nhwc["model"][k] - plain["model"][k]).flatten() for k in floats])
    moved = torch.cat([(plain["model"][k] - initial[k]).flatten() for k in floats])
    assert apart.norm() < 1e-3 * moved.norm(), (apart.norm(), moved.norm())


def test_speed_bench_runs_every_variant_on_the_same_batches(toy_root, tmp_path):
    """bench/dator_speed.py: one row per variant; those with the same arithmetic start from the
    same losses (channels-last up to float rounding)."""
    speed = _bench_script("dator_speed")
    out = tmp_path / "speed.md"
    assert speed.main([str(toy_root), "--steps", "1", "--rounds", "1", "--out", str(out)]) == 0
    rows = {}
    for line in out.read_text().splitlines():
        cells = [c.strip() for c in line.strip("|").split("|")]
        if len(cells) == 4 and cells[0].startswith(("before", "now")):
            rows[cells[0]] = [float(x) for x in cells[3].split(", ")]
    assert {"before, 1 thread", "now, 2 path threads", "now, 2 path threads, unfused AdamW",
            "now, 2 path threads, channels-last"} <= set(rows)
    assert rows["now, 2 path threads"] == rows["before, 1 thread"]
    np.testing.assert_allclose(rows["now, 2 path threads, channels-last"],
                               rows["now, 2 path threads"], rtol=1e-4)
    with pytest.raises(UserError, match=r"^ReID set not found: .*missing"):
        speed.main([str(tmp_path / "missing")])


def test_the_default_step_keeps_the_batch_layouts(toy_root):
    """Off, train.channels_last leaves the images as the batch has them (colour in NHWC strides,
    stacked from HWC crops; depth NCHW): a copy to another layout changes which convolution
    kernel runs, and with it the default run's bits. On, both are NHWC."""
    from simgen_dator.data import load_split, make_train_batch
    from simgen_dator.step import _tensors

    config = toy_config()
    crops = load_split(toy_root, "bounding_box_train", config.data)
    labels = np.zeros(len(crops), dtype=np.int64)
    batch = make_train_batch(crops, np.arange(4), np.arange(4), labels, data=config.data,
                             train=config.train, seed=0, epoch=0, step=0)
    rgb, depth, *_ = _tensors(batch, torch.device("cpu"), config)
    assert rgb.stride() == tuple(s // batch.rgb.itemsize for s in batch.rgb.strides)
    assert rgb.is_contiguous(memory_format=torch.channels_last) and depth.is_contiguous()
    nhwc = config.replace(train={"channels_last": True})
    for image in _tensors(batch, torch.device("cpu"), nhwc)[:2]:
        assert image.is_contiguous(memory_format=torch.channels_last)
    model = simgen_dator.model.build_model(config, 8, seed=0)
    assert simgen_dator.step.to_memory_format(model, config) is model
    assert model.rgb_backbone.patch_embed.proj.weight.is_contiguous()


def test_without_evaluation_best_is_the_last_checkpoint(toy_root, tmp_path, capsys):
    """--eval-every 0 used to leave no best.pt, so `dator:OUT/best.pt` did not exist. Now a
    finished run's best.pt is its last checkpoint, marked so, and the summary says it."""
    from simgen_dator.checkpoint import BEST_IS_LAST
    from simgen_eval.embedders import make_embedder

    result = train(toy_root, toy_config(), tmp_path, epochs=2, max_steps=7, eval_every=0)
    assert result["best"] == "best.pt = last.pt: no evaluation ran"
    assert "best.pt = last.pt: no evaluation ran" in capsys.readouterr().err
    best, last = read_checkpoint(tmp_path / "best.pt"), read_checkpoint(tmp_path / "last.pt")
    assert best["best"] == BEST_IS_LAST["best"] == {"chosen_as": "last",
                                                    "reason": "no evaluation ran"}
    assert "best" not in last and best["global_step"] == last["global_step"] == 7
    assert best["model"].keys() == last["model"].keys()
    assert all(torch.equal(best["model"][k], last["model"][k]) for k in last["model"])
    rng = np.random.default_rng(2)
    rgb = [rng.integers(0, 256, size=(40, 20, 3), dtype=np.uint8) for _ in range(3)]
    depth = [rng.uniform(0.5, 3, size=(40, 20)).astype(np.float32) for _ in range(3)]
    embedded = simgen_dator.load(tmp_path / "best.pt").embed(rgb, depth, focal_px=TOY_FOCAL_PX)
    assert np.array_equal(embedded, simgen_dator.load(tmp_path / "last.pt").embed(
        rgb, depth, focal_px=TOY_FOCAL_PX))
    assert make_embedder(f"dator:{tmp_path / 'best.pt'}").name == f"dator:{tmp_path / 'best.pt'}"

    # Resumed with no evaluation still: best.pt follows the new last checkpoint.
    train(toy_root, None, tmp_path, max_steps=9, resume=True, progress=False)
    best = read_checkpoint(tmp_path / "best.pt")
    assert best["global_step"] == 9 and best["best"] == BEST_IS_LAST["best"]


def test_a_stop_before_the_first_scheduled_evaluation_evaluates_at_the_stop(toy_root, tmp_path):
    """eval_every past the run's end, stopped by max_steps: the last round evaluates, so best.pt
    is chosen by its mAP (a byte copy of last.pt, no BEST_IS_LAST mark)."""
    result = train(toy_root, toy_config(), tmp_path, epochs=2, max_steps=3, eval_every=50,
                   progress=False)
    assert [("eval" in r) for r in _log(tmp_path)] == [True]
    assert result["best_mAP"] >= 0
    assert result["best"] == f"best.pt: the checkpoint of the best full-mode mAP " \
                             f"({result['best_mAP']:.2f})"
    assert (tmp_path / "best.pt").read_bytes() == (tmp_path / "last.pt").read_bytes()
    assert "best" not in read_checkpoint(tmp_path / "best.pt")
