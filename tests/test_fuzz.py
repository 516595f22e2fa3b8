"""Property-based fuzzing (hypothesis, a fixed number of derandomized examples so CI runs the same
cases every time) of camera.json, suites, a ReID set's meta.json and the numeric flags of
`simgen build`, `simgen localize` and `simgen reid` (presets: tests/test_config.py): never a
traceback, only success or a one-line UserError, and never a non-finite number in what is read or
written."""

import copy
import dataclasses
import json
import math
import re
import shutil
import tomllib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from simgen.cli import build_request, main, make_parser
from simgen.errors import UserError
from simgen.export.reid_format import read_meta
from simgen.io.dataset import CAMERA_RANGES, CameraModel, SequenceWriter, open_sequence
from simgen.limits import BUILD_LIMITS
from simgen_eval.localize_cmd import options_from_args
from simgen_eval.regression.suite import parse_suite

ROOT = Path(__file__).resolve().parents[1]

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
                                              "--fps", "--stride", "--workers", "--size"]),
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
        value = getattr(options, name)
        if value is None:  # --frames: the whole tour, --stride: the preset's; only when not given
            assert name in ("frames", "stride") and f"--{name}" not in flags, name
            continue
        assert lo <= value <= hi, (name, value)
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


# --- suites, meta.json and `simgen localize`'s flags ---------------------------------------------


def _paths_into(data, prefix=()):
    """Every path into a parsed TOML / JSON value (tables, lists and their elements)."""
    out = [prefix] if prefix else []
    if isinstance(data, dict):
        for key, value in data.items():
            out += _paths_into(value, (*prefix, key))
    elif isinstance(data, list):
        for i, value in enumerate(data):
            out += _paths_into(value, (*prefix, i))
    return out


def _edited(data, edits):
    data = copy.deepcopy(data)
    for path, value in edits:
        node = data
        try:
            for key in path[:-1]:
                node = node[key]
            node[path[-1]] = value
        except (KeyError, IndexError, TypeError):  # an earlier edit replaced a parent
            continue
    return data


def _numbers(obj):
    """Every int and float in a nest of dataclasses, dicts, lists and tuples."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        obj = {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)}
    if isinstance(obj, dict):
        for value in obj.values():
            yield from _numbers(value)
    elif isinstance(obj, list | tuple):
        for value in obj:
            yield from _numbers(value)
    elif isinstance(obj, int | float) and not isinstance(obj, bool):
        yield obj


FULL_SUITE = tomllib.loads((ROOT / "eval" / "suites" / "full.toml").read_text())
suite_value = st.one_of(any_json_value, st.integers(-3, 300), st.sampled_from(
    ["seq_00", "seq_07", "oracle", "dator", "kinect_v1", "cross", "bogus", "320x240", "64x4"]))


@FUZZ
@given(edits=st.lists(st.tuples(st.sampled_from(_paths_into(FULL_SUITE)), suite_value),
                      min_size=1, max_size=3))
def test_suites_are_read_or_refused_in_one_line(edits):
    """The full suite (every section, a family) with 1-3 fields replaced: parse_suite gives a
    suite whose numbers are all finite and whose figures and digest can be computed, or one
    line."""
    data = _edited(FULL_SUITE, edits)
    try:
        suite = parse_suite(data, "fuzz")
    except UserError as exc:
        assert "\n" not in str(exc) and str(exc), repr(exc)
        return
    assert all(math.isfinite(v) for v in _numbers(suite)), suite
    assert suite.expected_figures() and len(suite.digest()) > 8


meta_value = st.one_of(any_json_value, st.floats(-1e7, 1e7, allow_subnormal=False),
                       st.dictionaries(st.sampled_from(["cameras", "scene", "x"]),
                                       st.one_of(st.dictionaries(st.text(max_size=3),
                                                                 st.integers(-3, 3), max_size=2),
                                                 any_json_value), max_size=2))
meta_document = st.one_of(
    st.dictionaries(st.sampled_from(["depth_scale", "sources", "format_version", "crops", "x"]),
                    st.one_of(meta_value, st.lists(meta_value, max_size=3)), max_size=5),
    any_json_value)


@FUZZ
@given(meta=meta_document)
def test_reid_meta_json_is_read_or_refused_in_one_line(tmp_path_factory, meta):
    root = tmp_path_factory.mktemp("meta")
    (root / "meta.json").write_text(json.dumps(meta, allow_nan=True))  # NaN / Infinity tokens too
    try:
        read = read_meta(root)
    except UserError as exc:
        assert "\n" not in str(exc) and "meta.json" in str(exc), str(exc)
        return
    assert isinstance(read, dict)
    assert all(math.isfinite(v) for v in _numbers(read)), read
    if "depth_scale" in read:
        assert 0 < read["depth_scale"] <= 1e6


LOCALIZE_FLAGS = ["--map-every", "--map-offset", "--query-every", "--query-offset",
                  "--max-queries", "--min-pixels", "--k-best", "--top-m", "--te-threshold",
                  "--re-threshold", "--seed"]
float_text = st.one_of(flag_text, st.floats(allow_nan=True, allow_infinity=True,
                                            allow_subnormal=False).map(repr),
                       st.sampled_from(["1e-9", "3.2", "0.0", "-0.5", "1e308", "NaN"]))


def _parsed_or_refused(argv: list[str], flags: dict, capsys, convert):
    """(args, convert(args)) for `simgen ARGV FLAGS...`, or None once the refusal is checked:
    exit 2 with one line on stderr, or a one-line UserError naming one of `flags`."""
    argv = argv + [f"{flag}={value}" for flag, value in flags.items()]
    try:
        args = make_parser().parse_args(argv)
        return args, convert(args)
    except SystemExit as exc:
        assert exc.code == 2
        assert len(capsys.readouterr().err.strip().splitlines()) == 1
    except UserError as exc:
        assert "\n" not in str(exc) and re.match(r"^--[a-z-]+\b", str(exc)), str(exc)
        assert str(exc).split(":")[0] in flags, (str(exc), flags)
    return None


@FUZZ
@given(flags=st.dictionaries(st.sampled_from(LOCALIZE_FLAGS), float_text, min_size=1, max_size=6))
def test_localize_flags_are_accepted_in_range_or_refused_in_one_line(tmp_path, capsys, flags):
    """`simgen localize`'s flag parsing and options_from_args, which run before the dataset is
    read: in-range, finite options or exit 2 with one line naming the flag."""
    argv = ["localize", str(tmp_path / "scene"), "--out", str(tmp_path / "loc")]
    parsed = _parsed_or_refused(argv, flags, capsys, options_from_args)
    if parsed is None:
        return
    _, options = parsed
    assert all(math.isfinite(v) for v in _numbers(options)), options
    assert options.map_every >= 1 and options.query_every >= 1
    assert 0 < options.te_threshold <= 1000 and 0 < options.re_threshold <= math.pi
    assert not (tmp_path / "loc").exists()


REID_FLAGS = ["--margin", "--min-pixels", "--max-border-cut", "--frame-step", "--test-fraction",
              "--triplets-per-anchor", "--seed"]


@FUZZ
@given(flags=st.dictionaries(st.sampled_from(REID_FLAGS), float_text, min_size=1, max_size=5))
def test_reid_flags_are_accepted_in_range_or_refused_in_one_line(tmp_path, capsys, flags):
    """`simgen reid`'s flag parsing and config_from_args, which run before any dataset is read:
    in-range, finite options within the documented bounds, or exit 2 with one line naming the
    flag."""
    from simgen.cli.reid import config_from_args
    from simgen.export.reid import SEED_RANGE, ReidExportConfig
    from simgen.options import allowed_range

    argv = ["reid", str(tmp_path / "scene"), "--out", str(tmp_path / "R")]
    parsed = _parsed_or_refused(argv, flags, capsys, config_from_args)
    if parsed is None:
        return
    args, config = parsed
    assert all(math.isfinite(v) for v in _numbers(config)), config
    for f in dataclasses.fields(ReidExportConfig):
        if "range" in f.metadata:
            lo, hi = allowed_range(ReidExportConfig, f.name)
            assert lo <= getattr(config, f.name) <= hi, (f.name, config)
    assert 0 <= config.test_fraction <= 1 and SEED_RANGE[0] <= args.seed <= SEED_RANGE[1]
    assert not (tmp_path / "R").exists()
