"""DATOR training: loss goes down, exact resume, checkpoints, errors, the embedding API, DDP."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

import dator
from dator.checkpoint import read_checkpoint
from dator.config import TINY
from dator.toyset import TOY_FOCAL_PX, make_toy_reid_set, toy_config
from dator.train import train
from simgen.errors import UserError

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
    embedder = dator.load(out / "best.pt")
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
    embedder = dator.load(out / "last.pt")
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
        dator.load(out / "last.pt", config="tiny")
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"\x00not a checkpoint")
    with pytest.raises(UserError, match="not a DATOR checkpoint"):
        dator.load(junk)
    torch.save({"weights": torch.zeros(2)}, tmp_path / "other.pt")
    with pytest.raises(UserError, match="not a DATOR checkpoint"):
        dator.load(tmp_path / "other.pt")
    with pytest.raises(UserError, match="not found"):
        dator.load(tmp_path / "missing.pt")


def test_import_dator_is_cheap():
    code = "import sys, dator, dator.cli; assert 'torch' not in sys.modules, 'torch imported'"
    subprocess.run([sys.executable, "-c", code], check=True, cwd=REPO)


@pytest.mark.slow
def test_ddp_two_cpu_processes(toy_root, tmp_path):
    out = tmp_path / "ddp"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2",
           "--master_port", "29517", "-m", "dator.cli", str(toy_root), "--config", "tiny",
           "--out", str(out), "--max-steps", "3", "--eval-every", "0", "--no-progress"]
    done = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    state = read_checkpoint(out / "last.pt")
    assert state["global_step"] == 3
    # The toy set makes one PK batch per epoch (8 identities, P = 8, 4 per rank); rank 0 alone
    # writes the log, so each epoch appears once.
    assert [r["epoch"] for r in _log(out)] == [1, 2, 3]


def test_results_table(toy_root, tmp_path):
    from eval.reid_table import make_table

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

    from dator.cli import add_train_arguments, run_train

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
    import importlib.util

    spec = importlib.util.spec_from_file_location(name, REPO / "bench" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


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
    with pytest.raises(UserError, match="data.depth_encoding = 'rgb' is not one of"):
        variant.variant_config("tiny", ["data.depth_encoding=rgb"])
    out = tmp_path / "variant.md"
    assert variant.main([str(toy_root), "--set", "train.epochs=1", "--out", str(out)]) == 0
    assert "tiny[train.epochs=1], 1 epochs" in out.read_text()
    assert variant.main([str(toy_root), "--set", "train.epochs=x"]) == 2
    assert "--set 'train.epochs=x': expected a value like 60" in capsys.readouterr().err
