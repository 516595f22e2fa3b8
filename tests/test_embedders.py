"""The embedder registry (simgen_eval.embedders) and what reads it, and the smoothed colour histogram:
continuous distances, so that ReID rankings rarely tie."""

import argparse

import numpy as np
import pytest

from simgen.errors import UserError
from simgen_dator.metrics import evaluate, pairwise_distance
from simgen_eval import embedders as E
from simgen_eval.perception import ObjectObservation


def _patch(rgb: tuple[int, int, int], size: int = 16, seed: int | None = None
           ) -> ObjectObservation:
    """A uniformly coloured crop (optionally with +-6 of seeded noise), fully masked."""
    img = np.full((size, size, 3), rgb, np.int16)
    if seed is not None:
        img += np.random.default_rng(seed).integers(-6, 7, img.shape)
    img = np.clip(img, 0, 255).astype(np.uint8)
    return ObjectObservation(instance_id=1, frame=0, sequence="seq_00", bbox=(0, 0, size, size),
                             rgb=img, depth=np.ones((size, size), np.float32),
                             mask=np.ones((size, size), bool), points=np.zeros((0, 3)),
                             colors=np.zeros((0, 3), np.float32), pixel_count=size * size)


# ---------------------------------------------------------------------------- the registry


def test_registry_lists_every_embedder_once_in_order():
    assert E.list_embedders() == ("oracle", "random", "colorhist", "random-vit", "dator",
                                  "class-oracle", "model-oracle", "appearance-oracle")
    assert E.KNOWN == ("oracle", "random", "colorhist", "random-vit", "dator:CKPT",
                       "class-oracle", "model-oracle", "appearance-oracle")
    assert [i.name for i in E.registered_embedders()] == list(E.list_embedders())
    assert E.embedder_info("oracle").ground_truth
    assert {i.name for i in E.registered_embedders() if i.table_baseline} == {"colorhist",
                                                                                "random-vit"}


@pytest.mark.parametrize("name", ["oracle", "random", "colorhist"])
def test_make_embedder_builds_each_registered_kind(name):
    embedder = E.make_embedder(name, seed=3)
    assert isinstance(embedder, E.Embedder) and embedder.name == name
    rows = embedder.embed([_patch((200, 40, 40), seed=1), _patch((40, 40, 200), seed=2)])
    assert rows.shape == (2, embedder.dim) and rows.dtype == np.float32
    assert np.allclose(np.linalg.norm(rows, axis=1), 1.0, atol=1e-5)


@pytest.mark.parametrize("spec, message", [
    ("clip", "unknown embedder 'clip' (known: oracle, random, colorhist, random-vit, dator:CKPT, "
             "class-oracle, model-oracle, appearance-oracle)"),
    ("oracle:x", "unknown embedder 'oracle:x' (known: oracle,"),
    ("dator", "embedder 'dator' is written dator:CKPT"),
    ("dator:", "embedder 'dator' is written dator:CKPT"),
])
def test_a_miss_lists_the_valid_names(spec, message):
    with pytest.raises(UserError) as exc:
        E.make_embedder(spec)
    assert message in str(exc.value) and "\n" not in str(exc.value)


def test_registering_a_name_twice_fails():
    with pytest.raises(ValueError, match="registered twice"):
        E.register_embedder("oracle", label="x", summary="y")(E.OracleEmbedder)
    assert E.embedder_info("oracle").create == E.OracleEmbedder.create


def test_readers_of_the_registry():
    from simgen_eval.localize_cmd import add_localize_arguments
    from simgen_eval.regression.suite import reid_embedders
    from simgen_eval.reid_table import BASELINES, check_baselines

    parser = argparse.ArgumentParser()
    add_localize_arguments(parser)
    help_text = " ".join(parser.format_help().split())
    for info in E.registered_embedders():
        assert info.spec in help_text
    assert reid_embedders() == ("oracle", "random", "colorhist", "random-vit", "dator",
                                "class-oracle", "model-oracle", "appearance-oracle")  # ceilings too
    assert BASELINES == {"colorhist": "colour histogram (HSV)",
                         "random-vit": "random ViT-S/16 (colour)"}
    check_baselines(["random", "colorhist"])
    with pytest.raises(UserError, match=r"--baselines: 'oracle' is not a baseline embedder "
                                        r"\(valid: random, colorhist, random-vit, or none\)"):
        check_baselines(["colorhist", "oracle"])


# ---------------------------------------------------------------------------- colour histogram


def test_smoothed_histogram_distance_is_graded_where_the_hard_one_saturates():
    """Red, yellow and cyan crops share no histogram bin (hue bins 0, 1 and 6 of 12): the hard
    histogram puts all three at distance exactly 1; the smoothed one keeps them below 1 and
    orders them by hue, cyan (the opposite hue) farthest."""
    red, yellow, cyan = _patch((220, 30, 30)), _patch((220, 200, 30)), _patch((30, 220, 220))
    hard = E.ColorHistEmbedder(smooth=0).embed([red, yellow, cyan])
    soft = E.ColorHistEmbedder().embed([red, yellow, cyan])
    d_hard = pairwise_distance(hard, hard)
    d_soft = pairwise_distance(soft, soft)
    assert d_hard[0, 1] == 1.0 and d_hard[0, 2] == 1.0  # a tie
    assert 0.0 < d_soft[0, 1] < d_soft[0, 2] < 1.0
    # the same colour is still the nearest
    again = E.ColorHistEmbedder().embed([_patch((220, 30, 30), seed=5)])
    assert pairwise_distance(again, soft)[0].argmin() == 0


def test_smoothed_histogram_sums_to_one_and_keeps_identical_crops_identical():
    embedder = E.ColorHistEmbedder()
    crop = _patch((90, 160, 60), seed=4)
    hist = embedder.histogram(crop)
    assert hist.shape == (embedder.dim,) and hist.sum() == pytest.approx(1.0)
    assert (hist > 0).sum() >= 9 * 4 * 4  # spread over +-4 hue bins and every s, v bin
    a, b = embedder.embed([crop, _patch((90, 160, 60), seed=4)])
    assert np.array_equal(a, b)


@pytest.mark.parametrize("kwargs, message", [
    ({"smooth": -1.0}, "smooth: -1.0 must be in [0, 8]"),
    ({"smooth": float("nan")}, "smooth: nan must be in [0, 8]"),
    ({"h_bins": 0}, "h_bins: 0 must be in 1..64"),
])
def test_bad_histogram_settings(kwargs, message):
    with pytest.raises(UserError) as exc:
        E.ColorHistEmbedder(**kwargs)
    assert message in str(exc.value)


def test_smoothing_removes_ties_and_the_gallery_order_dependence():
    """A toy ReID set of 6 identities in 6 saturated hues, 3 noisy views each, the query views
    (camera 0) under dim light: with the hard histogram a query shares no bin with its own
    identity's bright views either, so they tie at exactly 1.0 with every other identity and mAP
    moves with gallery order; smoothed, no distance ties and mAP is the same for every order."""
    hues = [(220, 30, 30), (220, 160, 30), (60, 200, 40), (30, 200, 200), (40, 40, 220),
            (200, 40, 200)]

    def lit(rgb, cam):
        return tuple(int(c * (0.4 if cam == 0 else 1.0)) for c in rgb)

    views = [(pid, cam, _patch(lit(rgb, cam), seed=10 * pid + cam))
             for pid, rgb in enumerate(hues) for cam in range(3)]
    query = [v for v in views if v[1] == 0]
    gallery = [v for v in views if v[1] > 0] + [(9, 1, _patch((128, 128, 128), seed=99))]
    q_pids, q_cams = np.array([v[0] for v in query]), np.array([v[1] for v in query])
    g_pids, g_cams = np.array([v[0] for v in gallery]), np.array([v[1] for v in gallery])
    rng = np.random.default_rng(0)
    orders = [np.arange(len(gallery))] + [rng.permutation(len(gallery)) for _ in range(20)]

    def run(smooth: float) -> tuple[int, set[float]]:
        emb = E.ColorHistEmbedder(smooth=smooth)
        dist = pairwise_distance(emb.embed([v[2] for v in query]),
                                 emb.embed([v[2] for v in gallery]))
        maps = {round(evaluate(dist[:, o], q_pids, g_pids[o], q_cams, g_cams[o])["mAP"], 6)
                for o in orders}
        return int((dist == 1.0).sum()), maps

    ones_hard, maps_hard = run(0.0)
    ones_soft, maps_soft = run(1.0)
    assert ones_hard > 40 and len(maps_hard) > 1
    assert ones_soft == 0 and len(maps_soft) == 1


# ---------------------------------------------------------------------------- a registered plugin

TOY = "toy-mean-colour"


class _MeanColourEmbedder(E.Embedder):
    """The unit mean colour of an observation's points: distinct box colours, distinct codes."""

    dim = 3
    name = TOY

    def __init__(self, seed: int) -> None:
        self.seed = seed

    @classmethod
    def create(cls, argument, seed):
        return cls(seed)

    def embed(self, objects):
        if not objects:
            return self._empty()
        means = np.stack([o.colors.mean(axis=0) for o in objects]).astype(np.float32)
        return means / np.linalg.norm(means, axis=1, keepdims=True)


@pytest.fixture
def toy_embedder():
    """The toy embedder registered for one test and removed after it (a leak would make the
    next registration fail: 'registered twice')."""
    E.register_embedder(TOY, label="toy mean colour",
                        summary="the mean colour of tests/test_embedders.py")(_MeanColourEmbedder)
    yield TOY
    E.unregister_embedder(TOY)
    assert TOY not in E.list_embedders()


@pytest.fixture(scope="module")
def box_scene(tmp_path_factory):
    from simgen.io.dataset import CameraModel
    from simgen_eval.synthetic import write_box_dataset

    return write_box_dataset(tmp_path_factory.mktemp("boxes") / "scene", frames=24,
                             camera=CameraModel.from_fov(200, 150, 70.0))


def _localize_parser() -> argparse.ArgumentParser:
    from simgen_eval.localize_cmd import add_localize_arguments

    parser = argparse.ArgumentParser(prog="simgen localize")
    add_localize_arguments(parser)
    return parser


def test_a_registered_embedder_is_in_localize_help(toy_embedder):
    text = " ".join(_localize_parser().format_help().split())
    assert f"{TOY}: the mean colour of tests/test_embedders.py" in text


def test_an_unknown_embedder_names_the_registered_ones_in_one_line(toy_embedder, box_scene):
    from simgen_eval.localize_cmd import options_from_args

    args = _localize_parser().parse_args([str(box_scene), "--embedder", "oracle", "no-such"])
    with pytest.raises(UserError) as err:
        options_from_args(args)
    message = str(err.value)
    assert "\n" not in message and message.startswith("--embedder: unknown embedder 'no-such'")
    known = message.split("(known: ")[1].rstrip(")").split(", ")
    assert known == list(E.embedder_specs()) and TOY in known and "oracle" in known


def test_a_registered_embedder_localizes_and_reports(toy_embedder, box_scene, tmp_path):
    from simgen_eval.localize_cmd import run_localize

    out = tmp_path / "loc"
    args = _localize_parser().parse_args(
        [str(box_scene), "--embedder", "random", TOY, "--map-every", "4", "--query-every", "8",
         "--query-offset", "2", "--out", str(out), "--quiet"])
    assert run_localize(args) == 0
    doc = __import__("json").loads((out / "results.json").read_text())
    assert doc["config"]["embedders"] == ["random", TOY]
    toy = [q for q in doc["queries"] if q["embedder"] == TOY]
    assert [q["frame"] for q in toy] == [2, 10, 18]
    assert all(q["num_detections"] >= 3 and q["pose_est"] is not None for q in toy)
    summary = {s["embedder"]: s for s in doc["summaries"]}[TOY]
    assert summary["count"] == 3 and summary["memory_objects"] > 0
    # Distinct colours make the mean colour an identity code: every query localizes.
    assert summary["success_rate"] == 100.0
    assert f"| {TOY} |" in (out / "table.md").read_text()
