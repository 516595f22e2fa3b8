"""DATOR model: shapes, gradients (LoRA included), freezing, timm weights, configs."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from simgen.errors import UserError
from simgen_dator.config import CONFIGS, config_from_dict, config_to_dict, get_config
from simgen_dator.lora import LoRALinear, is_lora_parameter
from simgen_dator.model import PARTS, build_model, format_parameter_summary, parameter_counts
from simgen_dator.toyset import toy_config
from simgen_dator.vit import VisionTransformer, interpolate_pos_embed, load_timm_weights

NUM_CLASSES = 5


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _inputs(config, batch=4, seed=0):
    g = torch.Generator().manual_seed(seed)
    h, w = config.data.height, config.data.width
    depth = torch.randn(batch, config.data.depth_channels, h, w, generator=g)
    return torch.randn(batch, 3, h, w, generator=g), depth


def _vit(seed: int, img_size=(32, 32), in_chans=3) -> VisionTransformer:
    vit = VisionTransformer(img_size=img_size, patch_size=8, in_chans=in_chans, embed_dim=32,
                            depth=2, num_heads=2)
    vit.init_weights(torch.Generator().manual_seed(seed))
    return vit


@pytest.mark.parametrize("mode", ["full", "rgb", "depth"])
def test_output_shapes(mode):
    config = toy_config()
    model = build_model(config, NUM_CLASSES).eval()
    rgb, depth = _inputs(config, batch=3)
    out = model(rgb, depth, mode=mode)
    grid = config.grid
    assert out.feat.shape == (3, config.model.embed_dim)
    assert out.bn_feat.shape == (3, config.model.embed_dim)
    assert out.logits.shape == (3, NUM_CLASSES)
    assert out.alpha.shape == (3, grid[0] * grid[1], 1)
    assert ((out.alpha > 0) & (out.alpha < 1)).all()


def test_single_modality_modes_ignore_the_other_input():
    config = toy_config()
    model = build_model(config, NUM_CLASSES).eval()
    rgb, depth = _inputs(config)
    other_rgb, other_depth = _inputs(config, seed=1)
    with torch.no_grad():
        rgb_only = model(rgb, depth, mode="rgb").bn_feat
        assert torch.equal(rgb_only, model(rgb, other_depth, mode="rgb").bn_feat)
        depth_only = model(rgb, depth, mode="depth").bn_feat
        assert torch.equal(depth_only, model(other_rgb, depth, mode="depth").bn_feat)
        assert not torch.equal(rgb_only, model(rgb, depth).bn_feat)
    with pytest.raises(ValueError):
        model(rgb, depth, mode="both")


def test_modality_dropout_zeroes_encoder_features():
    """keep_rgb / keep_depth zero that sample's encoder features (the paper's equation), which
    is exactly what single-modality inference does for every sample."""
    config = toy_config()
    model = build_model(config, NUM_CLASSES).eval()
    rgb, depth = _inputs(config, batch=3)
    keep_rgb = torch.tensor([True, False, True])
    keep_depth = torch.tensor([True, True, False])
    with torch.no_grad():
        out = model(rgb, depth, keep_rgb=keep_rgb, keep_depth=keep_depth)
        full, rgb_only, depth_only = (model(rgb, depth, mode=m).bn_feat
                                      for m in ("full", "rgb", "depth"))
    assert torch.allclose(out.bn_feat[0], full[0], atol=1e-5)
    assert torch.allclose(out.bn_feat[1], depth_only[1], atol=1e-5)
    assert torch.allclose(out.bn_feat[2], rgb_only[2], atol=1e-5)
    assert not torch.allclose(full[1], depth_only[1], atol=1e-3)


def test_path_heads_only_with_a_path_loss():
    from simgen_dator.losses import path_loss

    config = toy_config()
    paper_like = build_model(config.replace(train={"path_loss_weight": 0.0}), NUM_CLASSES)
    assert paper_like.path_heads is None
    out = paper_like(*_inputs(config))
    assert out.path_feats is None and out.path_logits is None
    model = build_model(config.replace(train={"path_loss_weight": 0.5}), NUM_CLASSES)
    out = model(*_inputs(config, batch=6))
    assert len(out.path_logits) == 2 and out.path_feats[0].shape == (6, config.model.embed_dim)
    labels = torch.tensor([0, 0, 1, 1, 2, 2])
    keep = torch.tensor([True, True, True, True, False, False])
    loss = path_loss(out.path_logits[0], out.path_feats[0], labels, keep,
                     label_smoothing=0.1, margin=0.3)
    # Dropped samples add nothing: changing their logits and features leaves the loss as it is.
    logits, feats = out.path_logits[0].clone(), out.path_feats[0].clone()
    logits[4:] += 5.0
    feats[4:] -= 3.0
    assert torch.allclose(loss, path_loss(logits, feats, labels, keep, label_smoothing=0.1,
                                          margin=0.3))
    none_kept = path_loss(logits, feats, labels, torch.zeros(6, dtype=torch.bool),
                          label_smoothing=0.1, margin=0.3)
    assert torch.isfinite(none_kept) and none_kept == 0


def _backward(model, config, seed=0):
    rgb, depth = _inputs(config, batch=6, seed=seed)
    labels = torch.tensor([0, 0, 1, 1, 2, 2])
    out = model(rgb, depth)
    loss = torch.nn.functional.cross_entropy(out.logits, labels) + out.feat.pow(2).mean()
    if out.path_logits is not None:  # auxiliary per-path heads
        for logits, feat in zip(out.path_logits, out.path_feats, strict=True):
            loss = loss + torch.nn.functional.cross_entropy(logits, labels) + feat.pow(2).mean()
    model.zero_grad(set_to_none=True)
    loss.backward()


def test_every_trainable_parameter_gets_a_gradient_lora_included():
    config = toy_config()
    model = build_model(config, NUM_CLASSES)
    trainable = {n: p for n, p in model.named_parameters() if p.requires_grad}
    lora_names = [n for n in trainable if is_lora_parameter(n)]
    # LoRA on qkv and proj of the last two blocks of both backbones (the last block included).
    depth = config.model.depth
    for path in ("rgb_backbone", "depth_backbone"):
        for block in (depth - 2, depth - 1):
            for layer in ("qkv", "proj"):
                for ab in ("lora_A", "lora_B"):
                    assert f"{path}.blocks.{block}.attn.{layer}.{ab}" in lora_names
    assert len(lora_names) == 16

    _backward(model, config)
    zero = [n for n, p in trainable.items() if p.grad is None or not p.grad.abs().sum() > 0]
    # Standard LoRA init (B = 0): at step 0 only A's gradient vanishes, B's does not.
    assert sorted(zero) == sorted(n for n in lora_names if n.endswith("lora_A"))

    torch.optim.SGD(trainable.values(), lr=0.1).step()
    _backward(model, config, seed=1)
    zero = [n for n, p in trainable.items() if p.grad is None or not p.grad.abs().sum() > 0]
    assert zero == []


def test_frozen_parameters_do_not_change():
    config = toy_config().replace(model={"train_backbone": False})
    model = build_model(config, NUM_CLASSES)
    frozen = {n: p.detach().clone() for n, p in model.named_parameters() if not p.requires_grad}
    assert "head.bnneck.bias" in frozen
    assert "rgb_backbone.blocks.0.attn.qkv.weight" in frozen
    assert not any(is_lora_parameter(n) for n in frozen)
    lora_before = {n: p.detach().clone() for n, p in model.named_parameters()
                   if is_lora_parameter(n)}
    optimizer = torch.optim.SGD([p for p in model.parameters() if p.requires_grad], lr=0.1,
                                momentum=0.9, weight_decay=1e-2)
    for seed in range(2):
        _backward(model, config, seed)
        optimizer.step()
    params = dict(model.named_parameters())
    for name, before in frozen.items():
        assert torch.equal(params[name], before), name
    assert all(not torch.equal(params[n], b) for n, b in lora_before.items())


def test_init_is_deterministic_by_seed():
    config = toy_config()
    a, b, c = (build_model(config, NUM_CLASSES, seed=s).state_dict() for s in (3, 3, 4))
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert not torch.equal(a["rgb_backbone.pos_embed"], c["rgb_backbone.pos_embed"])


def test_timm_state_dict_loads_into_another_model(tmp_path):
    source = _vit(seed=1)
    state = dict(source.state_dict())
    state["head.weight"] = torch.zeros(10, 32)  # a classifier the backbone does not have
    path = tmp_path / "vit.pth"
    torch.save({"model": state}, path)

    target = _vit(seed=2)
    assert not torch.equal(target.pos_embed, source.pos_embed)
    assert load_timm_weights(target, path) == []
    for key, value in source.state_dict().items():
        assert torch.equal(target.state_dict()[key], value), key


def test_timm_weights_interpolate_pos_embed_and_adapt_channels(tmp_path):
    source = _vit(seed=1, img_size=(32, 32))  # 4 x 4 grid
    path = tmp_path / "vit.pth"
    torch.save(source.state_dict(), path)

    target = _vit(seed=2, img_size=(48, 16), in_chans=1)  # 6 x 2 grid, depth input
    load_timm_weights(target, path)
    expected = interpolate_pos_embed(source.pos_embed.detach(), (4, 4), (6, 2))
    assert target.pos_embed.shape == (1, 1 + 12, 32)
    assert torch.allclose(target.pos_embed, expected)
    assert torch.equal(target.pos_embed[:, 0], source.pos_embed[:, 0])  # class token untouched
    weight = source.patch_embed.proj.weight.detach()
    assert torch.allclose(target.patch_embed.proj.weight, weight.mean(dim=1, keepdim=True))
    assert torch.equal(target.blocks[1].mlp.fc2.weight, source.blocks[1].mlp.fc2.weight)


def test_pos_embed_interpolation_preserves_smooth_fields():
    rows = torch.linspace(-1, 1, 4)
    field = rows.view(1, 4, 1, 1).expand(1, 4, 4, 8).reshape(1, 16, 8)
    pos = torch.cat([torch.ones(1, 1, 8), field], dim=1)
    out = interpolate_pos_embed(pos, (4, 4), (4, 2))  # only the width changes
    assert torch.allclose(out[:, 1:].reshape(4, 2, 8), rows.view(4, 1, 1).expand(4, 2, 8),
                          atol=1e-6)


def test_timm_weights_load_into_lora_backbone(tmp_path):
    config = toy_config()
    source = _vit(seed=1, img_size=(config.data.height, config.data.width))
    path = tmp_path / "vit.pth"
    torch.save(source.state_dict(), path)
    model = build_model(config, NUM_CLASSES, seed=5)
    lora_b = model.rgb_backbone.blocks[1].attn.qkv.lora_A.detach().clone()
    assert load_timm_weights(model.rgb_backbone, path) == []
    qkv = model.rgb_backbone.blocks[1].attn.qkv
    assert isinstance(qkv, LoRALinear)
    assert torch.equal(qkv.weight, source.blocks[1].attn.qkv.weight)
    assert torch.equal(qkv.lora_A, lora_b)


def test_bad_backbone_weights(tmp_path):
    vit = _vit(seed=0)
    with pytest.raises(UserError, match="not found"):
        load_timm_weights(vit, tmp_path / "missing.pth")
    (tmp_path / "junk.pth").write_text("not a checkpoint")
    with pytest.raises(UserError, match="cannot read"):
        load_timm_weights(vit, tmp_path / "junk.pth")
    wide = VisionTransformer(img_size=(32, 32), patch_size=8, embed_dim=64, depth=2, num_heads=2)
    torch.save(wide.state_dict(), tmp_path / "wide.pth")
    with pytest.raises(UserError, match="do not fit this model"):
        load_timm_weights(vit, tmp_path / "wide.pth")


def test_forward_features_signature():
    vit = VisionTransformer(img_size=(64, 32), patch_size=16, in_chans=3, embed_dim=48, depth=1,
                            num_heads=3, mlp_ratio=4.0)
    assert vit.forward_features(torch.zeros(2, 3, 64, 32)).shape == (2, 1 + 8, 48)
    assert vit.forward_features(torch.zeros(1, 3, 32, 32)).shape == (1, 1 + 4, 48)


def test_config_lookup_and_round_trip():
    with pytest.raises(UserError, match=r"unknown DATOR config 'huge' \(known: paper, tiny\)"):
        get_config("huge")
    for config in CONFIGS.values():
        assert config_from_dict(config_to_dict(config)) == config
    paper = get_config("paper")
    assert (paper.model.embed_dim, paper.model.depth, paper.model.num_heads) == (768, 12, 12)
    assert (paper.data.height, paper.data.width) == (256, 128)
    assert (paper.train.lr, paper.train.batch_size, paper.train.epochs) == (0.008, 64, 240)
    assert paper.train.optimizer == "sgd" and paper.train.momentum == 0.9
    assert get_config("tiny").train.batch_size == 32
    with pytest.raises(dataclasses.FrozenInstanceError):
        paper.name = "x"


@pytest.mark.parametrize(("changes", "message"), [
    ({"train": {"p_rgb": 0.7, "p_depth": 0.5}},
     "train.p_rgb: p_rgb + p_depth = 1.2 must be <= 1"),
    ({"data": {"height": 100}}, "data.height: 100 must be a multiple of model.patch_size = 16"),
    ({"train": {"lr": float("nan")}}, "train.lr: nan is not a finite number"),
    ({"train": {"lr": 0.0}}, "train.lr: 0.0 is outside [1e-12, 100.0]"),
    ({"train": {"epochs": 10**12}}, "train.epochs: 1000000000000 is outside [1, 100000]"),
    ({"train": {"epochs": 3.5}}, "train.epochs: expected an integer, got 3.5"),
    ({"train": {"optimizer": "adam"}}, "train.optimizer: unknown optimizer 'adam' (known: sgd, "
                                       "adamw)"),
    ({"train": {"label_smoothing": 1.0}}, "train.label_smoothing: 1.0 must be below 1"),
    ({"train": {"bf16": 1}}, "train.bf16: expected true or false, got 1"),
    ({"train": {"weight_decy": 0.1}}, "train: unknown key 'weight_decy', did you mean "
                                      "'weight_decay'?"),
    ({"model": {"embed_dim": 130}}, "model.embed_dim: 130 must be a multiple of num_heads = 4"),
    ({"model": {"deform_heads": 0}}, "model.deform_heads: 0 is outside [1, 256]"),
    ({"model": {"lora_blocks": 5}}, "model.lora_blocks: 5 is more than depth = 4"),
    ({"model": {"lora_targets": ["qkv", "mlp"]}},
     "model.lora_targets[1]: unknown LoRA target 'mlp' (known: qkv, proj)"),
    ({"model": {"lora_targets": []}}, "model.lora_targets: has 0 entries, allowed 1 to 2"),
    ({"data": {"erase_area": [0.3, 0.1]}},
     "data.erase_area: [0.3, 0.1] needs 0 < low <= high < 1"),
    ({"data": {"rgb_std": (0.5, 0.0, 0.5)}},
     "data.rgb_std[1]: 0.0 is outside [1e-06, 1000.0]"),
    ({"data": {"rgb_mean": (0.5, 0.5)}}, "data.rgb_mean: expected a list of 3 values"),
    ({"data": {"depth_encoding": "disparity"}},
     "data.depth_encoding: unknown depth encoding 'disparity' (known: relative, xyz)"),
    ({"data": {"pad": -1}}, "data.pad: -1 is outside [0, 1024]"),
])
def test_config_validation_names_the_field(changes, message):
    """Each message names the field as bench/dator_variant.py's --set SECTION.FIELD spells it."""
    with pytest.raises(UserError) as info:
        get_config("tiny").replace(**changes)
    assert str(info.value).startswith(message), str(info.value)
    assert "\n" not in str(info.value)


def test_configs_built_in_python_are_checked_where_they_are_used():
    import simgen_dator.config as cfg

    by_hand = cfg.DatorConfig("mine", model=cfg.ModelConfig(depth=2, lora_blocks=3))
    with pytest.raises(UserError, match=r"^DATOR config 'mine': model.lora_blocks: 3 is more "
                                        r"than depth = 2$"):
        get_config(by_hand)
    fine = cfg.DatorConfig("mine", model=cfg.ModelConfig(lora_alpha=2))
    assert get_config(fine).model.lora_alpha == 2.0 and get_config(fine) == fine
    with pytest.raises(UserError, match=r"^malformed DATOR config in checkpoint: train.p_rgb: "):
        config_from_dict({**config_to_dict(get_config("tiny")),
                          "train": {"p_rgb_drop": 0.6, "p_depth_drop": 0.6}})


def test_parameter_summary_covers_all_parts():
    model = build_model(toy_config(), NUM_CLASSES)
    counts = parameter_counts(model)
    assert tuple(counts) == PARTS
    assert sum(c[0] for c in counts.values()) == sum(p.numel() for p in model.parameters())
    assert counts["lora"][0] == counts["lora"][1] > 0
    heads = 1 if model.path_heads is None else 3  # main BNNeck (+ the two per-path aux heads)
    frozen_bias = heads * toy_config().model.embed_dim
    assert counts["head"][1] == counts["head"][0] - frozen_bias
    text = format_parameter_summary(model)
    for part in PARTS:
        assert part in text


def _fixed_offset_attention(dx: float, dy: float):
    from simgen_dator.model import DeformableAttention

    attn = DeformableAttention(dim=4, heads=2, points=3)
    attn.init_weights(torch.Generator().manual_seed(0))
    with torch.no_grad():
        attn.sampling_offsets.weight.zero_()
        attn.sampling_offsets.bias.copy_(torch.tensor([dx, dy]).repeat(2 * 3))
        attn.output_proj.weight.copy_(torch.eye(4))
        attn.output_proj.bias.zero_()
    return attn


def test_deformable_attention_samples_at_reference_plus_offset():
    grid = (3, 4)
    value = torch.randn(2, 12, 4, generator=torch.Generator().manual_seed(1))
    query = torch.randn(2, 12, 4, generator=torch.Generator().manual_seed(2))
    with torch.no_grad():
        # Zero offsets: every point samples the query's own cell, whatever the weights.
        assert torch.allclose(_fixed_offset_attention(0, 0)(query, value, grid), value, atol=1e-6)
        # One cell to the right: the right neighbour's value, zero past the border.
        right = _fixed_offset_attention(1, 0)(query, value, grid).view(2, 3, 4, 4)
        cells = value.view(2, 3, 4, 4)
        assert torch.allclose(right[:, :, :3], cells[:, :, 1:], atol=1e-6)
        assert torch.allclose(right[:, :, 3], torch.zeros_like(right[:, :, 3]), atol=1e-6)
        # Half a cell down: the mean of a cell and the one below (bilinear).
        down = _fixed_offset_attention(0, 0.5)(query, value, grid).view(2, 3, 4, 4)
        assert torch.allclose(down[:, :2], (cells[:, :2] + cells[:, 1:]) / 2, atol=1e-6)


def test_cross_path_modules_sample_the_receiving_path():
    """f_R = f_rgb + R2R(q_R, v_R) + D2R(q_D, v_R): depth steers, colour values are sampled."""
    from simgen_dator.model import DualPathFusion

    fusion = DualPathFusion(dim=8, heads=2, points=2)
    fusion.init_weights(torch.Generator().manual_seed(0))
    grid = (2, 2)
    f_rgb = torch.randn(1, 4, 8, generator=torch.Generator().manual_seed(1))
    f_depth = torch.randn(1, 4, 8, generator=torch.Generator().manual_seed(2))
    with torch.no_grad():
        fusion.value_depth.weight.zero_()
        fusion.value_depth.bias.zero_()
        f_r, f_d = fusion(f_rgb, f_depth, grid)
    assert torch.allclose(f_d, f_depth)  # depth values are zero: D2D and R2D add nothing
    assert not torch.allclose(f_r, f_rgb)
