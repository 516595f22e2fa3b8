"""`simgen stats`: Table 1's columns and the extra ones against hand-counted scenes (small scene
folders written here), a corpus folder, several OUTs, a real tiny build counted independently,
and bad folders (one line, exit 2)."""

import json
import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest

from simgen.errors import UserError
from simgen.io import stats


def write_scene(folder: Path, rooms: int, models: list[str], sequences: list[list[dict]]) -> Path:
    """A scene folder as simgen writes it, reduced to what stats reads: scene.json's rooms and
    instances ("class/model" names), and each sequence's frames.jsonl `visible` maps."""
    folder.mkdir(parents=True)
    instances = [{"id": k + 1, "class": m.split("/")[0], "model": m} for k, m in enumerate(models)]
    scene = {"format": "simgen-scene/1", "rooms": [{"id": r} for r in range(rooms)],
             "instances": instances}
    (folder / "scene.json").write_text(json.dumps(scene))
    for s, frames in enumerate(sequences):
        seq = folder / f"seq_{s:02d}"
        seq.mkdir()
        lines = [json.dumps({"index": i, "timestamp": i / 30, "visible": v})
                 for i, v in enumerate(frames)]
        (seq / "frames.jsonl").write_text("".join(line + "\n" for line in lines))
    return folder


# Scene A: 2 rooms, 7 instances of 3 classes; chair/a x3 and desk/x x2 have twins (5 of 7).
# Frames: seq_00 shows 2, 3 and 0 instances of >= 400 px; seq_01 shows 3: 2 of 4 frames qualify.
A_MODELS = ["chair/a", "chair/a", "chair/a", "chair/b", "desk/x", "desk/x", "lamp/y"]
A_FRAMES = [[{"1": 500, "2": 400, "3": 399}, {"1": 1000, "2": 401, "4": 400, "5": 10}, {}],
            [{"1": 400, "2": 400, "3": 400}]]
# Scene B: 1 room, 4 instances; chair/a x2 are twins; its one lamp/y is no twin of A's lamp/y.
# One of its 2 frames qualifies.
B_MODELS = ["mug/m", "chair/a", "chair/a", "lamp/y"]
B_FRAMES = [[{"1": 400, "2": 400, "3": 400, "4": 400}, {"1": 5000}]]


@pytest.fixture()
def scene_a(tmp_path):
    return write_scene(tmp_path / "a", 2, A_MODELS, A_FRAMES)


@pytest.fixture()
def corpus(tmp_path):
    root = tmp_path / "corpus"
    write_scene(root / "scene_0000", 2, A_MODELS, A_FRAMES)
    write_scene(root / "scene_0001", 1, B_MODELS, B_FRAMES)
    # an interrupted scene's staging folder is no scene of the corpus
    write_scene(root / ".scene_0002.partial", 5, ["x/y"] * 9, [[{}]])
    (root / "manifest.jsonl").write_text('{"seed": 0}\n{"seed": 1}\n')
    return root


def test_one_scene_by_hand(scene_a):
    (row,), total = stats.dataset_stats([scene_a])
    assert total is None
    assert (row.scenes, row.rooms, row.sequences, row.frames) == (1, 2, 2, 4)
    assert row.mean_sequence_length == 2.0
    assert (row.classes, row.instances) == (3, 7)
    assert row.instances_per_class == pytest.approx(7 / 3)
    assert row.instances_per_room == pytest.approx(3.5)
    assert row.share_frames_min_objects == pytest.approx(2 / 4)
    assert row.share_twins == pytest.approx(5 / 7)


def test_thresholds_change_the_frame_share(scene_a):
    (row,), _ = stats.dataset_stats([scene_a], min_pixels=399, min_objects=3)
    assert row.share_frames_min_objects == pytest.approx(3 / 4)  # frame 0 now shows 3
    (row,), _ = stats.dataset_stats([scene_a], min_pixels=400, min_objects=4)
    assert row.share_frames_min_objects == 0.0


def test_corpus_is_every_subfolder_holding_a_scene(corpus):
    assert [p.name for p in stats.scene_folders(corpus)] == ["scene_0000", "scene_0001"]
    (row,), _ = stats.dataset_stats([corpus])
    assert (row.scenes, row.rooms, row.sequences, row.frames) == (2, 3, 3, 6)
    assert (row.classes, row.instances) == (4, 11)  # chair, desk, lamp, mug
    assert row.instances_per_class == pytest.approx(11 / 4)
    assert row.instances_per_room == pytest.approx(11 / 3)
    assert row.share_frames_min_objects == pytest.approx(3 / 6)
    assert row.share_twins == pytest.approx((5 + 2) / 11)  # twins only within a scene


def test_several_outs_get_a_total_row(scene_a, corpus):
    rows, total = stats.dataset_stats([scene_a, corpus])
    assert [r.scenes for r in rows] == [1, 2]
    assert (total.path, total.scenes, total.instances, total.frames) == ("all", 3, 18, 10)
    assert total.share_twins == pytest.approx((5 + 5 + 2) / 18)


def test_the_total_counts_a_shared_scene_once(corpus):
    rows, total = stats.dataset_stats([corpus, corpus / "scene_0001"])
    assert [r.instances for r in rows] == [11, 4]
    assert (total.scenes, total.instances, total.frames) == (2, 11, 6)


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "simgen.cli", "stats", *map(str, args)],
                          capture_output=True, text=True, timeout=60)


def test_cli_table_and_json(scene_a, corpus):
    proc = run_cli(scene_a, corpus)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert lines[0].split()[:3] == ["dataset", "scenes", "sequences"]
    assert lines[1].split() == [str(scene_a), "1", "2", "2.0", "3", "7", "2.33", "3.50", "50.0%",
                                "71.4%"]
    assert lines[3].split()[:2] == ["all", "3"]
    proc = run_cli(scene_a, "--json", "--min-pixels", "399")
    doc = json.loads(proc.stdout)
    assert doc["min_pixels"] == 399 and "total" not in doc
    assert doc["datasets"][0]["share_frames_min_objects"] == pytest.approx(0.75)


def test_empty_scene_has_no_ratios(tmp_path):
    folder = write_scene(tmp_path / "empty", 1, [], [[{}, {}]])
    (row,), _ = stats.dataset_stats([folder])
    assert row.instances == 0 and row.instances_per_class is None and row.share_twins is None
    assert row.share_frames_min_objects == 0.0
    cells = stats.format_table([row], 3, 400).splitlines()[1].split()
    assert (cells[6], cells[8], cells[9]) == ("-", "0.0%", "-")


@pytest.mark.parametrize("make, message", [
    (lambda d: None, "no such folder"),
    (lambda d: d.mkdir(), "not a built scene (no scene.json) nor a corpus"),
    (lambda d: write_scene(d, 1, ["a/b"], [[{"1": -3}]]),
     "frames.jsonl line 1: visible.1: -3 is not a pixel count"),
    (lambda d: write_scene(d, 1, ["a/b"], [[{"1": 2.5}]]), "visible.1: 2.5 is not a pixel count"),
    (lambda d: (write_scene(d, 1, ["a/b"], [[{}]]),
                (d / "seq_00" / "frames.jsonl").write_text('{"index": 0, "visible": [1]}\n')),
     "frames.jsonl line 1: visible: expected an object"),
    (lambda d: (write_scene(d, 1, ["a/b"], [[{}]]), (d / "scene.json").write_text("{oops")),
     "scene.json"),
    (lambda d: (write_scene(d, 1, ["a/b"], [[{}]]), (d / "seq_00" / "frames.jsonl").unlink()),
     "missing frames.jsonl"),
])
def test_bad_folders_one_line_exit_2(tmp_path, make, message):
    folder = tmp_path / "bad"
    make(folder)
    with pytest.raises(UserError, match="."):
        stats.dataset_stats([folder])
    proc = run_cli(folder)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], lines


def test_bad_threshold_flag():
    proc = run_cli(".", "--min-pixels", "0")
    assert proc.returncode == 2 and "0 must be at least 1" in proc.stderr


def test_real_tiny_build_counted_independently(tmp_path):
    from simgen.config import BuildOptions, load_preset
    from simgen.pipeline.build import build

    out = tmp_path / "out"
    build(load_preset("default"), BuildOptions(rooms=1, seed=0, sequences=2, frames=4, width=64,
                                               height=48, workers=1),
          out, progress=False, log=lambda s: None)
    scene = json.loads((out / "scene.json").read_text())
    models = Counter(i["model"] for i in scene["instances"])
    frames = [json.loads(line) for s in ("seq_00", "seq_01")
              for line in (out / s / "frames.jsonl").read_text().splitlines()]
    good = sum(sum(p >= 20 for p in f["visible"].values()) >= 3 for f in frames)
    (row,), _ = stats.dataset_stats([out], min_pixels=20)
    assert (row.sequences, row.frames, row.mean_sequence_length) == (2, 8, 4.0)
    assert row.instances == len(scene["instances"]) and row.rooms == len(scene["rooms"]) == 1
    assert row.classes == len({i["class"] for i in scene["instances"]})
    assert row.share_twins == pytest.approx(sum(n for n in models.values() if n > 1)
                                            / len(scene["instances"]))
    assert row.share_frames_min_objects == pytest.approx(good / 8)
    assert 0 < good  # 64x48 frames of an office: some show 3 objects of 20 px
