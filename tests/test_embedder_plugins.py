"""Embedders from outside simgen (simgen_eval.embedder_plugins): MODULE:FACTORY[:ARG] specs, the
simgen.embedders entry-point group, the seed only for factories that take one, one-line errors,
and the bench's stage cache keyed on a plugin's code (examples/meancolour_embedder)."""

import argparse
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from simgen.errors import UserError
from simgen_eval import embedders as E

REPO = Path(__file__).resolve().parents[1]
EXAMPLE = REPO / "examples" / "meancolour_embedder"
SPEC = "meancolour_embedder:MeanColour"
LOCALIZE_FLAGS = ["--map-every", "4", "--query-every", "8", "--query-offset", "2", "--quiet"]


@pytest.fixture(scope="module")
def box_scene(tmp_path_factory):
    from simgen.io.dataset import CameraModel
    from simgen_eval.synthetic import write_box_dataset

    return write_box_dataset(tmp_path_factory.mktemp("plugin_boxes") / "scene", frames=24,
                             camera=CameraModel.from_fov(200, 150, 70.0))


@pytest.fixture
def isolated_imports(monkeypatch):
    """sys.path and the plugin modules a test imports are restored after it."""
    monkeypatch.setattr(sys, "path", list(sys.path))
    before = set(sys.modules)
    yield monkeypatch
    for name in set(sys.modules) - before:
        if name.split(".")[0] in ("meancolour_embedder", "h8_plugins", "h8_broken"):
            del sys.modules[name]


@pytest.fixture
def example_on_path(isolated_imports):
    isolated_imports.syspath_prepend(str(EXAMPLE))
    return isolated_imports


PLUGINS_PY = '''
import numpy as np

SEEN = []
VALUE = 3


class Unit:
    dim = 2

    def embed(self, objects):
        return np.tile(np.array([[1.0, 0.0]], np.float32), (len(objects), 1))


def with_seed(seed):
    SEEN.append(("with_seed", seed))
    return Unit()


def no_seed():
    SEEN.append(("no_seed",))
    return Unit()


def with_argument(argument, seed=0):
    SEEN.append(("with_argument", argument, seed))
    return Unit()


def takes_kwargs(**kwargs):
    SEEN.append(("takes_kwargs", kwargs))
    return Unit()


def raises():
    raise RuntimeError("the model file\\nis missing")


def not_an_embedder():
    return 42
'''


@pytest.fixture
def plugins_module(isolated_imports, tmp_path):
    (tmp_path / "h8_plugins.py").write_text(PLUGINS_PY)
    (tmp_path / "h8_broken.py").write_text("import no_such_dependency_h8\n")
    isolated_imports.syspath_prepend(str(tmp_path))
    import h8_plugins

    return h8_plugins


def _localize_parser() -> argparse.ArgumentParser:
    from simgen_eval.localize_cmd import add_localize_arguments

    parser = argparse.ArgumentParser(prog="simgen localize")
    add_localize_arguments(parser)
    return parser


def _env(*paths: Path) -> dict:
    return {**os.environ, "PYTHONPATH": os.pathsep.join(str(p) for p in paths)}


# ---------------------------------------------------------------------------- MODULE:FACTORY


def test_module_factory_spec_localizes_with_the_example_on_pythonpath(box_scene, tmp_path):
    """`simgen localize --embedder meancolour_embedder:MeanColour` in a fresh interpreter with
    examples/meancolour_embedder on PYTHONPATH: results for it, beside the oracle's."""
    out = tmp_path / "loc"
    run = subprocess.run([sys.executable, "-m", "simgen.cli", "localize", str(box_scene),
                          "--embedder", "oracle", SPEC, f"{SPEC}:opponent", "--out", str(out),
                          *LOCALIZE_FLAGS], env=_env(EXAMPLE, REPO), cwd=tmp_path,
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-2000:]
    doc = json.loads((out / "results.json").read_text())
    assert doc["config"]["embedders"] == ["oracle", SPEC, f"{SPEC}:opponent"]
    summaries = {s["embedder"]: s for s in doc["summaries"]}
    for spec in (SPEC, f"{SPEC}:opponent"):
        assert summaries[spec]["count"] == 3 and summaries[spec]["memory_objects"] > 0
        rows = [q for q in doc["queries"] if q["embedder"] == spec]
        assert [q["frame"] for q in rows] == [2, 10, 18]
        assert all(q["num_detections"] >= 3 for q in rows)
    # The boxes' colours differ: their mean colours tell them apart.
    assert summaries[SPEC]["success_rate"] > 0.0
    assert f"| {SPEC} |" in (out / "table.md").read_text()


def test_the_current_folder_is_searched_for_the_module(example_on_path, monkeypatch):
    monkeypatch.setattr(sys, "path", [p for p in sys.path if p not in (str(EXAMPLE), "")])
    monkeypatch.chdir(EXAMPLE)
    embedder = E.make_embedder(SPEC)
    assert embedder.name == "meancolour" and str(EXAMPLE) in sys.path


def test_the_example_embeds_mean_colours_as_unit_rows(example_on_path):
    from simgen_eval.perception import ObjectObservation

    def patch(rgb):
        img = np.zeros((8, 8, 3), np.uint8)
        img[2:6, 2:6] = rgb  # the masked part; the background is black
        mask = np.zeros((8, 8), bool)
        mask[2:6, 2:6] = True
        return ObjectObservation(instance_id=1, frame=0, sequence="seq_00", bbox=(0, 0, 8, 8),
                                 rgb=img, depth=np.ones((8, 8), np.float32), mask=mask,
                                 points=np.zeros((0, 3)), colors=np.zeros((0, 3), np.float32),
                                 pixel_count=16)

    rows = E.make_embedder(SPEC).embed([patch((200, 0, 0)), patch((100, 0, 0)),
                                        patch((0, 0, 90))])
    assert rows.dtype == np.float32 and rows.shape == (3, 3)
    assert np.allclose(rows, [[1, 0, 0], [1, 0, 0], [0, 0, 1]])  # brightness drops out
    assert E.make_embedder(SPEC).embed([]).shape == (0, 3)


def test_the_seed_is_passed_only_to_factories_that_take_one(plugins_module):
    for spec in ("h8_plugins:with_seed", "h8_plugins:no_seed", "h8_plugins:with_argument:abc",
                 "h8_plugins:takes_kwargs", "h8_plugins:Unit"):
        assert E.make_embedder(spec, seed=7).embed([]).shape == (0, 2)
    assert plugins_module.SEEN == [("with_seed", 7), ("no_seed",), ("with_argument", "abc", 7),
                                   ("takes_kwargs", {})]


def test_the_base_class_builds_a_subclass_without_a_seed():
    class Plain(E.Embedder):
        def __init__(self):
            self.dim = 1

    class Seeded(E.Embedder):
        def __init__(self, path, seed=0):
            self.path, self.seed = path, seed

    assert isinstance(Plain.create(None, 3), Plain)
    seeded = Seeded.create("a/b", 5)
    assert (seeded.path, seeded.seed) == ("a/b", 5)


# ---------------------------------------------------------------------------- entry points


def _dist_info(site: Path) -> Path:
    """An installed-distribution record of the example, as pip would write it."""
    info = site / "meancolour_embedder-0.1.0.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: meancolour-embedder\n"
                                   "Version: 0.1.0\n")
    (info / "entry_points.txt").write_text(f"[simgen.embedders]\nmeancolour = {SPEC}\n")
    return site


def test_an_entry_point_is_accepted_and_listed(example_on_path, tmp_path, box_scene):
    example_on_path.syspath_prepend(str(_dist_info(tmp_path / "site")))
    assert E.embedder_specs()[-1] == "meancolour"
    assert E.list_embedders() == ("oracle", "random", "colorhist", "random-vit", "dator",
                                  "class-oracle", "model-oracle", "appearance-oracle")
    help_text = " ".join(_localize_parser().format_help().split())
    assert f"meancolour: entry point {SPEC}" in help_text
    with pytest.raises(UserError, match=r"unknown embedder 'sift' \(known: oracle, .*dator:CKPT, "
                                        r"class-oracle, model-oracle, appearance-oracle, "
                                        r"meancolour\)$"):
        E.make_embedder("sift")
    assert E.make_embedder("meancolour:opponent").name == "meancolour:opponent"

    from simgen_eval.localize_cmd import run_localize

    out = tmp_path / "loc"
    args = _localize_parser().parse_args([str(box_scene), "--embedder", "meancolour",
                                          "--out", str(out), *LOCALIZE_FLAGS])
    assert run_localize(args) == 0
    summary = json.loads((out / "results.json").read_text())["summaries"][0]
    assert summary["embedder"] == "meancolour" and summary["count"] == 3


def test_an_entry_point_is_listed_by_the_command_line(tmp_path):
    site = _dist_info(tmp_path / "site")
    run = subprocess.run([sys.executable, "-m", "simgen.cli", "localize", "--help"],
                         env=_env(site, EXAMPLE, REPO), capture_output=True, text=True,
                         timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    assert f"meancolour: entry point {SPEC}" in " ".join(run.stdout.split())


# ---------------------------------------------------------------------------- errors


@pytest.mark.parametrize("spec, message", [
    ("h8_nowhere:Factory", "embedder 'h8_nowhere:Factory': no module named 'h8_nowhere' on the "
                           "Python path"),
    ("h8_broken:Factory", "embedder 'h8_broken:Factory': importing h8_broken failed: No module "
                          "named 'no_such_dependency_h8'"),
    ("h8_plugins:missing", "embedder 'h8_plugins:missing': module h8_plugins has no attribute "
                           "'missing'"),
    ("h8_plugins:VALUE", "embedder 'h8_plugins:VALUE': h8_plugins:VALUE is a int, not a class "
                         "or callable"),
    ("h8_plugins:raises", "embedder 'h8_plugins:raises': h8_plugins:raises raised "
                          "RuntimeError: the model file is missing"),
    ("h8_plugins:not_an_embedder", "embedder 'h8_plugins:not_an_embedder': "
                                   "h8_plugins:not_an_embedder returned a int, which has no "
                                   "embed(objects) method"),
    ("h8_plugins:no_seed:extra", "embedder 'h8_plugins:no_seed:extra': h8_plugins:no_seed "
                                 "raised TypeError: no_seed() takes 0 positional arguments"),
    ("h8_plugins:Unit:", "embedder 'h8_plugins:Unit:': nothing after the last ':'"),
    (f"{SPEC}:hsv", f"embedder '{SPEC}:hsv': {SPEC} raised ValueError: space 'hsv' is not one "
                    "of rgb, opponent"),
])
def test_plugin_errors_are_one_line_and_name_the_spec(plugins_module, example_on_path, spec,
                                                      message):
    with pytest.raises(UserError) as exc:
        E.make_embedder(spec)
    assert str(exc.value).startswith(message) and "\n" not in str(exc.value)


def test_a_bad_plugin_stops_localize_before_any_work(plugins_module, box_scene, tmp_path):
    from simgen import cli

    for spec in ("h8_nowhere:Factory", "h8_plugins:missing", "h8_plugins:raises"):
        assert cli.main(["localize", str(box_scene), "--embedder", "oracle", spec,
                         "--out", str(tmp_path / "o"), "--quiet"]) == 2
    assert not (tmp_path / "o").exists()


# ---------------------------------------------------------------------------- the bench cache

SUITE = """
[scenes]
preset = "default"
rooms = 1
seeds = [0]
sequences = 1
frames = 8
size = "80x60"
[localize]
embedders = ["oracle", "meancolour_embedder:MeanColour"]
protocols = ["same"]
map_every = 2
query_every = 4
query_offset = 1
[tolerance]
success_rate = 10.0
median_te = 0.05
median_re = 0.03
mAP = 3.0
"""


def test_a_plugin_embedders_code_change_redoes_its_localize_stage(isolated_imports, tmp_path,
                                                                  capsys):
    """A suite with the example embedder, from a copy: a rerun is served from the cache; after
    an edit of the copy's code the localize stage runs again (the scene stays cached)."""
    from simgen_eval import regression

    copy = tmp_path / "plugin"
    shutil.copytree(EXAMPLE, copy)
    isolated_imports.syspath_prepend(str(copy))
    suite = tmp_path / "plugin_suite.toml"
    suite.write_text(SUITE)
    parser = argparse.ArgumentParser()
    regression.add_bench_arguments(parser)
    argv = ["--suite", str(suite), "--baseline", str(tmp_path / "base.json"),
            "--out", str(tmp_path / "bench"), "--quiet"]

    def bench(*extra: str) -> str:
        capsys.readouterr()
        assert regression.run_bench(parser.parse_args([*argv, *extra])) == 0
        return capsys.readouterr().out

    first = bench("--update-baseline")
    figures = json.loads((tmp_path / "base.json").read_text())["figures"]
    assert f"localize.same.{SPEC}.success_rate" in figures
    assert "localize-s0: running" in first
    again = bench("--overwrite")
    assert "scene-s0: cached" in again and "localize-s0: cached" in again
    source = copy / "meancolour_embedder" / "__init__.py"
    source.write_text(source.read_text().replace("1e-12", "1e-9"))
    del sys.modules["meancolour_embedder"]
    edited = bench("--overwrite")
    assert "scene-s0: cached" in edited and "localize-s0: running" in edited


def test_a_declared_version_keys_the_cache_instead_of_the_source(isolated_imports, tmp_path):
    module = tmp_path / "h8_plugins.py"
    isolated_imports.syspath_prepend(str(tmp_path))

    def identity(version: str, body: str) -> dict:
        module.write_text(f"class Versioned:\n    version = {version!r}\n    {body}\n"
                          "    def embed(self, objects):\n        return []\n")
        sys.modules.pop("h8_plugins", None)
        return E.embedder_code_identity("h8_plugins:Versioned")

    first = identity("1", "dim = 2")
    assert first == {"spec": "h8_plugins:Versioned", "factory": "h8_plugins:Versioned",
                     "version": "1"}
    assert identity("1", "dim = 3") == first  # the author says nothing changed
    assert identity("2", "dim = 3") != first
    assert E.embedder_code_identity("colorhist") is None  # simgen's code is fingerprinted already
