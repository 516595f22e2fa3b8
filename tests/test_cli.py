"""Bad input: one line naming the problem, exit code 2, nothing created or changed."""

import signal
import subprocess
import sys
from importlib.metadata import EntryPoint

import pytest

from simgen.cli import main
from simgen.cli.registry import Command
from simgen.errors import UserError


def run_cli(args, cwd):
    return subprocess.run([sys.executable, "-m", "simgen.cli", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize("args, message", [
    (["--rooms", "0"], "--rooms: 0 is outside 1..32"),
    (["--rooms", "33"], "--rooms: 33 is outside 1..32"),
    (["--rooms", "abc"], "invalid integer 'abc'"),
    (["--size", "10x10"], "--size: 10x10 is outside 64x48"),
    (["--size", "big"], "--size: 'big' is not WIDTHxHEIGHT"),
    (["--preset", "nosuch"], "unknown preset 'nosuch'"),
    (["--frames", "0"], "argument --frames: 0 is outside 2..100000"),
    (["--frames", "10000000000"], "argument --frames: 10000000000 is outside 2..100000"),
    (["--seed", "-1"], "argument --seed: -1 is outside 0..4294967295"),
    (["--seed", str(2**32)], "argument --seed: 4294967296 is outside 0..4294967295"),
    (["--sequences", "65"], "argument --sequences: 65 is outside 1..64"),
    (["--workers", "0"], "argument --workers: 0 is outside 1..64"),
    (["--size", "100000x100000"], "--size: 100000x100000 is outside 64x48 .. 4096x4096"),
    (["--bogus"], "unrecognized arguments: --bogus"),
])
def test_bad_build_flags(tmp_path, args, message):
    proc = run_cli(["build", "--out", str(tmp_path / "out"), *args], tmp_path)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], proc.stderr
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("toml, message", [
    ("rooms = 'four'\n", "rooms: expected an integer"),
    ("colour = 3\n", "unknown key 'colour'"),
    ("this is not toml", "malformed preset"),
    ("[[room_programs]]\ntype = 'dungeon'\n", "unknown room type 'dungeon'"),
    ("twin_variation = 2.0\n[[room_programs]]\ntype = 'office'\n",
     "twin_variation: 2.0 is outside [0.0, 1.0]"),
    ("[[room_programs]]\ntype = 'office'\nfurniture = [{cls = 'piano'}]\n", "unknown class 'piano'"),
])
def test_bad_presets(tmp_path, capsys, toml, message):
    preset = tmp_path / "bad.toml"
    preset.write_text(toml)
    rc = main(["build", "--preset", str(preset), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2
    assert len(err) == 1 and message in err[0], err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.toml"]


def test_existing_output_is_refused_and_untouched(tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    rc = main(["build", "--out", str(out), "--frames", "2"])
    assert rc == 2
    err = capsys.readouterr().err
    # not a simgen build: --overwrite would refuse too, so the message says what will work
    assert "output folder exists and is not a simgen build" in err and "another --out" in err
    assert "--overwrite" not in err
    assert [p.name for p in out.iterdir()] == ["keep.txt"]


def test_interrupted_build_needs_resume_or_overwrite(tmp_path, capsys):
    from simgen.io.staging import BUILD_MARKER, BUILD_MARKER_TEXT

    (tmp_path / ".out.partial").mkdir()
    (tmp_path / ".out.partial" / BUILD_MARKER).write_text(BUILD_MARKER_TEXT)
    rc = main(["build", "--out", str(tmp_path / "out"), "--frames", "2"])
    assert rc == 2
    assert "pass --resume" in capsys.readouterr().err
    rc = main(["build", "--out", str(tmp_path / "other"), "--resume"])
    assert rc == 2
    assert "nothing to resume" in capsys.readouterr().err


def test_help_is_instant_and_needs_no_gl(tmp_path):
    code = ("import sys, simgen.cli\n"
            "try:\n    simgen.cli.main(['--help'])\nexcept SystemExit:\n    pass\n"
            "heavy = {'pyrender', 'OpenGL', 'pybullet', 'torch', 'open3d'} & set(sys.modules)\n"
            "print(sorted(heavy))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path)
    assert proc.stdout.strip().endswith("[]"), proc.stdout


def test_pybullet_import_prints_nothing(tmp_path):
    code = ("from simgen.pipeline.settle import import_pybullet; p = import_pybullet(); "
            "print('connected' if p.connect(p.DIRECT) >= 0 else 'failed')")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout == "connected\n"
    assert "pybullet build time" not in proc.stderr


def test_build_summary_reads_as_english():
    from simgen.pipeline.build import format_summary

    summary = {"out": "o", "rooms": 1, "doors": 0, "instances": 1,
               "instances_per_class": {"desk": 1}, "sequences": 1, "frames": 2,
               "frames_rendered": 2, "seconds_render": 1.0, "seconds_total": 1.5}
    assert format_summary(summary) == ("built o: 1 room, 0 doors, 1 instance (desk 1); "
                                       "1 sequence, 2 frames (2 rendered at 2.0 fps); 1.5 s")
    summary.update(seconds_generate=0.34, seconds_steps={"scene_files": 0.16})
    assert format_summary(summary).endswith(
        "; 1.5 s (generation 0.3 s, frames 1.0 s, scene.glb and preview.png after the frames 0.2 s)")


def test_top_level_help_lists_every_command(capsys):
    from simgen.cli import make_parser

    parser = make_parser()
    commands = next(a for a in parser._actions if a.dest == "command").choices
    assert {"build", "reid", "train", "localize", "bench", "export", "view", "stats"} <= set(
        commands)
    with pytest.raises(SystemExit):
        main(["--help"])
    text = " ".join(capsys.readouterr().out.split())
    first = text.split("positional arguments:")[0]
    assert f"The `simgen` command: {', '.join(commands)}." in first


def test_a_command_imports_only_its_own_module():
    """`simgen build` registers build alone and `simgen stats` stats alone; a bare `simgen`,
    --help or an unknown name registers them all (argparse then names every choice)."""
    from simgen.cli import make_parser

    def commands(name):
        parser = make_parser(name)
        return list(next(a for a in parser._actions if a.dest == "command").choices)

    everything = commands(None)
    assert commands("build") == ["build"]
    assert commands("stats") == ["stats"]
    assert commands("train") == ["train"]
    assert commands("--help") == commands("bogus") == everything
    code = ("import sys; from simgen.cli import main; main(['build', '--rooms', '0']); "
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('eval', 'dator') "
            "or m in ('simgen.io.stats', 'simgen.export.coco', 'simgen.export.viewer', "
            "'simgen.export.reid', 'simgen.cli.reid', 'simgen.cli.export', 'simgen.cli.view', "
            "'simgen.cli.stats')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
    assert out.stderr.strip() == "simgen build: error: --rooms: 0 is outside 1..32"


def test_build_request_makes_its_options_with_the_api_constructor(monkeypatch):
    import simgen.api
    from simgen.cli import build_request, make_parser

    calls = []
    real = simgen.api.build_options

    def spy(preset, **kw):
        calls.append(kw)
        return real(preset, **kw)

    monkeypatch.setattr(simgen.api, "build_options", spy)
    args = make_parser().parse_args(["build", "--rooms", "2", "--seed", "7", "--frames", "9",
                                     "--fps", "15", "--stride", "3", "--size", "96x64",
                                     "--workers", "1", "--antialias", "--sequences", "3"])
    preset, options = build_request(args)
    assert calls == [{"seed": 7, "rooms": 2, "sequences": 3, "frames": 9, "fps": 15,
                      "stride": 3, "size": (96, 64), "workers": 1, "antialias": True}]
    assert options == real(preset, seed=7, rooms=2, sequences=3, frames=9, fps=15, stride=3,
                           size=(96, 64), workers=1, antialias=True)
    assert (options.width, options.height, options.rooms) == (96, 64, 2)


def test_sequences_default_to_the_presets(tmp_path):
    from simgen.api import build_options
    from simgen.cli import build_request, make_parser
    from simgen.config import load_preset

    def request(*flags):
        return build_request(make_parser().parse_args(["build", *flags]))[1]

    assert load_preset("synth").sequences == 6  # the paper's DATOR-synth has six
    assert request("--preset", "synth").sequences == 6
    assert request("--preset", "synth", "--sequences", "2").sequences == 2
    assert request().sequences == 2  # default.toml says nothing: the field's default
    assert build_options(load_preset("synth")).sequences == 6
    bad = tmp_path / "bad.toml"
    bad.write_text('sequences = 0\n')
    with pytest.raises(UserError, match="sequences"):
        load_preset(str(bad))


def test_default_workers_is_one_render_process_per_four_cpus_and_sequence(monkeypatch):
    import simgen.cli.build
    from simgen.cli import build_request, default_workers, make_parser

    assert [default_workers(2, cpus) for cpus in (1, 2, 3, 4, 7, 8, 64)] == [1, 1, 1, 1, 1, 2, 2]
    assert default_workers(6, 16) == 4 and default_workers(6, 1000) == 6
    assert default_workers(200, 1000) == 64  # the --workers limit
    monkeypatch.setattr(simgen.cli.build.os, "cpu_count", lambda: 12)
    _, options = build_request(make_parser().parse_args(["build", "--sequences", "2"]))
    assert options.workers == 2
    _, options = build_request(make_parser().parse_args(["build", "--sequences", "3"]))
    assert options.workers == 3
    _, options = build_request(make_parser().parse_args(["build", "--workers", "1"]))
    assert options.workers == 1


def test_the_command_exits_with_mains_code_and_the_heap_frozen(monkeypatch):
    import gc

    import simgen.cli

    monkeypatch.setattr(simgen.cli, "main", lambda argv=None: 3)
    try:
        with pytest.raises(SystemExit) as exc:
            simgen.cli.run()
        assert exc.value.code == 3
        assert gc.get_freeze_count() > 0
    finally:
        gc.unfreeze()


# A Ctrl-C (here raised by the process itself) that lands in Python code run from C through
# PyRun_String, as some extension modules' imports run code: CPython then marks the
# KeyboardInterrupt as unhandled although run() handles it, and would end by SIGINT, not 130.
INTERRUPT_IN_PYRUN = """
import ctypes, signal, sys
import simgen.cli
signal.signal(signal.SIGINT, signal.default_int_handler)  # also where the test runs SIGINT-ignored
def main(argv=None):
    run = ctypes.pythonapi.PyRun_String
    run.argtypes = [ctypes.c_char_p, ctypes.c_int, ctypes.py_object, ctypes.py_object]
    run.restype = ctypes.py_object
    run(b"import signal; signal.raise_signal(signal.SIGINT)", 257, {}, {})  # Py_file_input
    return 0
simgen.cli.main = main
simgen.cli.run()
"""


def test_a_ctrl_c_inside_c_run_python_code_still_exits_130(tmp_path):
    # run as `python -m`, as the `simgen` command is: `python -c` would exit through another path
    (tmp_path / "pyrun_interrupt.py").write_text(INTERRUPT_IN_PYRUN)
    proc = subprocess.run([sys.executable, "-m", "pyrun_interrupt"], capture_output=True,
                          text=True, timeout=120, cwd=tmp_path)
    assert (proc.returncode, proc.stderr) == (130, "simgen: interrupted\n")


def test_a_ctrl_c_while_a_command_imports_is_raised_once_the_import_ends(tmp_path, monkeypatch):
    """numpy's C extension turns a KeyboardInterrupt during its import into an ImportError; the
    command's import runs with SIGINT deferred, so the Ctrl-C comes after it, as itself."""
    from simgen.cli.registry import load_command

    (tmp_path / "swallowing_command.py").write_text(
        "import signal\n"
        "try:\n"
        "    signal.raise_signal(signal.SIGINT)\n"
        "    imported = True\n"
        "except BaseException:\n"
        "    raise ImportError('the import failed') from None\n"
        "from simgen.cli.registry import Command\n"
        "COMMAND = Command(help='h', add_arguments=lambda p: None, run=lambda a: 0)\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    # Python's own handler, as in a terminal (a background job's SIGINT is ignored)
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with pytest.raises(KeyboardInterrupt):
            load_command("swallowing_command:COMMAND")
    finally:
        signal.signal(signal.SIGINT, previous)
    assert sys.modules["swallowing_command"].imported


def test_build_defaults_are_build_options_defaults(tmp_path):
    """--seed, --fps and --size and the Python API's keywords take their defaults from
    simgen.config.BuildOptions: other defaults there move them all."""
    code = ("import dataclasses, inspect, simgen.config as config\n"
            "@dataclasses.dataclass(frozen=True)\n"
            "class Other(config.BuildOptions):\n"
            "    seed: int = 5\n    fps: int = 12\n    width: int = 320\n    height: int = 240\n"
            "config.BuildOptions = Other\n"
            "import simgen.api as api\n"
            "from simgen.cli import make_parser\n"
            "args = make_parser('build').parse_args(['build'])\n"
            "keywords = [inspect.signature(f).parameters for f in "
            "(api.build_options, api.generate_scene, api.build_dataset)]\n"
            "print(args.seed, args.fps, args.size, "
            "sorted({(k['seed'].default, k['fps'].default, k['size'].default) for k in keywords}))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "5 12 320x240 [(5, 12, (320, 240))]"


def test_build_help_lists_the_presets(capsys):
    from simgen.config import available_presets

    with pytest.raises(SystemExit):
        main(["build", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    presets = available_presets()
    assert len(presets) >= 2 and f"scenes/ ({', '.join(presets)})" in text


def test_build_request_sets_the_sensor_with_the_apis_with_sensor(monkeypatch):
    import simgen.api
    from simgen.cli import build_request, make_parser

    calls = []
    real = simgen.api.with_sensor

    def spy(preset, sensor):
        calls.append(sensor)
        return real(preset, sensor)

    monkeypatch.setattr(simgen.api, "with_sensor", spy)
    preset, _ = build_request(make_parser("build").parse_args(["build", "--sensor", "kinect_v1"]))
    assert calls == ["kinect_v1"] and preset.sensor.name == "kinect_v1"


def _toy_arguments(parser):
    parser.add_argument("--times", type=int, default=1)


def _run_toy(args):
    print("toy " * args.times)
    return 3


TOY_COMMAND = Command(help="a command registered by a package of its own",
                      add_arguments=_toy_arguments, run=_run_toy)


@pytest.fixture
def registered(monkeypatch):
    """Entry points of simgen.commands as the installed ones and `extra` ones: a package that
    registers a command, without installing one for the test."""
    import simgen.cli.registry as registry

    installed = list(registry.entry_points(group=registry.GROUP))

    def register(**extra):
        points = installed + [EntryPoint(name, value, registry.GROUP)
                              for name, value in extra.items()]
        monkeypatch.setattr(registry, "entry_points", lambda group: points)

    return register


def test_a_package_registers_a_command_with_an_entry_point(registered, capsys):
    registered(toy=f"{__name__}:TOY_COMMAND", gone="no_such_package.cli:COMMAND")
    assert main(["toy", "--times", "2"]) == 3
    assert capsys.readouterr().out == "toy toy \n"
    with pytest.raises(SystemExit):
        main(["--help"])
    out = capsys.readouterr().out
    assert "a command registered by a package of its own" in out
    assert "gone" not in out  # registered, but its package is not installed: left out


def test_a_command_registered_twice_is_one_line(registered, capsys):
    registered(build=f"{__name__}:TOY_COMMAND")
    assert main(["build", "--help"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "command 'build' is registered twice" in err[0], err


def test_a_registered_object_that_is_not_a_command_is_refused(registered, capsys):
    registered(odd=f"{__name__}:_run_toy")
    assert main(["odd"]) == 2
    assert "is not a simgen.cli.registry.Command" in capsys.readouterr().err


def test_an_argument_that_is_not_utf8_is_one_line_and_writes_nothing(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "simgen.cli", "build", "--out", b"caf\xe9"],
                          cwd=tmp_path, capture_output=True, text=True)
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "'caf\\udce9' is not UTF-8 text" in proc.stderr
    assert list(tmp_path.iterdir()) == []


def test_frames_that_cannot_fit_the_disk_are_refused_before_any_work(tmp_path, capsys):
    from simgen.cli import main

    out = tmp_path / "big"
    assert main(["build", "--size", "4096x4096", "--frames", "100000", "--sequences", "64",
                 "--rooms", "32", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "6400000 frames of 4096x4096 need at least" in err
    assert list(tmp_path.iterdir()) == []


def test_the_disk_estimate_is_frames_times_pixels_times_its_floor(tmp_path):
    import shutil
    from types import SimpleNamespace

    from simgen.cli.build import FRAME_BYTES_PER_PIXEL_FLOOR, check_disk_space

    free = shutil.disk_usage(tmp_path).free
    frames_that_fit = int(free / (100 * 100 * FRAME_BYTES_PER_PIXEL_FLOOR))
    fits = SimpleNamespace(frames=frames_that_fit // 8, sequences=2, width=100, height=100)
    check_disk_space(tmp_path / "new" / "out", fits, scenes=2)  # a folder not made yet: its parent
    too_many = SimpleNamespace(frames=frames_that_fit, sequences=2, width=100, height=100)
    with pytest.raises(UserError, match="need at least"):
        check_disk_space(tmp_path / "out", too_many)
    check_disk_space(tmp_path / "out", SimpleNamespace(frames=None, sequences=64, width=4096,
                                                       height=4096))  # a tour: known later
