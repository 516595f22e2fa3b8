"""A full disk (issue 33, "nothing lost" part 2), simulated as bench.robustness does with
RLIMIT_FSIZE: a write past the limit fails with EFBIG, as one on a full disk fails with ENOSPC.
Each failing write is one line naming the file it was to be, exit 2, no temporary left and the
outputs of an earlier run byte-identical."""

import errno
import hashlib
import os
import resource
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from simgen.errors import UserError
from simgen.io.atomic import WriteError, atomic_path, write_bytes_atomic, writing
from simgen.io.dataset import CameraModel
from simgen.io.png import encode_image
from simgen_eval.synthetic import write_box_dataset

LOCALIZE = ["--embedder", "oracle", "--map-every", "2", "--map-offset", "0", "--query-every", "3",
            "--query-offset", "1", "--quiet"]
HINT = "File too large (disk full or a file size limit?)"


@pytest.fixture(scope="module")
def boxds(tmp_path_factory):
    return write_box_dataset(tmp_path_factory.mktemp("boxds") / "scene", frames=8,
                             camera=CameraModel.from_fov(80, 60, 70.0))


def limit_file_size(size: int):
    """A preexec function: files past `size` bytes fail to write (EFBIG)."""
    def limit() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (size, size))
    return limit


def run(argv: list, cwd: Path, size: int | None = None) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYOPENGL_PLATFORM": "egl"}
    return subprocess.run(argv, cwd=cwd, capture_output=True, text=True, env=env, timeout=300,
                          preexec_fn=None if size is None else limit_file_size(size))


def simgen(*args) -> list:
    return [sys.executable, "-m", "simgen.cli", *map(str, args)]


def tree(folder: Path) -> dict[str, str]:
    """Every file under `folder` (hidden ones included) -> sha256 of its bytes."""
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def temporaries(folder: Path) -> list[str]:
    return [p.name for p in folder.rglob("*") if ".tmp" in p.name or ".partial" in p.name]


def one_error_line(stderr: str) -> str:
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, lines
    return lines[0]


# --- simgen.io.atomic -----------------------------------------------------------------------------

WRITE_PAST = """
import sys
from pathlib import Path
from simgen.io.atomic import write_bytes_atomic
try:
    write_bytes_atomic(Path(sys.argv[1]), b"n" * 10_000)
except Exception as exc:
    print(type(exc).__name__, exc.errno, exc)
"""


def test_a_write_past_the_limit_names_the_file_and_keeps_the_old_one(tmp_path):
    path = tmp_path / "results.json"
    path.write_bytes(b"old")
    proc = run([sys.executable, "-c", WRITE_PAST, path], tmp_path, size=4096)
    assert proc.stdout.strip() == f"WriteError {errno.EFBIG} cannot write {path}: {HINT}"
    assert path.read_bytes() == b"old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["results.json"]


def test_a_write_error_is_an_os_error_and_a_user_error(tmp_path):
    path = tmp_path / "a.json"
    with pytest.raises(WriteError) as failed, atomic_path(path) as tmp:
        tmp.write_text("half")
        raise OSError(errno.ENOSPC, "No space left on device")
    exc = failed.value
    assert isinstance(exc, UserError) and isinstance(exc, OSError) and exc.errno == errno.ENOSPC
    assert exc.filename == str(path)
    assert str(exc) == f"cannot write {path}: No space left on device (disk full: free some space)"
    assert list(tmp_path.iterdir()) == []


def test_an_error_about_another_file_is_not_called_a_failed_write(tmp_path):
    with pytest.raises(FileNotFoundError) as failed, atomic_path(tmp_path / "copy.bin") as tmp:
        shutil.copyfile(tmp_path / "missing.bin", tmp)
    assert not isinstance(failed.value, WriteError)
    with pytest.raises(WriteError, match=f"^cannot write {tmp_path / 't.csv'}: Input/output error$"):
        with writing(tmp_path / "t.csv"):
            raise OSError(errno.EIO, "Input/output error")
    assert list(tmp_path.iterdir()) == []


# --- simgen.io.png: cv2's encoders in memory, written through simgen.io.atomic ---------------------

WRITE_IMAGE = """
import sys
import numpy as np
from simgen.io.png import write_image_file
image = np.random.default_rng(0).integers(0, 65535, (64, 64), dtype=np.uint16)
try:
    write_image_file(sys.argv[1], image, [16, 1])
except Exception as exc:
    print(exc)
"""


def test_an_image_past_the_limit_is_one_line_not_libpngs(tmp_path):
    path = tmp_path / "crop_depth.png"
    proc = run([sys.executable, "-c", WRITE_IMAGE, path], tmp_path, size=2048)
    assert proc.stdout.strip() == f"cannot write {path}: {HINT}"
    assert proc.stderr == ""  # libpng never wrote the file, so it said nothing
    assert list(tmp_path.iterdir()) == []


def test_encoded_images_are_cv2_imwrites_bytes(tmp_path):
    rng = np.random.default_rng(1)
    images = {".png": (rng.integers(0, 65535, (20, 30), dtype=np.uint16), [cv2.IMWRITE_PNG_COMPRESSION, 1]),
              ".jpg": (rng.integers(0, 255, (20, 30, 3), dtype=np.uint8), [cv2.IMWRITE_JPEG_QUALITY, 90])}
    for extension, (image, params) in images.items():
        path = tmp_path / f"a{extension}"
        cv2.imwrite(str(path), image, params)
        assert encode_image(image, extension, params) == path.read_bytes()
    write_bytes_atomic(tmp_path / "b.png", encode_image(*images[".png"][:1], ".png", images[".png"][1]))
    assert (tmp_path / "b.png").read_bytes() == (tmp_path / "a.png").read_bytes()


# --- the commands ---------------------------------------------------------------------------------

def _full_disk_rerun(tmp_path: Path, argv: list, out: Path, size: int) -> str:
    """Run `argv` (writing `out`), then again with --overwrite on a disk full past `size` bytes:
    the error line, once the earlier output is checked byte-identical and no temporary left."""
    assert run(argv, tmp_path).returncode == 0
    before = tree(out)
    proc = run([*argv, "--overwrite"], tmp_path, size=size)
    assert proc.returncode == 2, proc.stderr
    assert tree(out) == before
    assert temporaries(tmp_path) == []
    return one_error_line(proc.stderr)


def test_localize_on_a_full_disk(boxds, tmp_path):
    line = _full_disk_rerun(tmp_path, simgen("localize", boxds, "--out", "L", *LOCALIZE),
                            tmp_path / "L", 1000)
    assert line == f"simgen localize: error: cannot write L/results.json: {HINT}"


def test_coco_export_on_a_full_disk(boxds, tmp_path):
    line = _full_disk_rerun(tmp_path, simgen("export", "coco", boxds, "--out", "C", "--quiet"),
                            tmp_path / "C", 1000)
    assert line == f"simgen export: error: cannot write C/seq_00.json: {HINT}"


def test_reid_tables_on_a_full_disk(boxds, tmp_path):
    def argv(out: str) -> list:
        return simgen("reid", boxds, "--out", out, "--quiet", "--min-pixels", "10")

    assert run(argv("Rsizes"), tmp_path).returncode == 0
    images = max(p.stat().st_size for p in (tmp_path / "Rsizes").rglob("*.png"))
    tables = min((tmp_path / "Rsizes" / name).stat().st_size for name in ("triplets.csv", "crops.csv"))
    assert images < tables  # a limit between them fails a table, not a crop
    line = _full_disk_rerun(tmp_path, argv("R"), tmp_path / "R", images + 1)
    assert line.startswith("simgen reid: error: cannot write .R.partial")
    assert line.endswith(f".csv: {HINT}")
