"""Corpora (`simgen build --scenes N`): layout, manifest, seeds, resume after a SIGKILL, refusals,
and `simgen reid` over a corpus folder. Tiny scenes (1 room, 64x48, 3 frames)."""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from simgen.cli import main
from simgen.pipeline.corpus import MANIFEST, expand_corpora, read_manifest, scene_folders

ROOT = Path(__file__).resolve().parents[1]
# --workers 2 with 2 sequences: each scene renders on 2 CPUs, so the local pool of a 2-core
# machine builds one scene at a time (and a kill lands between scenes or inside one).
TINY = ["--rooms", "1", "--frames", "3", "--size", "64x48", "--sequences", "2", "--workers", "2"]
SEED, SCENES = 5, 2


def simgen(*args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "simgen.cli", *args], capture_output=True,
                          text=True, timeout=timeout, cwd=ROOT)


def tree(root: Path) -> dict[str, str]:
    """Every file under root (hidden ones too) -> sha256 of its bytes."""
    return {p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def without_seconds(entries: list[dict]) -> list[dict]:
    return [{k: v for k, v in e.items() if k != "seconds"} for e in entries]


@pytest.fixture(scope="module")
def corpus(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("corpus") / "ref"
    r = simgen("build", "--scenes", str(SCENES), "--seed", str(SEED), *TINY, "--out", str(out),
               "--quiet")
    assert r.returncode == 0, r.stderr
    return out


def test_corpus_layout_seeds_and_manifest(corpus, tmp_path):
    assert [p.name for p in scene_folders(corpus)] == ["scene_0000", "scene_0001"]
    entries = read_manifest(corpus / MANIFEST)
    assert [e["scene"] for e in entries] == ["scene_0000", "scene_0001"]
    for k, entry in enumerate(entries):
        folder = corpus / entry["scene"]
        scene = json.loads((folder / "scene.json").read_text())
        assert scene["seed"] == entry["seed"] == SEED + k
        assert entry["scene_sha256"] == hashlib.sha256((folder / "scene.json").read_bytes()
                                                       ).hexdigest()
        assert entry["rooms"] == len(scene["rooms"]) == 1
        assert entry["instances"] == len(scene["instances"])
        rgb_rows = [line for name in ("seq_00", "seq_01")
                    for line in (folder / name / "rgb.txt").read_text().splitlines()
                    if line and not line.startswith("#")]
        assert entry["sequences"] == 2 and entry["frames"] == len(rgb_rows) <= 6
        assert entry["status"] == "complete" and entry["seconds"] > 0
        assert entry["preset"] == "default"
    request = json.loads((corpus / "corpus.json").read_text())
    assert (request["scenes"], request["first_seed"]) == (SCENES, SEED)
    # scene_0001 is exactly the scene that `simgen build --seed 6` makes on its own
    single = tmp_path / "single"
    r = simgen("build", "--seed", str(SEED + 1), *TINY, "--out", str(single), "--quiet")
    assert r.returncode == 0, r.stderr
    assert tree(single) == tree(corpus / "scene_0001")
    # the corpus's idea of a scene's config is the one the build records
    from simgen.config import BuildOptions, load_preset, scene_config

    options = BuildOptions(rooms=1, seed=SEED + 1, sequences=2, frames=3, width=64, height=48,
                           workers=2)
    recorded = json.loads((single / "scene.json").read_text())["config"]
    assert json.loads(json.dumps(scene_config(load_preset("default"), options))) == recorded


def _session_pids(sid: int) -> list[int]:
    pids = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            fields = (entry / "stat").read_text().rpartition(")")[2].split()
        except OSError:
            continue
        if fields[0] != "Z" and int(fields[3]) == sid:  # field 6 of stat: the session id
            pids.append(int(entry.name))
    return pids


def test_resume_after_sigkill_is_byte_identical(corpus, tmp_path):
    out = tmp_path / "killed"
    proc = subprocess.Popen([sys.executable, "-m", "simgen.cli", "build", "--scenes", str(SCENES),
                             "--seed", str(SEED), *TINY, "--out", str(out), "--quiet"],
                            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            start_new_session=True)
    deadline = time.monotonic() + 300
    # Kill once scene 0 is in the manifest and scene 1 is being written.
    while time.monotonic() < deadline and proc.poll() is None:
        lines = (out / MANIFEST).read_text().splitlines() if (out / MANIFEST).exists() else []
        if lines and (out / ".scene_0001.partial" / "scene.json").exists():
            break
        time.sleep(0.02)
    assert proc.poll() is None, f"the build ended before it could be killed: {proc.stderr.read()}"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    proc.stderr.close()
    deadline = time.monotonic() + 60
    while _session_pids(proc.pid) and time.monotonic() < deadline:  # workers die with the parent
        time.sleep(0.1)
    assert _session_pids(proc.pid) == []
    assert len(read_manifest(out / MANIFEST)) == 1
    assert not (out / "scene_0001").exists()

    again = simgen("build", "--scenes", str(SCENES), "--seed", str(SEED), *TINY, "--out", str(out))
    assert again.returncode == 2 and again.stderr.count("\n") == 1
    assert "pass --resume" in again.stderr
    r = simgen("build", "--scenes", str(SCENES), "--seed", str(SEED), *TINY, "--out", str(out),
               "--resume", "--quiet")
    assert r.returncode == 0, r.stderr
    assert "1 built on local, 1 already finished" in r.stdout
    assert without_seconds(read_manifest(out / MANIFEST)) == without_seconds(
        read_manifest(corpus / MANIFEST))
    mine, ref = tree(out), tree(corpus)
    del mine[MANIFEST], ref[MANIFEST]
    assert mine == ref  # every scene file, markers included; no staging folder left
    # a finished corpus: --resume builds nothing and leaves the manifest byte for byte
    before = (out / MANIFEST).read_bytes()
    r = simgen("build", "--scenes", str(SCENES), "--seed", str(SEED), *TINY, "--out", str(out),
               "--resume", "--quiet")
    assert r.returncode == 0 and "0 built on local, 2 already finished" in r.stdout, r.stderr
    assert (out / MANIFEST).read_bytes() == before


def test_overwrite_replaces_the_corpus(corpus, tmp_path):
    """--overwrite rebuilds every scene of the new request and drops the scenes of an older,
    larger corpus; a file that is not simgen's is left alone."""
    import shutil

    out = tmp_path / "over"
    shutil.copytree(corpus, out)
    (out / "notes.txt").write_text("keep me\n")
    r = simgen("build", "--scenes", "1", "--seed", str(SEED + 2), *TINY, "--out", str(out),
               "--overwrite", "--quiet")
    assert r.returncode == 0, r.stderr
    assert "1 scene (seed 7; 1 built on local)" in r.stdout
    assert [p.name for p in scene_folders(out)] == ["scene_0000"]
    assert json.loads((out / "scene_0000" / "scene.json").read_text())["seed"] == SEED + 2
    assert [e["seed"] for e in read_manifest(out / MANIFEST)] == [SEED + 2]
    assert json.loads((out / "corpus.json").read_text())["scenes"] == 1
    assert (out / "notes.txt").read_text() == "keep me\n"
    # and back: the same request as the reference gives the reference's scenes byte for byte
    r = simgen("build", "--scenes", str(SCENES), "--seed", str(SEED), *TINY, "--out", str(out),
               "--overwrite", "--quiet")
    assert r.returncode == 0, r.stderr
    mine, ref = tree(out), tree(corpus)
    del mine[MANIFEST], ref[MANIFEST], mine["notes.txt"]
    assert mine == ref


@pytest.mark.parametrize("flags, message", [
    (["--scenes", "0"], "argument --scenes: 0 is outside 1..10000"),
    (["--scenes", "10001"], "argument --scenes: 10001 is outside 1..10000"),
    (["--scenes", "two"], "argument --scenes: invalid integer 'two'"),
    (["--scenes", "2", "--executor", "dask"], "argument --executor: invalid choice: 'dask'"),
    (["--executor", "ray"], "--executor and --ray-address build corpora: add --scenes N"),
    (["--scenes", "2", "--ray-address", "auto"], "--ray-address: only the ray executor joins"),
    (["--scenes", "3", "--seed", "4294967294"], "--scenes 3 from --seed 4294967294: the last "
                                                 "seed would be past 4294967295"),
])
def test_bad_corpus_flags_one_line_exit_2(tmp_path, capsys, flags, message):
    out = tmp_path / "out"
    try:
        code = main(["build", *TINY, "--out", str(out), *flags])
    except SystemExit as exc:
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and message in err, err
    assert not out.exists()


def test_refusals_leave_the_folder_alone(corpus, tmp_path, capsys):
    def run(*args: str) -> str:
        assert main(["build", *TINY, "--quiet", *args]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1
        return err

    before = tree(corpus)
    err = run("--scenes", "2", "--seed", "5", "--out", str(corpus), "--resume", "--frames", "4")
    assert "other --scenes, --seed, options or preset" in err
    err = run("--scenes", "3", "--seed", "5", "--out", str(corpus), "--resume")
    assert "other --scenes, --seed, options or preset" in err
    assert tree(corpus) == before
    other = tmp_path / "mine"
    other.mkdir()
    (other / "notes.txt").write_text("keep me\n")
    assert "is not a corpus simgen built" in run("--scenes", "2", "--out", str(other),
                                                  "--overwrite")
    assert (other / "notes.txt").read_text() == "keep me\n"
    assert "nothing to resume" in run("--scenes", "2", "--out", str(tmp_path / "none"),
                                      "--resume")


def test_ray_executor_without_ray_names_the_extra(tmp_path):
    code = ("import sys; sys.modules['ray'] = None\n"  # what `import ray` meets without the extra
            "from simgen.cli import main\n"
            f"sys.exit(main(['build', '--scenes', '1', *{TINY!r}, '--out', {str(tmp_path / 'o')!r},"
            " '--executor', 'ray']))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT,
                       timeout=120)
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert "--executor ray needs Ray" in r.stderr and "pip install -e .[ray]" in r.stderr
    assert not (tmp_path / "o").exists()  # refused before anything is written


def test_reid_over_a_corpus_keeps_scenes_apart(corpus, tmp_path):
    assert expand_corpora([corpus]) == scene_folders(corpus)
    out = tmp_path / "reid"
    r = simgen("reid", str(corpus), "--out", str(out), "--min-pixels", "20", "--frame-step", "1",
               "--format", "market", "--quiet")
    assert r.returncode == 0, r.stderr
    meta = json.loads((out / "meta.json").read_text())
    assert [s["path"] for s in meta["sources"]] == [str(p) for p in scene_folders(corpus)]
    pairs = [(v["scene"], v["instance_id"]) for v in meta["pids"].values()]
    assert len(set(pairs)) == len(pairs)  # one identity per instance of each scene
    assert {scene for scene, _ in pairs} == {0, 1}
    # pids follow the scenes: all of scene 0's come before scene 1's
    order = sorted((int(pid), scene) for pid, scene in
                   ((pid, v["scene"]) for pid, v in meta["pids"].items()))
    assert [scene for _, scene in order] == sorted(scene for _, scene in order)
    assert (out / "market1501" / "Market-1501-v15.09.15" / "query").is_dir()


def test_one_corpus_build_at_a_time(tmp_path, capsys):
    from simgen.io.staging import StageLock

    out = tmp_path / "busy"
    out.mkdir()
    held = StageLock.acquire(out)  # as a running corpus build holds OUT/.lock
    try:
        assert main(["build", "--scenes", "1", *TINY, "--out", str(out), "--quiet"]) == 2
    finally:
        held.release()
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"another simgen build (pid {os.getpid()}) is writing" in err
    assert sorted(p.name for p in out.iterdir()) == [".lock"]  # nothing else written


@pytest.mark.parametrize("delay_s", [0.4, 1.2, 2.4])
def test_ctrl_c_to_the_process_group_ends_a_corpus_build_in_one_line(tmp_path, delay_s):
    """SIGINT to the whole group, as a terminal's Ctrl-C, at any moment of a corpus build: the
    build ends (no process waits on another), with "interrupted" in one line and exit 130, or
    it had finished (exit 0); no scene process prints a traceback."""
    env = {**os.environ, "PYOPENGL_PLATFORM": "egl"}
    proc = subprocess.Popen([sys.executable, "-m", "simgen.cli", "build", "--scenes", "2",
                             "--rooms", "1", "--frames", "3", "--size", "64x48", "--quiet",
                             "--out", str(tmp_path / "c")], cwd=tmp_path, env=env,
                            start_new_session=True, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    time.sleep(delay_s)
    os.killpg(proc.pid, signal.SIGINT)
    try:
        _, err = proc.communicate(timeout=120)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
        pytest.fail(f"a corpus build interrupted after {delay_s} s did not end")
    assert "Traceback" not in err
    assert proc.returncode in (0, 130), err
    if proc.returncode == 130:
        assert err.strip().splitlines()[-1].endswith("interrupted"), err
