"""examples/: the asset folder builds into a scene with its instances, and dataloader.py runs a
DataLoader over a built scene."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
ASSETS = ROOT / "examples" / "assets"
TINY = ["--rooms", "1", "--frames", "3", "--size", "64x48"]
ENV = {**os.environ, "PYOPENGL_PLATFORM": "egl"}


def build(out: Path, *flags: str) -> dict:
    subprocess.run([sys.executable, "-m", "simgen.cli", "build", *TINY, *flags, "--out", str(out),
                    "--quiet"], check=True, env=ENV, capture_output=True, timeout=600)
    return json.loads((out / "scene.json").read_text())


@pytest.fixture(scope="module")
def asset_scene(tmp_path_factory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("examples") / "scene"
    return out, build(out, "--assets", str(ASSETS))


def test_the_example_assets_are_small_meshes_with_their_licence():
    meshes = sorted(p.name for p in ASSETS.glob("*.obj"))
    assert meshes == ["crate.obj", "pebble_009.obj", "pebble_485.obj"]
    assert all((ASSETS / m).stat().st_size < 16_000 for m in meshes)
    licence = (ASSETS / "LICENSE.txt").read_text()
    assert "zlib" in licence and all(m in licence for m in meshes)


def test_a_build_with_the_example_assets_places_their_instances(asset_scene):
    _, scene = asset_scene
    models = {i["model"] for i in scene["instances"] if i["class"] in ("crate", "pebble")}
    assert "crate/cube" in models
    assert models & {"pebble/blob_009", "pebble/blob_485"}
    record = scene["assets"]["models"]
    assert set(record) == {"crate/cube", "pebble/blob_009", "pebble/blob_485"}
    for entry in record.values():
        assert entry["sha256"] == hashlib.sha256((ASSETS / entry["file"]).read_bytes()).hexdigest()
    desks = {i["id"] for i in scene["instances"] if i["class"] == "desk"}
    assert all(i["support"] in desks for i in scene["instances"] if i["class"] == "pebble")


def test_dataloader_example_reads_every_frame(asset_scene):
    folder, _ = asset_scene
    proc = subprocess.run([sys.executable, str(ROOT / "examples" / "dataloader.py"), str(folder),
                           "--batch-size", "4", "--workers", "2"], capture_output=True, text=True,
                          check=True, env=ENV, timeout=300)
    lines = proc.stdout.splitlines()
    assert lines[0] == "FrameDataset(scene 'scene', 2 sequences, 6 frames)"
    assert "  rgb        (4, 3, 48, 64) torch.float32" in lines
    assert "  depth      (4, 48, 64) torch.float32" in lines
    assert lines[-1] == "6 frames in 2 batches"
