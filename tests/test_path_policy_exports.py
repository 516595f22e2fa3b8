"""One path policy for every reader of a built scene: `simgen reid`, `simgen export coco`,
`simgen view` and `simgen localize` refuse a sequence folder or a frame file that links outside
the dataset (one line naming the path, exit 2, nothing written) and read a link that stays
inside it like the file it names."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from test_reid_export import make_scene

from simgen import cli
from simgen.errors import UserError
from simgen.io.dataset_paths import inside_dataset

REID = ["--min-pixels", "50", "--frame-step", "2", "--query-seq", "seq_00", "--no-progress"]
LOCALIZE = ["--embedder", "oracle", "--map-every", "2", "--query-every", "3", "--query-offset", "1",
            "--k-best", "2", "--quiet"]


@pytest.fixture(scope="module")
def builds(tmp_path_factory) -> tuple[Path, Path]:
    """Two scenes: the one a test copies and links from, and another build to link into."""
    root = tmp_path_factory.mktemp("policy")
    return make_scene(root / "scene"), make_scene(root / "other", seed=1)


def _copy(scene: Path, tmp_path: Path) -> Path:
    copy = tmp_path / "scene"
    shutil.copytree(scene, copy)
    return copy


def _sequence_linked_out(builds, tmp_path) -> tuple[Path, Path]:
    """A copy of the scene whose seq_00 is a link to the other build's seq_00."""
    copy = _copy(builds[0], tmp_path)
    shutil.rmtree(copy / "seq_00")
    (copy / "seq_00").symlink_to(builds[1] / "seq_00", target_is_directory=True)
    return copy, copy / "seq_00"


def _frame_linked_out(builds, tmp_path) -> tuple[Path, Path]:
    """A copy of the scene whose first instance mask is a link to the other build's."""
    copy = _copy(builds[0], tmp_path)
    frame = copy / "seq_00" / "instance" / "000000.png"
    frame.unlink()
    frame.symlink_to(builds[1] / "seq_00" / "instance" / "000000.png")
    return copy, frame


def _command(name: str, dataset: Path, out: Path) -> list[str]:
    return {"reid": ["reid", str(dataset), "--out", str(out), *REID],
            "coco": ["export", "coco", str(dataset), "--out", str(out), "--quiet"],
            "view": ["view", str(dataset), "--out", str(out), "--quiet"],
            "localize": ["localize", str(dataset), *LOCALIZE, "--out", str(out)]}[name]


def _out(name: str, tmp_path: Path) -> Path:
    return tmp_path / ("out.rrd" if name == "view" else "out")


def _run(name: str, dataset: Path, out: Path, capsys) -> tuple[int, str]:
    if name == "view":
        pytest.importorskip("rerun")
    code = cli.main(_command(name, dataset, out))
    return code, capsys.readouterr().err


COMMANDS = ["reid", "coco", "view", "localize"]


@pytest.mark.parametrize("name", COMMANDS)
@pytest.mark.parametrize("damage", [_sequence_linked_out, _frame_linked_out])
def test_a_link_out_of_the_dataset_is_refused_in_one_line(builds, tmp_path, capsys, name, damage):
    dataset, link = damage(builds, tmp_path)
    out = _out(name, tmp_path)
    code, err = _run(name, dataset, out, capsys)
    lines = err.strip().splitlines()
    assert code == 2, err
    assert len(lines) == 1 and "outside the dataset" in lines[0], err
    assert str(link) in lines[0], err
    assert not out.exists()
    if name == "coco":
        assert not (dataset / "coco").exists()


def test_reid_and_coco_name_the_linked_sequence_folder(builds, tmp_path, capsys):
    dataset, link = _sequence_linked_out(builds, tmp_path)
    target = builds[1] / "seq_00"
    for name in ("reid", "coco"):
        _, err = _run(name, dataset, tmp_path / name, capsys)
        assert err.strip().endswith(f"sequence folder links outside the dataset {dataset} "
                                    f"(to {target.resolve()}): {link}"), err


@pytest.mark.parametrize("name", COMMANDS)
def test_a_sequence_linked_to_another_inside_the_dataset_is_read(builds, tmp_path, capsys, name):
    dataset = _copy(builds[0], tmp_path)
    shutil.rmtree(dataset / "seq_01")
    (dataset / "seq_01").symlink_to("seq_00", target_is_directory=True)
    out = _out(name, tmp_path)
    code, err = _run(name, dataset, out, capsys)
    assert code == 0, err
    assert out.exists()


def test_the_policy_follows_links_and_allows_aliases_inside(tmp_path):
    root = tmp_path / "data"
    (root / "seq_00").mkdir(parents=True)
    (root / "alias").symlink_to("seq_00")
    assert inside_dataset(root / "alias", root) == (root / "seq_00").resolve()
    (root / "up").symlink_to("..")
    with pytest.raises(UserError, match=r"^frame file links outside the dataset .* \(to "):
        inside_dataset(root / "up" / "x.png", root)
    with pytest.raises(UserError, match=r"^sequence folder links outside"):
        inside_dataset(root / "seq_00" / ".." / ".." / "elsewhere", root, "sequence folder")
