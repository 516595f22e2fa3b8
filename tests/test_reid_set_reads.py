"""What `simgen train` and `simgen evaluate` read of a ReID set goes through one checked reader:
a crop, meta.json and crops.csv are read only as regular files of bounded size (a link to one
is followed: a set may be a view of another's crops), and a crop only decoded when it is a
complete PNG; anything else is one line naming the file (never a hang on a FIFO, never
libpng's own line)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import pytest
from test_reid_export import make_scene

from simgen.export.reid_format import read_crop_image

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def reid_set(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("reads")
    scene = make_scene(root / "scene")
    out = root / "R"
    proc = subprocess.run([sys.executable, "-m", "simgen.cli", "reid", str(scene), "--out",
                           str(out), "--quiet"], capture_output=True, text=True, timeout=300,
                          cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    return out


def first_crop(root: Path, split: str, stream: str) -> Path:
    return sorted((root / split).glob(f"*_{stream}.png"))[0]


def spoil(path: Path, kind: str, outside: Path) -> None:
    data = path.read_bytes()
    path.unlink()
    if kind == "truncated":
        path.write_bytes(data[: len(data) // 2])
    elif kind == "garbage":
        path.write_bytes(data[:8] + bytes(range(256)) * 4)
    elif kind == "fifo":
        os.mkfifo(path)
    elif kind == "outside-link":
        path.symlink_to(outside)
    elif kind == "devzero":
        path.symlink_to("/dev/zero")
    elif kind == "directory":
        path.mkdir()


def command(name: str, reid_set: Path, out: Path) -> list[str]:
    cli = [sys.executable, "-m", "simgen.cli", name, str(reid_set), "--out", str(out), "--quiet"]
    if name == "train":
        return [*cli, "--max-steps", "1", "--eval-every", "0", "--device", "cpu"]
    return [*cli, "--embedder", "colorhist"]


CASES = [("train", "meta.json", "fifo", "a FIFO, not a regular file"),
         ("train", "bounding_box_train/rgb", "truncated", "truncated PNG"),
         ("train", "bounding_box_train/rgb", "garbage", "not a PNG"),
         ("train", "bounding_box_train/depth", "fifo", "a FIFO, not a regular file"),
         ("train", "bounding_box_train/depth", "devzero", "a character device, not a regular file"),
         ("evaluate", "query/rgb", "fifo", "a FIFO, not a regular file"),
         ("evaluate", "bounding_box_test/depth", "directory", "a directory, not a regular file"),
         ("evaluate", "crops.csv", "fifo", "a FIFO, not a regular file"),
         ("evaluate", "crops.csv", "truncated", "crops.csv has no row for")]


@pytest.mark.parametrize("name,rel,kind,match", CASES)
def test_a_bad_file_in_the_set_is_one_line_naming_it(reid_set, tmp_path, name, rel, kind, match):
    copy = tmp_path / "R"
    shutil.copytree(reid_set, copy, symlinks=True)
    if "/" in rel:
        split, stream = rel.split("/")
        path = first_crop(copy, split, stream)
        outside = first_crop(reid_set, split, stream)
    else:
        path, outside = copy / rel, reid_set / rel
    spoil(path, kind, outside)
    proc = subprocess.run(command(name, copy, tmp_path / "out"), capture_output=True, text=True,
                          timeout=300, cwd=ROOT)  # a FIFO opened for reading would block
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2, proc.stderr
    assert len(lines) == 1 and match in lines[0], lines
    assert str(path) in lines[0], lines[0]
    assert not (tmp_path / "out").exists()


def test_the_reader_decodes_a_good_crop_and_returns_its_bytes(reid_set):
    path = first_crop(reid_set, "query", "depth")
    image, data = read_crop_image(path, cv2.IMREAD_UNCHANGED)
    assert data == path.read_bytes()
    assert image.dtype.name == "uint16" and image.ndim == 2


def test_a_set_of_links_to_another_sets_crops_is_read_like_it(reid_set, tmp_path):
    """A view of a set (its crops links to the set's, as bench.data_scaling makes them) is read
    as the set itself: a link is followed, to a regular file."""
    view = tmp_path / "view"
    for path in sorted(reid_set.rglob("*")):
        target = view / path.relative_to(reid_set)
        if path.is_dir():
            target.mkdir(parents=True, exist_ok=True)
        else:
            target.parent.mkdir(parents=True, exist_ok=True)
            if path.suffix == ".png":
                target.symlink_to(path)
            else:
                shutil.copy(path, target)
    runs = [subprocess.run(command("evaluate", folder, tmp_path / name), capture_output=True,
                           text=True, timeout=300, cwd=ROOT) for folder, name in
            ((reid_set, "E1"), (view, "E2"))]
    assert [r.returncode for r in runs] == [0, 0], [r.stderr for r in runs]
    tables = [[line for line in (tmp_path / name / "table.md").read_text().splitlines()
               if line.startswith("|")] for name in ("E1", "E2")]  # the figures, not the names
    assert tables[0] == tables[1] and len(tables[0]) > 3


@pytest.mark.parametrize("stream,kind,match", [("rgb", "directory", "a directory, not a regular file"),
                                               ("depth", "truncated", "truncated PNG"),
                                               ("mask", "garbage", "not a PNG")])
def test_the_python_apis_dataset_reads_through_the_same_reader(reid_set, tmp_path, stream,
                                                               kind, match):
    from simgen.errors import UserError
    from simgen.io.torch_datasets import ReIDDataset

    copy = tmp_path / "R"
    shutil.copytree(reid_set, copy, symlinks=True)
    path = first_crop(copy, "query", stream)
    dataset = ReIDDataset(copy, "query")
    index = next(i for i, r in enumerate(dataset.records) if r.rgb_path.name.replace(
        "_rgb.png", f"_{stream}.png") == path.name)
    good = dataset[index]
    assert good["rgb"].dtype.name == "uint8" and good["depth"].dtype.name == "float32"
    spoil(path, kind, first_crop(reid_set, "query", stream))
    with pytest.raises(UserError, match=match) as caught:
        dataset[index]
    assert str(path) in str(caught.value)
