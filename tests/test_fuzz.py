"""Property-based fuzzing (hypothesis, a fixed number of derandomized examples so CI runs the same
cases every time) of camera.json and of `simgen build`'s numeric flags: never a traceback, only
success or a one-line UserError, and never a non-finite number in what is written."""

import json
import math
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from simgen.cli import build_request, main, make_parser
from simgen.dataset import CAMERA_RANGES, CameraModel, SequenceWriter, open_sequence
from simgen.errors import UserError
from simgen.limits import BUILD_LIMITS

# Floats without subnormals: an imported extension sets flush-to-zero, where hypothesis cannot
# make them.
FUZZ = settings(max_examples=150, derandomize=True, deadline=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture])

any_json_value = st.one_of(
    st.none(), st.booleans(), st.text(max_size=6),
    st.integers(min_value=-(2**70), max_value=2**70),
    st.floats(allow_nan=True, allow_infinity=True, allow_subnormal=False),
    st.lists(st.integers(-3, 3), max_size=3),
)
camera_value = st.one_of(st.floats(min_value=-2e6, max_value=2e6, allow_subnormal=False),
                         st.integers(-10, 70000), any_json_value)


@pytest.fixture(scope="module")
def sequence_folder(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("fuzz") / "seq_00"
    camera = CameraModel.from_fov(64, 48, 60.0)
    writer = SequenceWriter(folder, camera)
    rng = np.random.default_rng(0)
    for i in range(2):
        writer.write_frame(i, i / 30, rng.integers(0, 255, (48, 64, 3), dtype=np.uint8),
                           rng.uniform(0.5, 4.0, (48, 64)), np.zeros((48, 64), np.uint16),
                           np.eye(4), {"lighting": {}})
    writer.finish()
    return folder


@FUZZ
@given(fields=st.dictionaries(st.sampled_from([*CAMERA_RANGES, "intrinsic_matrix", "extra"]),
                              camera_value, max_size=9),
       start_valid=st.booleans())
def test_camera_json_is_read_or_refused_in_one_line(sequence_folder, fields, start_valid):
    base = CameraModel.from_fov(64, 48, 60.0).to_dict() if start_valid else {}
    text = json.dumps({**base, **fields}, allow_nan=True)  # NaN / Infinity tokens included
    (sequence_folder / "camera.json").write_text(text)
    try:
        camera = open_sequence(sequence_folder).camera
    except UserError as exc:
        assert "\n" not in str(exc) and "camera.json" in str(exc)
        return
    for name, (kind, lo, hi) in CAMERA_RANGES.items():
        value = getattr(camera, name)
        assert type(value) is kind and math.isfinite(value) and lo <= value <= hi, (name, value)
    assert camera.fx > 0 and camera.fy > 0 and camera.depth_scale > 0


flag_text = st.one_of(st.integers(min_value=-(2**40), max_value=2**40).map(str),
                      st.sampled_from(["", "abc", "1.5", "1e3", "nan", "inf", "-0", " 7", "0x10"]))
size_text = st.one_of(
    st.tuples(st.integers(-10, 10_000), st.integers(-10, 10_000)).map(lambda wh: f"{wh[0]}x{wh[1]}"),
    st.sampled_from(["", "x", "640", "640x480x3", "nanxnan", "64X48"]))


@FUZZ
@given(flags=st.dictionaries(st.sampled_from(["--rooms", "--seed", "--sequences", "--frames",
                                              "--workers", "--size"]),
                             flag_text, max_size=6),
       size=st.one_of(st.none(), size_text))
def test_build_flags_are_accepted_in_range_or_refused_in_one_line(tmp_path, capsys, flags, size):
    """The whole validation path of `simgen build` (flag parsing, then build_request), which runs
    before anything is generated or written."""
    argv = ["build", "--out", str(tmp_path / "out")]
    for flag, value in {**flags, **({"--size": size} if size is not None else {})}.items():
        argv += [f"{flag}={value}"]
    try:
        args = make_parser().parse_args(argv)
        _, options = build_request(args)
    except SystemExit as exc:
        assert exc.code == 2
        assert len(capsys.readouterr().err.strip().splitlines()) == 1
        return
    except UserError as exc:
        assert "\n" not in str(exc) and re.match(r"^--(rooms|size)\b", str(exc)), str(exc)
        return
    for name, (lo, hi) in BUILD_LIMITS.items():
        assert lo <= getattr(options, name) <= hi, (name, getattr(options, name))
    assert not (tmp_path / "out").exists()


NON_FINITE = re.compile(r"\b(nan|inf|infinity)\b", re.IGNORECASE)


@settings(max_examples=3, derandomize=True, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seed=st.one_of(st.just(BUILD_LIMITS["seed"][1]), st.integers(*BUILD_LIMITS["seed"])),
       frames=st.integers(2, 3), width=st.sampled_from([64, 80]))
def test_tiny_builds_write_only_finite_numbers(tmp_path, capsys, seed, frames, width):
    out = tmp_path / "out"
    shutil.rmtree(out, ignore_errors=True)
    rc = main(["build", "--out", str(out), "--seed", str(seed), "--frames", str(frames),
               "--size", f"{width}x48", "--sequences", "1", "--rooms", "2", "--quiet"])
    assert rc == 0, capsys.readouterr().err
    texts = [out / "scene.json", *out.glob("seq_*/*.txt"), *out.glob("seq_*/*.json*")]
    for path in texts:
        text = path.read_text()
        assert not NON_FINITE.search(text), path
        if path.suffix == ".json":
            tokens: list[str] = []
            json.loads(text, parse_constant=tokens.append)
            assert tokens == [], path
