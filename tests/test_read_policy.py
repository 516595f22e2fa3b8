"""The read policy of simgen.io.dataset_paths (issue 33, "nothing lost" part 2): every metadata
file a command reads is a regular file of bounded size, refused in one line naming it otherwise,
never opened when it is a FIFO (which would block the command forever) or a device. And an asset
mesh that is not text says so, not which optional package trimesh missed."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from simgen.catalog.asset_meshes import read_mesh
from simgen.catalog.assets import load_library
from simgen.errors import UserError
from simgen.export.reid_format import is_reid_set, read_meta
from simgen.io.dataset import CameraModel, open_scene
from simgen.io.dataset_paths import JSON_FILE_LIMIT, read_regular_bytes, read_regular_text
from simgen_eval.synthetic import write_box_dataset

BLOCKED_S = 60  # a command still running then is blocked on a FIFO (a fixed one exits in seconds)
EXAMPLE_ASSETS = Path(__file__).resolve().parents[1] / "examples" / "assets"
META_FILES = ("scene.json", "seq_00/camera.json", "seq_00/rgb.txt", "seq_00/groundtruth.txt",
              "seq_00/frames.jsonl")


@pytest.fixture(scope="module")
def boxds(tmp_path_factory):
    return write_box_dataset(tmp_path_factory.mktemp("boxds") / "scene", frames=8,
                             camera=CameraModel.from_fov(80, 60, 70.0))


def _copy(dataset: Path, tmp_path: Path) -> Path:
    copy = tmp_path / "ds"
    shutil.copytree(dataset, copy)
    return copy


def _unblock(fifo: Path) -> None:
    """Open the FIFO's write end (and close it): a reader blocked opening it gets EOF."""
    try:
        os.close(os.open(fifo, os.O_WRONLY | os.O_NONBLOCK))
    except OSError:  # no reader is waiting (ENXIO): nothing is blocked on it
        pass


def run_bounded(argv: list[str], fifo: Path) -> subprocess.CompletedProcess:
    """`argv` in a subprocess; one still running after BLOCKED_S is blocked on `fifo`: it is
    unblocked and stopped, and the test fails, so no process is left behind."""
    env = {**os.environ, "PYOPENGL_PLATFORM": "egl"}
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        out, err = proc.communicate(timeout=BLOCKED_S)
    except subprocess.TimeoutExpired:
        _unblock(fifo)
        proc.kill()
        proc.communicate()
        pytest.fail(f"{' '.join(map(str, argv))} blocked on the FIFO {fifo}")
    return subprocess.CompletedProcess(argv, proc.returncode, out, err)


def one_line(text: str) -> str:
    lines = text.strip().splitlines()
    assert len(lines) == 1, lines
    return lines[0]


@pytest.mark.parametrize("rel", META_FILES)
def test_a_fifo_as_a_metadata_file_is_refused_unopened(boxds, tmp_path, rel):
    dataset = _copy(boxds, tmp_path)
    fifo = dataset / rel
    fifo.unlink()
    os.mkfifo(fifo)
    proc = run_bounded([sys.executable, "-m", "simgen.cli", "export", "coco", str(dataset),
                        "--out", str(tmp_path / "coco"), "--quiet"], fifo)
    assert proc.returncode == 2
    assert one_line(proc.stderr).endswith(f"{Path(rel).name} is a FIFO, not a regular file: {fifo}")
    assert not (tmp_path / "coco").exists()


def test_the_reader_never_opens_a_fifo_in_process(tmp_path):
    """read_regular_bytes itself: a FIFO, a folder, a device and a file over the bound are
    refused with one line naming them; a regular file's bytes come back."""
    fifo = tmp_path / "pipe.json"
    os.mkfifo(fifo)
    code = ("import sys; from simgen.io.dataset_paths import read_regular_bytes as r\n"
            "try:\n    r(sys.argv[1], 100, 'pipe.json')\n"
            "except Exception as exc:\n    print(exc)\n")
    proc = run_bounded([sys.executable, "-c", code, str(fifo)], fifo)
    assert one_line(proc.stdout) == f"pipe.json is a FIFO, not a regular file: {fifo}"
    with pytest.raises(UserError, match=f"^x is a directory, not a regular file: {tmp_path}$"):
        read_regular_bytes(tmp_path, 100, "x")
    with pytest.raises(UserError, match="^zero is a character device, not a regular file: /dev/zero$"):
        read_regular_bytes(Path("/dev/zero"), 100, "zero")
    big = tmp_path / "big.txt"
    big.write_bytes(b"x" * 101)
    with pytest.raises(UserError, match=f"^big.txt is 101 bytes, more than the 100 such a file may "
                                        f"hold: {big}$"):
        read_regular_text(big, 100, "big.txt")
    assert read_regular_text(big, 101) == "x" * 101
    with pytest.raises(UserError, match=f"^missing m: {tmp_path / 'm'}$"):
        read_regular_bytes(tmp_path / "m", 100, "m")


def test_a_scene_json_beyond_the_bound_is_refused_before_it_is_read(boxds, tmp_path):
    dataset = _copy(boxds, tmp_path)
    os.truncate(dataset / "scene.json", JSON_FILE_LIMIT + 1)  # sparse: nothing is written
    with pytest.raises(UserError, match=f"^scene.json is {JSON_FILE_LIMIT + 1:,} bytes, more than "):
        open_scene(dataset)


def test_metadata_linked_out_of_the_dataset_or_to_a_device_is_refused(boxds, tmp_path):
    dataset = _copy(boxds, tmp_path)
    camera = dataset / "seq_00" / "camera.json"
    camera.unlink()
    camera.symlink_to("/dev/zero")
    with pytest.raises(UserError, match="^camera.json links outside the dataset .* "
                                        f"\\(to /dev/zero\\): {camera}$"):
        open_scene(dataset).sequence("seq_00")
    alias = dataset / "seq_01" / "camera.json"  # a link that stays inside is read as its target
    alias.unlink()
    alias.symlink_to(boxds / "seq_01" / "camera.json")
    with pytest.raises(UserError, match="links outside the dataset"):
        open_scene(dataset).sequence("seq_01")
    shutil.copy(boxds / "seq_01" / "camera.json", dataset / "seq_01" / "cam.json")
    alias.unlink()
    alias.symlink_to("cam.json")
    assert open_scene(dataset).sequence("seq_01").camera == open_scene(boxds).sequence("seq_01").camera


def test_a_folder_as_frames_jsonl_is_refused_not_skipped(boxds, tmp_path):
    dataset = _copy(boxds, tmp_path)
    frames = dataset / "seq_00" / "frames.jsonl"
    frames.unlink()
    frames.mkdir()
    with pytest.raises(UserError, match=f"^frames.jsonl is a directory, not a regular file: {frames}$"):
        open_scene(dataset).sequence("seq_00")


def test_a_fifo_as_a_reid_sets_meta_json(tmp_path):
    meta = tmp_path / "meta.json"
    os.mkfifo(meta)
    assert not is_reid_set(tmp_path)
    with pytest.raises(UserError, match=f"^meta.json is a FIFO, not a regular file: {meta}$"):
        read_meta(tmp_path)


# --- asset meshes -------------------------------------------------------------------------------

GARBAGE = b"\x89PNG\r\n\x1a\n" + bytes(range(256)) * 8
CRATE = ('[[models]]\ncls = "crate"\nmodel = "cube"\nfile = "crate.obj"\nsize = [0.4, 0.4, 0.4]\n'
         'placement = "free"\nmass = 4.0\nrooms = ["office", "living_room"]\ncount = [1, 1]\n')


def test_an_obj_that_is_not_text_is_called_so(tmp_path):
    folder = tmp_path / "assets"
    folder.mkdir()
    (folder / "assets.toml").write_text(CRATE)
    (folder / "crate.obj").write_bytes(GARBAGE)
    with pytest.raises(UserError) as refused:
        load_library(folder)
    message = str(refused.value)
    assert message.endswith("models[0].file: cannot use 'crate.obj' as a mesh: it is not a "
                            "readable OBJ file (not UTF-8 text: byte 0)")
    assert "chardet" not in message and "Module" not in message
    shutil.copy(EXAMPLE_ASSETS / "crate.obj", folder / "crate.obj")  # the real one still loads
    assert len(read_mesh(folder / "crate.obj")) >= 1


def test_a_frames_jsonl_that_lost_records_is_refused_by_the_readers(boxds, tmp_path):
    """A zero-byte (or truncated) frames.jsonl beside a full groundtruth.txt was read as 'no
    records', and localize, view and coco went on with exit 0; the reader now refuses it."""
    from simgen.io.dataset import open_sequence

    seq = _copy(boxds, tmp_path) / "seq_00"
    lines = (seq / "frames.jsonl").read_text().splitlines(keepends=True)
    for kept in ([], lines[:-1]):
        broken = tmp_path / f"broken{len(kept)}"
        shutil.copytree(seq, broken)
        (broken / "frames.jsonl").write_text("".join(kept))
        with pytest.raises(UserError, match=rf"frames.jsonl holds {len(kept)} records for the "
                                             rf"{len(lines)} frames of groundtruth.txt"):
            open_sequence(broken)
    assert len(open_sequence(seq).frames) == len(lines)


def test_file_sha256_reads_in_blocks_to_the_digest_of_the_whole(tmp_path):
    import hashlib

    from simgen.io.dataset_paths import MIB, file_sha256

    path = tmp_path / "big.bin"
    data = bytes(range(256)) * (MIB // 128 + 3)  # a little over two blocks
    path.write_bytes(data)
    assert file_sha256(path) == hashlib.sha256(data).hexdigest()
    (tmp_path / "empty").write_bytes(b"")
    assert file_sha256(tmp_path / "empty") == hashlib.sha256(b"").hexdigest()
