"""Resumes that must not mix two runs: a build whose asset mesh changed, a corpus an --overwrite
left half replaced, a training run given another ReID set or a log with lines past its
checkpoint; and a --resume with nothing to do (also of a build an earlier release recorded),
and a full disk during a corpus build."""

import errno
import json
from dataclasses import replace

import pytest
import trimesh

from simgen.catalog import assets
from simgen.config import BuildOptions, load_preset, same_scene_config, scene_config
from simgen.errors import UserError
from simgen.io import staging
from simgen.io.dataset import SequenceWriter
from simgen.pipeline import build as build_mod
from simgen.pipeline import corpus as corpus_mod
from simgen.pipeline.build import build
from simgen.pipeline.corpus import build_corpus, scene_folders

TINY = BuildOptions(rooms=1, seed=0, sequences=1, frames=4, width=64, height=48, workers=1)
BOX = '''
[[models]]
cls = "crate"
model = "red"
file = "box.obj"
mass = 2.0
rooms = ["office"]
count = [2, 2]
'''


@pytest.fixture(autouse=True)
def no_assets_left():
    yield
    assets.deactivate()


class Interrupted(Exception):
    pass


def _interrupt_after(monkeypatch, frames: int) -> None:
    written = []
    real = SequenceWriter.write_frame

    def write_or_stop(self, *args, **kwargs):
        if len(written) >= frames:
            raise Interrupted
        written.append(1)
        return real(self, *args, **kwargs)

    monkeypatch.setattr(SequenceWriter, "write_frame", write_or_stop)


def test_resume_refuses_a_changed_asset_mesh(tmp_path, monkeypatch):
    folder = tmp_path / "assets"
    folder.mkdir()
    trimesh.creation.box(extents=(0.3, 0.2, 0.1)).export(folder / "box.obj")
    (folder / "assets.toml").write_text(BOX)
    preset = replace(load_preset("default"), assets=str(folder))
    out = tmp_path / "out"
    _interrupt_after(monkeypatch, 2)
    with pytest.raises(Interrupted):
        build(preset, TINY, out, progress=False, log=lambda s: None, second_process=False)
    monkeypatch.undo()
    stage = staging.staging_dir(out)
    before = (stage / "scene.json").read_bytes()
    trimesh.creation.box(extents=(0.5, 0.2, 0.1)).export(folder / "box.obj")
    with pytest.raises(UserError, match=r"^the asset crate/red \(box.obj\) changed since the "
                                        r"interrupted build at .*: pass --overwrite$"):
        build(preset, TINY, out, resume=True, progress=False, log=lambda s: None,
              second_process=False)
    assert (stage / "scene.json").read_bytes() == before and not out.exists()


def test_resume_of_a_finished_build_has_nothing_to_do(tmp_path):
    out = tmp_path / "out"
    build(load_preset("default"), TINY, out, progress=False, log=lambda s: None)
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    lines = []
    summary = build(load_preset("default"), TINY, out, resume=True, progress=False,
                    log=lines.append)
    assert lines == [f"nothing to resume: {out} is complete"] and summary["frames_rendered"] == 0
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before
    with pytest.raises(UserError, match="output folder exists: .*pass --overwrite"):
        build(load_preset("default"), replace(TINY, seed=1), out, resume=True, progress=False)


def test_a_build_recorded_before_an_option_existed_is_still_finished(tmp_path):
    """scene.json of an earlier release lacks the preset options added since ([randomise]):
    read with today's defaults it is the same config, so --resume finds nothing to do."""
    out = tmp_path / "out"
    build(load_preset("default"), TINY, out, progress=False, log=lambda s: None)
    scene = json.loads((out / "scene.json").read_text())
    del scene["config"]["preset"]["randomise"]
    (out / "scene.json").write_text(json.dumps(scene, indent=1))
    lines = []
    build(load_preset("default"), TINY, out, resume=True, progress=False, log=lines.append)
    assert lines == [f"nothing to resume: {out} is complete"]


def test_same_scene_config_reads_the_recorded_one_with_todays_defaults():
    wanted = json.loads(json.dumps(scene_config(load_preset("reid"), TINY)))
    older = json.loads(json.dumps(wanted))
    del older["preset"]["randomise"]
    assert same_scene_config(wanted, wanted) and same_scene_config(older, wanted)
    other = json.loads(json.dumps(wanted))
    other["preset"]["randomise"]["palette"] = 0.2  # a value, not a default, differs
    assert not same_scene_config(other, wanted)
    unknown = json.loads(json.dumps(older))
    unknown["preset"]["hue"] = 1.0
    for bad in (unknown, {"preset": wanted["preset"]}, None, [], {"preset": 3, "options": {}}):
        assert not same_scene_config(bad, wanted)


CORPUS = BuildOptions(rooms=2, seed=3, sequences=1, frames=2, width=64, height=48, workers=1)


def test_an_interrupted_overwrite_leaves_no_corpus_of_mixed_scenes(tmp_path, monkeypatch):
    out = tmp_path / "corpus"
    preset = load_preset("default")
    build_corpus(preset, CORPUS, out, 2, progress=False, log=lambda s: None)
    real, calls = build_mod.build, []

    def killed_at_the_second(*args, **kwargs):
        calls.append(1)
        if len(calls) == 2:
            raise Interrupted
        return real(*args, **kwargs)

    monkeypatch.setattr(build_mod, "build", killed_at_the_second)
    monkeypatch.setattr("simgen.pipeline.executors.run_jobs", _in_process)
    one_room = replace(CORPUS, rooms=1)
    with pytest.raises(Interrupted):
        build_corpus(preset, one_room, out, 2, overwrite=True, progress=False, log=lambda s: None)
    monkeypatch.undo()
    with pytest.raises(UserError, match=r"^corpus .* is incomplete: 1 of 2 scenes; --resume it"):
        scene_folders(out)
    build_corpus(preset, one_room, out, 2, resume=True, progress=False, log=lambda s: None)
    rooms = [json.loads((p / "scene.json").read_text())["config"]["options"]["rooms"]
             for p in scene_folders(out)]
    assert rooms == [1, 1]


def _in_process(name, task, jobs, *, cpus_per_task, on_done, on_start, address=None, label=str):
    """The executors' run_jobs in this process (so the monkeypatched build runs)."""
    on_start()
    for job in jobs:
        on_done(job, task(job))


def test_a_full_corpus_disk_names_the_path(tmp_path, monkeypatch):
    def full(path, *args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(corpus_mod, "write_text_atomic", full)
    out = tmp_path / "corpus"
    with pytest.raises(UserError, match=rf"^disk full writing {out / 'corpus.json'}: "):
        build_corpus(load_preset("default"), CORPUS, out, 1, progress=False, log=lambda s: None)


# --- training ---------------------------------------------------------------------------------


def _toy_run(tmp_path, seed: int):
    from simgen_dator.toyset import make_toy_reid_set

    return make_toy_reid_set(tmp_path / f"toy{seed}", seed=seed)


def test_train_resume_refuses_another_reid_set(tmp_path):
    from simgen_dator.toyset import toy_config
    from simgen_dator.train import train

    first, other = _toy_run(tmp_path, 0), _toy_run(tmp_path, 1)
    run = tmp_path / "run"
    train(first, toy_config(), run, epochs=2, max_steps=1, eval_every=0, progress=False)
    with pytest.raises(UserError, match="was trained on another ReID set"):
        train(other, None, run, resume=True, max_steps=2, progress=False)
    train(first, None, run, resume=True, max_steps=2, progress=False)


def test_train_resume_drops_log_lines_past_the_checkpoint(tmp_path):
    from simgen_dator.toyset import toy_config
    from simgen_dator.train import train

    root, run = _toy_run(tmp_path, 0), tmp_path / "run"
    train(root, toy_config(), run, epochs=2, max_steps=1, eval_every=0, progress=False)
    log = run / "log.jsonl"
    first = json.loads(log.read_text().splitlines()[0])
    # what a run killed between the log's append and the checkpoint's save leaves
    with open(log, "a") as f:
        f.write(json.dumps({**first, "global_step": first["global_step"] + 1, "killed": 1}) + "\n")
    train(root, None, run, resume=True, progress=False)
    records = [json.loads(line) for line in log.read_text().splitlines()]
    steps = [r["global_step"] for r in records]
    assert not any("killed" in r for r in records)
    assert steps == sorted(set(steps))
    assert [r["epoch"] for r in records if r["complete"]] == [1, 2]
