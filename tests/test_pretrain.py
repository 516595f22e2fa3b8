"""simgen pretrain (simgen_dator.pretrain): masked image modelling of both backbones, and the
file simgen train --backbone-weights loads path by path."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from simgen.errors import UserError
from simgen.options import load_options
from simgen_dator.backbone import PRETRAINED, backbone_states, describe_backbone
from simgen_dator.config import PretrainOptions
from simgen_dator.data import load_split
from simgen_dator.model import build_model
from simgen_dator.pretrain import (
    MaskedImageModel,
    build_models,
    draw_mask,
    masked_l1,
    patchify,
    pick_crops,
    pretrain,
    pretrain_config,
    step_batch,
)
from simgen_dator.toyset import make_toy_reid_set, toy_config
from simgen_dator.train import DistContext, _build_model, train
from simgen_dator.vit import VisionTransformer


def options(**values) -> PretrainOptions:
    return load_options(PretrainOptions, {"steps": 30, "batch_size": 16, "lr": 3e-3,
                                          "threads": 1, **values})


@pytest.fixture(scope="module")
def toy(tmp_path_factory):
    return make_toy_reid_set(tmp_path_factory.mktemp("pretrain") / "toy")


@pytest.fixture(scope="module")
def weights(toy, tmp_path_factory):
    out = tmp_path_factory.mktemp("weights") / "backbones.pt"
    summary = pretrain([toy], out, options(), config=toy_config(), progress=False)
    return out, summary


def test_patchify_puts_each_grid_cell_in_the_vits_order():
    x = torch.arange(2 * 3 * 4 * 6, dtype=torch.float32).reshape(2, 3, 4, 6)
    patches = patchify(x, 2)  # grid 2 x 3
    assert patches.shape == (2, 6, 2 * 2 * 3)
    for k in range(6):
        row, col = divmod(k, 3)
        cell = x[:, :, 2 * row:2 * row + 2, 2 * col:2 * col + 2]  # (B, C, p, p)
        assert torch.equal(patches[:, k], cell.permute(0, 2, 3, 1).reshape(2, -1))
    vit = VisionTransformer(img_size=(4, 6), patch_size=2, in_chans=3, embed_dim=8, depth=1,
                            num_heads=2)
    with torch.no_grad():  # a patch embedding that reads its patch's first value only
        vit.patch_embed.proj.weight.zero_()
        vit.patch_embed.proj.bias.zero_()
        vit.patch_embed.proj.weight[0, 0, 0, 0] = 1.0
    assert torch.equal(vit.patch_embed(x)[..., 0], patches[..., 0])


def test_masked_l1_averages_the_masked_patches_only():
    pred = torch.zeros(1, 3, 2)
    target = torch.tensor([[[1.0, 3.0], [10.0, 10.0], [0.5, -0.5]]])
    mask = torch.tensor([[True, False, True]])
    assert masked_l1(pred, target, mask).item() == pytest.approx((2.0 + 0.5) / 2)
    assert masked_l1(pred, target, torch.zeros(1, 3, dtype=torch.bool)).item() == 0.0


@pytest.mark.parametrize("ratio, count", [(0.5, 16), (0.05, 2), (0.95, 30), (0.01, 1)])
def test_draw_mask_masks_the_asked_share(ratio, count):
    mask = draw_mask(np.random.default_rng(0), 32, ratio)
    assert mask.dtype == bool and mask.sum() == count


def test_masked_patches_reach_the_encoder_only_as_the_mask_token():
    torch.manual_seed(0)  # a test's own model; the module never seeds the global RNG
    vit = VisionTransformer(img_size=(8, 8), patch_size=4, in_chans=1, embed_dim=8, depth=1,
                            num_heads=2)
    model = MaskedImageModel(vit)
    model.init_weights(torch.Generator().manual_seed(1))
    x = torch.rand(1, 1, 8, 8)
    mask = torch.tensor([[True, False, False, True]])
    other = x.clone()
    other[..., :4, :4] = 5.0  # patch 0, masked
    other[..., 4:, 4:] = -3.0  # patch 3, masked
    with torch.no_grad():
        assert torch.equal(model.encode(x, mask), model.encode(other, mask))
        changed = x.clone()
        changed[..., :4, 4:] = 5.0  # patch 1, visible
        assert not torch.equal(model.encode(x, mask), model.encode(changed, mask))


def test_pick_crops_covers_every_set_and_stays_in_range():
    picks = pick_crops([3, 5], 64, seed=0, step=0)
    assert {s for s, _ in picks} == {0, 1}
    assert all(0 <= i < (3, 5)[s] for s, i in picks)
    assert picks == pick_crops([3, 5], 64, seed=0, step=0)
    assert picks != pick_crops([3, 5], 64, seed=0, step=1)


def test_pretraining_lowers_the_reconstruction_loss_on_a_fixed_batch(toy, weights):
    out, summary = weights
    config = pretrain_config(toy_config())
    sets = [load_split(toy, "bounding_box_train", config.data)]
    rgb, depth, mask = step_batch(sets, config, options(batch_size=32), step=10_000)
    fresh = build_models(config, seed=0)
    states = backbone_states(out)
    with torch.no_grad():
        before = [fresh["rgb"](rgb, mask).item(), fresh["depth"](depth, mask).item()]
        trained = build_models(config, seed=0)
        for path in ("rgb", "depth"):
            trained[path].vit.load_state_dict(states[path])
        # The trained ViTs with untrained heads: what the file carries is the encoder only, so
        # compare through the encoder: its tokens must differ from the initial ones.
        assert not torch.equal(trained["rgb"].encode(rgb, mask), fresh["rgb"].encode(rgb, mask))
    assert summary["crops"] == 48 and len(summary["losses"]) == 3
    first, last = summary["losses"][0], summary["losses"][-1]
    assert last["rgb"] < first["rgb"] and last["depth"] < first["depth"]
    assert before[0] > last["rgb"] and before[1] > last["depth"]


def test_the_same_seed_writes_the_same_weights(toy, weights, tmp_path):
    out, _ = weights
    again = tmp_path / "again.pt"
    pretrain([toy], again, options(), config=toy_config(), progress=False)
    a, b = backbone_states(out), backbone_states(again)
    for path in ("rgb", "depth"):
        assert a[path].keys() == b[path].keys()
        assert all(torch.equal(a[path][k], b[path][k]) for k in a[path])
    other = tmp_path / "other.pt"
    pretrain([toy], other, options(steps=3, seed=1), config=toy_config(), progress=False)
    c = backbone_states(other)
    assert not torch.equal(c["rgb"]["blocks.0.attn.qkv.weight"],
                           a["rgb"]["blocks.0.attn.qkv.weight"])


def test_train_loads_each_path_its_own_backbone(weights):
    out, _ = weights
    config = toy_config()
    described = describe_backbone(out, None, config.data)
    assert described.family == PRETRAINED
    assert described.mean == tuple(config.data.rgb_mean)
    states = backbone_states(out)
    assert all(not any("lora_" in k for k in state) for state in states.values())
    assert states["depth"]["patch_embed.proj.weight"].shape[1] == config.data.depth_channels
    model = _build_model(config, 8, 0, out, DistContext(torch.device("cpu")), progress=False)
    for path in ("rgb", "depth"):
        own = getattr(model, f"{path}_backbone").state_dict()
        for key, value in states[path].items():
            assert torch.equal(own[key], value), (path, key)
    assert not torch.equal(states["rgb"]["blocks.0.mlp.fc1.weight"],
                           states["depth"]["blocks.0.mlp.fc1.weight"])
    # LoRA adapters start as built: B at zero, so the loaded backbone is the pretrained one
    fresh = build_model(config, 8, seed=0)
    lora = [k for k in model.rgb_backbone.state_dict() if k.endswith("lora_B")]
    assert lora and all(torch.equal(model.rgb_backbone.state_dict()[k],
                                    fresh.rgb_backbone.state_dict()[k]) for k in lora)


def test_a_family_cannot_be_given_for_a_pretrained_file(weights):
    out, _ = weights
    with pytest.raises(UserError, match="--backbone-family does not apply to backbones.pt"):
        describe_backbone(out, "google-vit", toy_config().data)


def test_simgen_train_fine_tunes_from_the_file(toy, weights, tmp_path):
    out, _ = weights
    result = train(toy, toy_config(), tmp_path / "run", max_steps=2, eval_every=0,
                   backbone_weights=out, progress=False, threads=1)
    state = torch.load(tmp_path / "run" / "last.pt", map_location="cpu", weights_only=False)
    assert result["global_step"] == 2
    assert state["backbone"]["family"] == PRETRAINED
    assert state["backbone"]["file"] == "backbones.pt"


def test_an_existing_file_is_kept_without_overwrite(toy, tmp_path):
    out = tmp_path / "w.pt"
    out.write_bytes(b"mine")
    with pytest.raises(UserError, match="exists: pass --overwrite"):
        pretrain([toy], out, options(steps=1), config=toy_config(), progress=False)
    assert out.read_bytes() == b"mine"
    with pytest.raises(UserError, match="is a folder"):
        pretrain([toy], tmp_path, options(steps=1), config=toy_config(), progress=False)


def test_cli_errors_are_one_line_with_exit_2(toy, tmp_path, capsys):
    from simgen.cli import main

    for flags, message in ((["--mask-ratio", "nan"], "--mask-ratio: nan is not a finite number"),
                           (["--steps", "0"], "--steps: 0 is outside"),
                           (["--lr", "abc"], "--lr"),
                           (["--config", "huge"], "huge")):
        assert main(["pretrain", str(toy), "--out", str(tmp_path / "w.pt"), *flags]) == 2, flags
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and message in err, err
    assert not (tmp_path / "w.pt").exists()


def test_weights_of_another_config_are_refused_by_name(weights):
    out, _ = weights
    other = toy_config().replace(model={"embed_dim": 16, "deform_heads": 2, "num_heads": 2})
    with pytest.raises(UserError, match="do not fit this model: .* has shape"):
        _build_model(other, 8, 0, out, DistContext(torch.device("cpu")), progress=False)
