"""Twin-aware PK sampling (train.twin_groups), the auxiliary label heads
(train.label_loss_weight) and the class-margin triplet (train.class_margin): all off by
default, deterministic, and their checkpoints load."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

import simgen_dator
from simgen.errors import UserError
from simgen_dator.checkpoint import read_checkpoint
from simgen_dator.config import PAPER, TINY, TrainConfig
from simgen_dator.data import (
    identity_attributes,
    load_attributes,
    load_split,
    pk_epoch_batches,
    twin_picks,
)
from simgen_dator.losses import class_margin_loss, label_loss
from simgen_dator.model import build_model
from simgen_dator.toyset import TOY_FOCAL_PX, make_toy_reid_set, toy_config
from simgen_dator.train import train

pytestmark = pytest.mark.usefixtures("one_torch_thread")

# Train ids 1..8 of the toy set: twins {1, 2}, {3, 4} (one model, two materials), {5, 6, 7};
# 8 alone. Test ids 9..12 get labels too (an evaluation reads them).
LABELS = {1: ("chair", "chair/a", "red"), 2: ("chair", "chair/a", "red"),
          3: ("chair", "chair/a", "blue"), 4: ("chair", "chair/a", "blue"),
          5: ("desk", "desk/b", "grey"), 6: ("desk", "desk/b", "grey"),
          7: ("desk", "desk/b", "grey"), 8: ("desk", "desk/c", "grey"),
          9: ("chair", "chair/a", "red"), 10: ("chair", "chair/a", "red"),
          11: ("desk", "desk/b", "grey"), 12: ("desk", "desk/c", "grey")}


def _add_labels(root: Path) -> Path:
    meta = json.loads((root / "meta.json").read_text())
    meta["pids"] = {str(pid): {"class": c, "model": m, "material": mat}
                    for pid, (c, m, mat) in LABELS.items()}
    (root / "meta.json").write_text(json.dumps(meta) + "\n")
    return root


@pytest.fixture(scope="module")
def toy_root(tmp_path_factory):
    return _add_labels(make_toy_reid_set(tmp_path_factory.mktemp("toy_twins")))


def _pids() -> np.ndarray:
    """Train ids 1..8, a different number of crops each (two with fewer than K = 4)."""
    return np.repeat(np.arange(1, 9), [6, 3, 9, 5, 8, 4, 2, 7])


def _groups(pids: np.ndarray) -> np.ndarray:
    meta = {"pids": {str(p): dict(zip(("class", "model", "material"), v, strict=True))
                     for p, v in LABELS.items()}}
    return identity_attributes(meta, pids)[:, 2]


# pk_epoch_batches(_pids(), P=3, K=2, seed, epoch) as the sampler gave them before twin
# sampling: with twin_groups 0 it must still give these.
TODAYS_BATCHES = {
    (0, 0): [
        [29, 30, 4, 3, 20, 21],
        [16, 14, 35, 36, 38, 40],
        [28, 23, 39, 37, 2, 5],
        [7, 8, 1, 0, 18, 19],
        [42, 43, 27, 25, 34, 32],
        [17, 10, 26, 24, 31, 33],
    ],
    (3, 7): [
        [6, 7, 31, 33, 1, 4],
        [3, 5, 38, 39, 36, 35],
        [34, 32, 18, 21, 9, 10],
        [22, 20, 25, 27, 2, 0],
        [26, 30, 12, 11, 43, 40],
        [17, 16, 41, 42, 24, 29],
    ],
}


def test_both_options_default_off_and_the_presets_keep_them_off():
    for train_config in (TrainConfig(), TINY.train, PAPER.train):
        assert train_config.twin_groups == 0.0 and train_config.label_loss_weight == 0.0
    with pytest.raises(UserError, match=r"^train.twin_groups: 1.5 is outside \[0.0, 1.0\]$"):
        TINY.replace(train={"twin_groups": 1.5})
    with pytest.raises(UserError, match=r"^train.label_loss_weight: -1.0 is outside"):
        TINY.replace(train={"label_loss_weight": -1.0})


@pytest.mark.parametrize("seed, epoch", [(0, 0), (3, 7)])
def test_zero_twin_groups_gives_todays_batches(seed, epoch):
    pids = _pids()
    expected = [np.array(batch) for batch in TODAYS_BATCHES[(seed, epoch)]]
    for batches in (pk_epoch_batches(pids, 3, 2, seed, epoch),
                    pk_epoch_batches(pids, 3, 2, seed, epoch, 0.0, _groups(pids))):
        assert len(batches) == len(expected)
        assert all(np.array_equal(a, b) for a, b in zip(batches, expected, strict=True))


def test_twin_groups_share_class_model_and_material():
    pids = _pids()
    groups = _groups(pids)
    batches = pk_epoch_batches(pids, 4, 2, seed=0, epoch=0, twin_groups=0.5, groups=groups)
    assert batches
    with_twins = 0
    for batch in batches:
        runs = batch.reshape(-1, 2)
        ids = [int(pids[run[0]]) for run in runs]
        assert all(len(set(pids[run])) == 1 for run in runs)  # K views of one identity each
        assert len(set(ids)) == 4  # P distinct identities
        twins = ids[:2]  # round(0.5 * 4) drawn first, as one group when one has two left
        if LABELS[twins[0]] == LABELS[twins[1]]:
            with_twins += 1
    # The last batch may find no group with two identities left.
    assert with_twins >= max(3, len(batches) - 1), batches


def test_twin_sampling_is_deterministic_by_seed():
    pids = _pids()
    groups = _groups(pids)
    first = pk_epoch_batches(pids, 4, 2, 5, 1, 0.5, groups)
    again = pk_epoch_batches(pids, 4, 2, 5, 1, 0.5, groups)
    other = pk_epoch_batches(pids, 4, 2, 6, 1, 0.5, groups)
    assert all(np.array_equal(a, b) for a, b in zip(first, again, strict=True))
    assert len(first) != len(other) or not all(
        np.array_equal(a, b) for a, b in zip(first, other, strict=True))
    with pytest.raises(UserError, match="twin group"):
        pk_epoch_batches(pids, 4, 2, 5, 1, 0.5, None)


def test_twin_picks_takes_whole_groups_of_at_least_two():
    group_of = {1: 0, 2: 0, 3: 1, 4: 1, 5: 2, 6: 2, 7: 2, 8: 3}
    rng = np.random.default_rng(0)
    for count in (2, 3, 4, 8):
        picked = twin_picks(list(group_of), group_of, count, rng)
        assert len(picked) <= count and len(set(picked)) == len(picked)
        sizes = {}
        for pid in picked:
            sizes[group_of[pid]] = sizes.get(group_of[pid], 0) + 1
        assert all(n >= 2 for n in sizes.values()), (count, picked)
        assert 8 not in picked  # alone in its group
    assert twin_picks([1, 3, 5, 8], group_of, 4, rng) == []  # no group has two available


def test_identity_attributes_index_class_model_and_appearance():
    pids = np.array([1, 3, 5, 8, 2])
    meta = {"pids": {str(p): dict(zip(("class", "model", "material"), v, strict=True))
                     for p, v in LABELS.items()}}
    attrs = identity_attributes(meta, pids)
    # class: chair 0, desk 1; model: chair/a 0, desk/b 1, desk/c 2; appearance sorted likewise
    assert attrs.tolist() == [[0, 0, 1], [0, 0, 0], [1, 1, 2], [1, 2, 3], [0, 0, 1]]
    with pytest.raises(UserError, match=r"^ReID set's meta.json has no pids table"):
        identity_attributes({}, pids)
    del meta["pids"]["5"]["material"]
    with pytest.raises(UserError, match=r"^meta.json has no class, model and material for "
                                        r"identity 5$"):
        identity_attributes(meta, pids)


def _label_config(weight: float = 0.5, twins: float = 0.0):
    return toy_config().replace(train={"label_loss_weight": weight, "twin_groups": twins})


def test_label_heads_have_the_right_sizes_and_leave_the_rest_as_it_was():
    plain = build_model(toy_config(), num_classes=8, seed=0)
    heads = build_model(_label_config(), num_classes=8, seed=0)
    assert plain.label_heads is None and len(heads.label_heads) == 3
    plain_state, heads_state = plain.state_dict(), heads.state_dict()
    extra = set(heads_state) - set(plain_state)
    assert extra and all(k.startswith("label_heads.") for k in extra)
    assert all(torch.equal(plain_state[k], heads_state[k]) for k in plain_state)
    rgb, depth = torch.randn(4, 3, 32, 16), torch.randn(4, 3, 32, 16)
    plain.eval(), heads.eval()
    out_plain, out_heads = plain(rgb, depth), heads(rgb, depth)
    assert out_plain.label_logits is None
    assert [tuple(x.shape) for x in out_heads.label_logits] == [(4, 8)] * 3
    assert torch.equal(out_plain.feat, out_heads.feat)  # the heads change no embedding


def test_label_loss_decreases_on_a_fixed_batch():
    torch.manual_seed(0)
    model = build_model(_label_config(), num_classes=8, seed=0)
    rgb, depth = torch.randn(8, 3, 32, 16), torch.randn(8, 3, 32, 16)
    attributes = torch.tensor([[0, 0, 1], [0, 0, 1], [0, 0, 0], [0, 0, 0],
                               [1, 1, 2], [1, 1, 2], [1, 2, 3], [1, 2, 3]])
    optimizer = torch.optim.AdamW(model.parameters(), lr=3e-3)
    losses = []
    for _ in range(15):
        optimizer.zero_grad()
        loss = label_loss(model(rgb, depth).label_logits, attributes, label_smoothing=0.0)
        loss.backward()
        optimizer.step()
        losses.append(loss.item())
    assert losses[-1] < 0.7 * losses[0], losses


def test_training_with_both_logs_them_and_the_checkpoint_loads(toy_root, tmp_path):
    config = _label_config(weight=0.5, twins=0.5)
    train(toy_root, config, tmp_path, epochs=2, eval_every=0, progress=False)
    records = [json.loads(line) for line in (tmp_path / "log.jsonl").read_text().splitlines()]
    assert all(r["label_loss"] > 0 for r in records)
    state = read_checkpoint(tmp_path / "last.pt")
    assert any(k.startswith("label_heads.") for k in state["model"])
    embedder = simgen_dator.load(tmp_path / "last.pt")
    assert embedder.config.train.label_loss_weight == 0.5
    assert embedder.config.train.twin_groups == 0.5
    rgb = [np.full((40, 20, 3), 128, np.uint8)]
    depth = [np.full((40, 20), 2.0, np.float32)]
    assert embedder.embed(rgb, depth, focal_px=TOY_FOCAL_PX).shape == (1, 32)
    # The schedule counts the twin sampler's batches.
    pids = load_split(toy_root, "bounding_box_train", config.data).pids
    groups = load_attributes(toy_root, pids)[:, 2]
    counts = [len(pk_epoch_batches(pids, 4, 2, 0, e, 0.5, groups)) for e in range(2)]
    assert state["schedule"]["total_steps"] == sum(counts) == state["global_step"]
    # A run stopped and resumed ends with the same weights (label heads included).
    stopped = tmp_path / "stopped"
    train(toy_root, config, stopped, epochs=2, max_steps=3, eval_every=0, progress=False)
    train(toy_root, None, stopped, eval_every=0, resume=True, progress=False)
    resumed = read_checkpoint(stopped / "last.pt")["model"]
    assert all(torch.equal(resumed[k], v) for k, v in state["model"].items())


def test_default_training_logs_no_label_loss(toy_root, tmp_path):
    train(toy_root, toy_config(), tmp_path, epochs=1, max_steps=2, eval_every=0, progress=False)
    record = json.loads((tmp_path / "log.jsonl").read_text().splitlines()[0])
    assert "label_loss" not in record and "path_loss" in record


def test_old_checkpoints_without_the_fields_still_load(toy_root, tmp_path):
    train(toy_root, toy_config(), tmp_path, epochs=1, max_steps=2, eval_every=0, progress=False)
    state = read_checkpoint(tmp_path / "last.pt")
    for key in ("twin_groups", "label_loss_weight", "class_margin"):
        state["config"]["train"].pop(key)
    torch.save(state, tmp_path / "old.pt")
    old, new = simgen_dator.load(tmp_path / "old.pt"), simgen_dator.load(tmp_path / "last.pt")
    assert old.config == new.config
    assert old.config.train.twin_groups == 0.0 and old.config.train.label_loss_weight == 0.0
    assert old.config.train.class_margin == 0.0


def test_a_set_without_labels_is_one_line_error(tmp_path):
    root = make_toy_reid_set(tmp_path / "plain")
    with pytest.raises(UserError, match=r"^ReID set's meta.json has no pids table"):
        train(root, _label_config(), tmp_path / "out", epochs=1, eval_every=0, progress=False)


def test_class_margin_loss_on_a_hand_computed_batch():
    # Identities 0 and 1 are one class (twins), identity 2 another.
    features = torch.tensor([[0.0, 0.0], [0.0, 1.0], [3.0, 0.0], [0.0, 2.0]])
    labels, classes = torch.tensor([0, 0, 1, 2]), torch.tensor([0, 0, 0, 1])
    # Farthest own crop against nearest other-class crop, + 1.5: anchor 0: 1 - 2 + 1.5 = 0.5;
    # anchor 1: 1 - 1 + 1.5 = 1.5; anchor 2 (alone): 0 - sqrt(13) + 1.5 < 0 -> 0; anchor 3
    # (alone): 0 - 1 + 1.5 = 0.5. Mean 0.625 (1e-6: the clamped distance of a crop to itself).
    loss = class_margin_loss(features, labels, classes, margin=1.5)
    assert loss.item() == pytest.approx(0.625, abs=1e-5)


def test_class_margin_loss_does_not_pull_twins_together():
    features = torch.tensor([[0.0, 0.0], [0.0, 0.5], [0.3, 0.0], [4.0, 4.0]], requires_grad=True)
    labels, classes = torch.tensor([0, 0, 1, 2]), torch.tensor([0, 0, 0, 1])
    loss = class_margin_loss(features, labels, classes, margin=1.0)
    assert loss.item() == 0.0  # the other class is far: nothing to do, however close the twins
    loss.backward()
    assert torch.count_nonzero(features.grad) == 0
    one_class = class_margin_loss(features.detach(), labels, torch.zeros(4, dtype=torch.long), 1.0)
    assert one_class.item() == 0.0  # no other class in the batch: no term


def test_class_margin_is_off_in_both_presets_and_logged_when_on(toy_root, tmp_path):
    assert TINY.train.class_margin == 0.0 and PAPER.train.class_margin == 0.0
    train(toy_root, toy_config(), tmp_path / "off", epochs=1, max_steps=2, eval_every=0,
          progress=False)
    record = json.loads((tmp_path / "off" / "log.jsonl").read_text().splitlines()[0])
    assert "class_margin_loss" not in record
    config = toy_config().replace(train={"class_margin": 0.6})
    train(toy_root, config, tmp_path / "on", epochs=2, eval_every=0, progress=False)
    records = [json.loads(line) for line in (tmp_path / "on" / "log.jsonl").read_text()
               .splitlines()]
    assert all(r["class_margin_loss"] >= 0 for r in records)
    assert any(r["class_margin_loss"] > 0 for r in records)
    assert simgen_dator.load(tmp_path / "on" / "last.pt").config.train.class_margin == 0.6
