"""Optional per-frame streams in a corpus (`simgen build --scenes N --streams ...`): every scene
writes them, byte for byte as `simgen build --seed S --streams ...` of its seed; corpus.json
records them, so a --resume asking for others is refused; the readers (scene_folders,
FrameDataset) see them, and never a corpus where a scene lacks them. Tiny scenes (1 room, 64x48,
3 frames), built on the local executor (a process pool)."""

from __future__ import annotations

import hashlib
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from simgen.cli import main
from simgen.config import BuildOptions, load_preset
from simgen.errors import UserError
from simgen.io.dataset import SequenceWriter, open_scene
from simgen.io.staging import staging_dir
from simgen.io.torch_datasets import FrameDataset
from simgen.pipeline import build as build_mod
from simgen.pipeline.corpus import MANIFEST, build_corpus, read_manifest, scene_folders

ROOT = Path(__file__).resolve().parents[1]
TINY = ["--rooms", "1", "--frames", "3", "--size", "64x48", "--sequences", "2", "--workers", "2"]
SEED, SCENES = 5, 2
STREAMS = ("semantic", "amodal")
SEQUENCES = ("seq_00", "seq_01")


def simgen(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "simgen.cli", *args], capture_output=True,
                          text=True, timeout=600, cwd=ROOT)


def tree(root: Path) -> dict[str, str]:
    """Every file under root (hidden ones too) -> sha256 of its bytes."""
    return {p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def without(files: dict[str, str], *names: str) -> dict[str, str]:
    return {k: v for k, v in files.items() if k not in names}


@pytest.fixture(scope="module")
def corpus(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("corpus_streams") / "corpus"
    # in the other order: a corpus records (and compares) them in the registry's order
    r = simgen("build", "--scenes", str(SCENES), "--seed", str(SEED), *TINY, "--streams",
               *reversed(STREAMS), "--out", str(out), "--quiet")
    assert r.returncode == 0, r.stderr
    return out


def test_every_scene_has_the_streams_of_a_single_build_of_its_seed(corpus, tmp_path):
    assert json.loads((corpus / "corpus.json").read_text())["streams"] == list(STREAMS)
    entries = read_manifest(corpus / MANIFEST)
    assert [e["streams"] for e in entries] == [list(STREAMS)] * SCENES
    for k, folder in enumerate(scene_folders(corpus)):
        for seq in SEQUENCES:
            for name in STREAMS:
                assert sorted(p.name for p in (folder / seq / name).iterdir()) == [
                    "000000.png", "000001.png", "000002.png"]
            record = json.loads((folder / seq / "frames.jsonl").read_text().splitlines()[0])
            assert {"amodal", "visib_fract", "truncation"} <= set(record)
        single = tmp_path / f"seed_{SEED + k}"
        r = simgen("build", "--seed", str(SEED + k), *TINY, "--streams", *STREAMS, "--out",
                   str(single), "--quiet")
        assert r.returncode == 0, r.stderr
        assert tree(single) == tree(folder)


@pytest.mark.parametrize("streams, asked", [
    (["--streams", "semantic"], "--streams semantic"),
    ([], "no --streams"),
    (["--streams", "semantic", "amodal", "normals"], "--streams normals semantic amodal"),
])
def test_resume_with_other_streams_is_refused_in_one_line(corpus, capsys, streams, asked):
    before = tree(corpus)
    code = main(["build", "--scenes", str(SCENES), "--seed", str(SEED), *TINY, *streams,
                 "--out", str(corpus), "--resume", "--quiet"])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1, err
    assert (f"the corpus at {corpus} was built with --streams semantic amodal; this build asks "
            f"for {asked}: rerun with the same --streams, or pass --overwrite") in err
    assert tree(corpus) == before


def test_resume_with_the_same_streams_builds_nothing(corpus, capsys):
    before = tree(corpus)
    code = main(["build", "--scenes", str(SCENES), "--seed", str(SEED), *TINY, "--streams",
                 *STREAMS, "--out", str(corpus), "--resume", "--quiet"])
    assert code == 0 and "0 built on local, 2 already finished" in capsys.readouterr().out
    assert tree(corpus) == before


def test_frame_dataset_over_the_corpus_gives_the_streams(corpus, tmp_path):
    dataset = FrameDataset(corpus)
    # as over one scene: amodal (one mask per instance in view) only when asked for
    assert dataset.streams == ("semantic",) == FrameDataset(corpus / "scene_0001").streams
    assert len(dataset) == SCENES * len(SEQUENCES) * 3
    item = dataset[len(dataset) - 1]  # scene_0001's seq_01, frame 2
    seq = open_scene(corpus / "scene_0001").sequence("seq_01")
    assert (item["scene"], item["sequence"], item["frame"]) == ("scene_0001", "seq_01", 2)
    np.testing.assert_array_equal(item["semantic"], seq.stream("semantic", 2))
    assert item["semantic"].shape == (48, 64) and item["semantic"].max() > 0
    both = FrameDataset(corpus, streams=["amodal", "semantic"])
    assert both.streams == STREAMS
    amodal = both[0]["amodal"]
    first = open_scene(corpus / "scene_0000").sequence("seq_00")
    assert amodal.dtype == bool and amodal.shape[1:] == (48, 64)
    assert amodal.shape[0] == len(first.frames[0]["amodal"]) > 0
    np.testing.assert_array_equal(amodal, first.stream("amodal", 0))


def test_a_scene_without_a_stream_is_not_part_of_the_corpus(corpus, tmp_path):
    broken = tmp_path / "broken"
    shutil.copytree(corpus, broken)
    shutil.rmtree(broken / "scene_0001" / "seq_00" / "semantic")
    with pytest.raises(UserError, match=r"^corpus .* is incomplete: 1 of 2 scenes; --resume it"):
        scene_folders(broken)
    with pytest.raises(UserError, match="is incomplete: 1 of 2 scenes"):
        FrameDataset(broken)


# --- interrupted builds that met another corpus's scenes (in this process) ------------------

OPTIONS = BuildOptions(rooms=1, seed=3, sequences=1, frames=2, width=64, height=48, workers=1)


class Interrupted(Exception):
    pass


def _in_process(name, task, jobs, *, cpus_per_task, on_done, on_start, address=None, label=str):
    """The executors' run_jobs in this process (so the monkeypatched functions run)."""
    on_start()
    for job in jobs:
        on_done(job, task(job))


def _quiet_corpus(out: Path, **keywords) -> dict:
    return build_corpus(load_preset("default"), OPTIONS, out, 2, progress=False,
                        log=lambda s: None, **keywords)


def _scene_trees(out: Path) -> list[dict[str, str]]:
    return [tree(folder) for folder in scene_folders(out)]


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> dict[tuple[str, ...], Path]:
    """The in-process corpus of OPTIONS, without streams and with ("semantic",)."""
    root = tmp_path_factory.mktemp("reference")
    _quiet_corpus(root / "plain")
    _quiet_corpus(root / "semantic", streams=("semantic",))
    return {(): root / "plain", ("semantic",): root / "semantic"}


def test_resume_rebuilds_scenes_an_overwrite_to_streams_left(reference, tmp_path, monkeypatch):
    out = tmp_path / "corpus"
    shutil.copytree(reference[()], out)
    real, calls = build_mod.build, []

    def killed_at_the_second(*args, **kwargs):
        calls.append(1)
        if len(calls) == 2:
            raise Interrupted
        return real(*args, **kwargs)

    monkeypatch.setattr(build_mod, "build", killed_at_the_second)
    monkeypatch.setattr("simgen.pipeline.executors.run_jobs", _in_process)
    with pytest.raises(Interrupted):
        _quiet_corpus(out, overwrite=True, streams=("semantic",))
    monkeypatch.undo()
    # scene_0001 is still the old corpus's, without semantic/: not a scene of this corpus
    assert not (out / "scene_0001" / "seq_00" / "semantic").exists()
    with pytest.raises(UserError, match="is incomplete: 1 of 2 scenes"):
        scene_folders(out)
    summary = _quiet_corpus(out, resume=True, streams=("semantic",))
    assert (summary["built"], summary["kept"]) == (1, 1)
    assert _scene_trees(out) == _scene_trees(reference[("semantic",)])


def test_a_scene_staged_with_other_streams_starts_over(reference, tmp_path, monkeypatch):
    out = tmp_path / "corpus"
    written = []
    real = SequenceWriter.write_frame

    def one_frame_then_stop(self, *args, **kwargs):
        if written:
            raise Interrupted
        written.append(1)
        return real(self, *args, **kwargs)

    monkeypatch.setattr(SequenceWriter, "write_frame", one_frame_then_stop)
    monkeypatch.setattr("simgen.pipeline.executors.run_jobs", _in_process)
    with pytest.raises(Interrupted):
        _quiet_corpus(out, streams=("semantic",))
    monkeypatch.undo()
    stage = staging_dir(out / "scene_0000")
    assert (stage / "seq_00" / "semantic" / "000000.png").is_file()
    _quiet_corpus(out, overwrite=True)  # finishing that stage would keep its semantic/ files
    assert not stage.exists()
    assert _scene_trees(out) == _scene_trees(reference[()])
    assert without(tree(out), MANIFEST) == without(tree(reference[()]), MANIFEST)


def test_streams_are_checked_before_anything_is_written(tmp_path):
    out = tmp_path / "corpus"
    with pytest.raises(UserError, match=r"^streams: unknown stream 'height' \(known: "):
        build_corpus(load_preset("default"), OPTIONS, out, 2, streams=("height",),
                     progress=False, log=lambda s: None)
    assert not out.exists()
