"""`--device` for embedders (simgen localize / evaluate): checked first, passed to the torch
embedders and to plug-in factories that take `device=`, and on the CPU the same rows as without."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from simgen_dator.toyset import make_toy_reid_set, toy_config
from simgen_dator.train import train
from simgen_eval.embedder_plugins import construct
from simgen_eval.embedders import make_embedder
from simgen_eval.perception import ObjectObservation

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _crop(seed: int, size: int = 32) -> ObjectObservation:
    rng = np.random.default_rng(seed)
    return ObjectObservation(instance_id=seed, frame=0, sequence="seq_00", bbox=(0, 0, size, size),
                             rgb=rng.integers(0, 256, (size, size, 3), dtype=np.uint8),
                             depth=rng.uniform(0.5, 3.0, (size, size)).astype(np.float32),
                             mask=np.ones((size, size), bool), points=np.zeros((0, 3)),
                             colors=np.zeros((0, 3), np.float32), pixel_count=size * size,
                             focal_px=(525.0, 525.0))


def test_a_factory_gets_the_device_only_when_it_takes_one_and_one_was_asked():
    def with_device(argument=None, seed=0, device="unset"):
        return argument, seed, device

    def without(argument=None, seed=0):
        return argument, seed

    assert construct(with_device, "a", 3, "cuda:1") == ("a", 3, "cuda:1")
    assert construct(with_device, None, 3, None) == (None, 3, "unset")  # not asked: its default
    assert construct(without, "a", 3, "cuda") == ("a", 3)


def test_random_vit_on_the_cpu_device_gives_the_default_rows():
    crops = [_crop(k) for k in range(3)]
    default = make_embedder("random-vit", seed=0).embed(crops)
    placed = make_embedder("random-vit", seed=0, device="cpu")
    assert placed.device == "cpu"
    np.testing.assert_array_equal(placed.embed(crops), default)


def test_dator_on_the_cpu_device_gives_the_default_rows(tmp_path):
    root = make_toy_reid_set(tmp_path / "toy")
    train(root, toy_config(), tmp_path / "ckpt", epochs=1, max_steps=2, eval_every=0,
          progress=False)
    spec = f"dator:{tmp_path / 'ckpt' / 'best.pt'}"
    crops = [_crop(k) for k in range(3)]
    default = make_embedder(spec).embed(crops)
    placed = make_embedder(spec, device="cpu")
    assert next(placed.model.model.parameters()).device == torch.device("cpu")
    np.testing.assert_array_equal(placed.embed(crops), default)


@pytest.mark.parametrize("command", ["localize", "evaluate"])
def test_a_device_this_torch_cannot_use_is_one_line_and_exit_2(tmp_path, capsys, command):
    from simgen.cli import main

    target = tmp_path / "anything"
    target.mkdir()
    assert main([command, str(target), "--device", "tpu"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "--device 'tpu' is not a torch device" in err
    if not torch.cuda.is_available():
        assert main([command, str(target), "--device", "cuda"]) == 2
        err = capsys.readouterr().err.strip()
        assert err.count("\n") == 0 and "--device cuda: this torch has no CUDA" in err
    assert list(target.iterdir()) == []  # refused before anything was written
