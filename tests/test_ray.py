"""`simgen build --scenes N --executor ray`: scenes byte-identical to a local build; the issue's
target (8 scenes on a 2-CPU Ray, one worker killed mid-run) as a slow test. Skipped without the
`ray` extra (`pip install -e .[ray]`)."""

from __future__ import annotations

import hashlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ray = pytest.importorskip("ray")

from simgen.pipeline.corpus import MANIFEST, read_manifest, scene_folders  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
TINY = ["--rooms", "1", "--frames", "3", "--size", "64x48", "--sequences", "2", "--workers", "1"]


def simgen(*args: str, timeout: float = 900) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "simgen.cli", *args], capture_output=True,
                          text=True, timeout=timeout, cwd=ROOT)


def tree(root: Path) -> dict[str, str]:
    return {p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file() and p.name != MANIFEST}


def without_seconds(path: Path) -> list[dict]:
    return [{k: v for k, v in e.items() if k != "seconds"} for e in read_manifest(path)]


def test_ray_scenes_are_byte_identical_to_local(tmp_path):
    local, on_ray = tmp_path / "local", tmp_path / "ray"
    r = simgen("build", "--scenes", "2", "--seed", "11", *TINY, "--out", str(local), "--quiet")
    assert r.returncode == 0, r.stderr
    # no --ray-address: the build starts a Ray of this machine's CPUs and stops it at the end
    r = simgen("build", "--scenes", "2", "--seed", "11", *TINY, "--out", str(on_ray), "--quiet",
               "--executor", "ray")
    assert r.returncode == 0, r.stderr
    assert "2 built on ray" in r.stdout
    assert [p.name for p in scene_folders(on_ray)] == ["scene_0000", "scene_0001"]
    assert tree(on_ray) == tree(local)
    assert without_seconds(on_ray / MANIFEST) == without_seconds(local / MANIFEST)


def _children() -> dict[int, list[int]]:
    kids: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                ppid = int((entry / "stat").read_text().rpartition(")")[2].split()[1])
            except (OSError, ValueError, IndexError):
                continue
            kids.setdefault(ppid, []).append(int(entry.name))
    return kids


def _descendants(pid: int) -> list[int]:
    kids, out, todo = _children(), [], [pid]
    while todo:
        for child in kids.get(todo.pop(), []):
            out.append(child)
            todo.append(child)
    return out


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""


@pytest.mark.slow
def test_target_eight_scenes_on_two_cpus_survive_a_killed_worker(tmp_path):
    """The issue's target: `simgen build --scenes 8 --rooms 2 --frames 30 --size 320x240
    --executor ray` on ray.init(num_cpus=2); one Ray worker is SIGKILLed while it writes a scene,
    Ray runs that scene again, and the corpus ends with 8 complete scenes; the killed scene is
    byte-identical to a local build of its seed."""
    out = tmp_path / "corpus"
    flags = ["--rooms", "2", "--frames", "30", "--size", "320x240"]
    ray.init(num_cpus=2, include_dashboard=False)  # this process's Ray: its workers are ours
    try:
        address = ray.get_runtime_context().gcs_address
        proc = subprocess.Popen([sys.executable, "-m", "simgen.cli", "build", "--scenes", "8",
                                 *flags, "--out", str(out), "--quiet", "--executor", "ray",
                                 "--ray-address", address],
                                cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True)
        victim, killed_scene = None, None
        deadline = time.monotonic() + 600
        while victim is None and time.monotonic() < deadline and proc.poll() is None:
            staged = [p for p in out.glob(".scene_*.partial") if any(p.glob("seq_*/rgb/*.png"))]
            workers = [p for p in _descendants(os.getpid())
                       if _cmdline(p).startswith("ray::run_scene")]
            if len(staged) == 1 and len(workers) == 1:  # one scene at a time (2 CPUs each)
                victim, killed_scene = workers[0], staged[0].name[1:-len(".partial")]
                os.kill(victim, signal.SIGKILL)
            time.sleep(0.05)
        assert victim is not None, "no Ray worker was seen writing a scene"
        stdout, stderr = proc.communicate(timeout=3000)
        assert proc.returncode == 0, stderr
        assert "8 scenes (seeds 0..7; 8 built on ray)" in stdout
    finally:
        ray.shutdown()
    entries = read_manifest(out / MANIFEST)
    assert [e["scene"] for e in entries] == [f"scene_{k:04d}" for k in range(8)]
    assert [p.name for p in scene_folders(out)] == [e["scene"] for e in entries]
    assert not list(out.glob(".*.partial"))
    for entry in entries:
        scene_json = out / entry["scene"] / "scene.json"
        assert hashlib.sha256(scene_json.read_bytes()).hexdigest() == entry["scene_sha256"]
        assert entry["seed"] == int(entry["scene"][-4:]) and 0 < entry["frames"] <= 60
        assert all((out / entry["scene"] / seq / ".complete").is_file()
                   for seq in ("seq_00", "seq_01"))
    single = tmp_path / "single"
    r = simgen("build", "--seed", str(int(killed_scene[-4:])), *flags, "--out", str(single),
               "--quiet")
    assert r.returncode == 0, r.stderr
    assert tree(single) == tree(out / killed_scene)


def test_an_unreachable_ray_address_is_one_line_not_minutes_of_retries(tmp_path):
    import socket

    with socket.socket() as probe:  # a loopback port nobody listens on once this closes
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    proc = simgen("build", *TINY, "--scenes", "1", "--executor", "ray", "--ray-address",
                  f"127.0.0.1:{port}", "--out", str(tmp_path / "c"), timeout=120)
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and f"127.0.0.1:{port}: nothing answers there" in proc.stderr
    assert not (tmp_path / "c").exists()


def test_a_listening_address_passes_the_reachability_check():
    import socket

    from simgen.errors import UserError
    from simgen.pipeline.executors import check_reachable

    with socket.socket() as server:
        server.bind(("127.0.0.1", 0))
        server.listen()
        port = server.getsockname()[1]
        check_reachable(f"127.0.0.1:{port}")
        check_reachable(f"ray://127.0.0.1:{port}")
    check_reachable("auto")  # left to Ray
    with pytest.raises(UserError, match="nothing answers there"):
        check_reachable(f"127.0.0.1:{port}")


# --- a local Ray does not outlive the build that started it ----------------------------------

MARK = "SIMGEN_TEST_RAY_BUILD"  # set by the test only: every process the build starts inherits it


def _marked(token: str) -> list[int]:
    """This user's processes whose environment carries MARK=token (the build's descendants,
    reparented or not)."""
    entry = f"{MARK}={token}".encode()
    pids = []
    for folder in Path("/proc").glob("[0-9]*"):
        try:
            if entry in (folder / "environ").read_bytes().split(b"\0"):
                pids.append(int(folder.name))
        except OSError:
            continue
    return pids


def _start_marked_build(out: Path, token: str) -> subprocess.Popen:
    env = {**os.environ, MARK: token, "PYOPENGL_PLATFORM": "egl"}
    return subprocess.Popen([sys.executable, "-m", "simgen.cli", "build", "--scenes", "2",
                             "--rooms", "1", "--frames", "20000", "--size", "64x48",
                             "--sequences", "2", "--workers", "1", "--quiet", "--executor", "ray",
                             "--out", str(out)], cwd=ROOT, env=env, start_new_session=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


RAY_AGENTS = ("ray::DashboardAgent", "ray::RuntimeEnvAgent")  # what outlived a killed build


def _agents_up(token: str) -> bool:
    names = [_cmdline(pid) for pid in _marked(token)]
    return all(any(name.startswith(agent) for name in names) for agent in RAY_AGENTS)


def _wait_mid_run(out: Path, proc: subprocess.Popen, token: str, agents_s: float = 10.0) -> None:
    """Until a scene has frames on disk and the raylet's agents run among the build's own
    processes (the moment at which they outlived a killed build), or `agents_s` after the first
    frame: a Ray beside this one (another test's) may hold the ports they need. The build is
    long enough to be running still then on a fast, quiet machine too: 20,000 frames a sequence
    (the tour repeats), over a minute a scene at 64x48 where 1,200 frames took 5 s."""
    deadline, first_frame = time.monotonic() + 600, None
    while first_frame is None or not (_agents_up(token)
                                      or time.monotonic() > first_frame + agents_s):
        assert proc.poll() is None, proc.stderr.read()
        assert time.monotonic() < deadline, "no scene frame written within 600 s"
        if first_frame is None and any(out.glob(".scene_*.partial/seq_*/rgb/*.png")):
            first_frame = time.monotonic()
        time.sleep(0.05)


def _assert_none_left(token: str, within_s: float = 30.0) -> None:
    deadline = time.monotonic() + within_s
    while (left := _marked(token)) and time.monotonic() < deadline:
        time.sleep(0.2)
    names = [_cmdline(pid) for pid in left]
    for pid in left:  # leave nothing behind for the next test either
        os.kill(pid, signal.SIGKILL)
    assert not left, names


@pytest.mark.slow
def test_a_sigkilled_build_leaves_no_ray_process(tmp_path):
    token = f"{os.getpid()}-sigkill"
    proc = _start_marked_build(tmp_path / "c", token)
    _wait_mid_run(tmp_path / "c", proc, token)
    proc.kill()  # the build alone, as `kill -9 PID` does: Ray's processes are not signalled
    proc.communicate(timeout=60)
    _assert_none_left(token)


@pytest.mark.slow
def test_ctrl_c_stops_the_local_ray_in_one_line(tmp_path):
    token = f"{os.getpid()}-sigint"
    proc = _start_marked_build(tmp_path / "c", token)
    _wait_mid_run(tmp_path / "c", proc, token)
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and err.strip().splitlines()[-1] == "simgen build: interrupted"
    _assert_none_left(token)
