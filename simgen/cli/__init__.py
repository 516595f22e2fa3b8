"""The `simgen` command: build, reid, train, localize, bench, export, view, stats.

Heavy modules (GL, pybullet, torch, open3d) are imported only by the subcommand that runs, so
`simgen --help` is instant and works without a GL stack. Exit codes: 0 done, 1 a regression
(`simgen bench`) or an internal error, 2 bad input or a disk problem (one line on stderr naming the
flag, file or path), 130 interrupted.
"""

from __future__ import annotations

import argparse
import gc
import os
import sys
from pathlib import Path

from simgen.errors import UserError
from simgen.limits import BUILD_LIMITS


class OneLineParser(argparse.ArgumentParser):
    """argparse, but a usage error is one line naming the problem (exit 2)."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message}\n")


def _int(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"invalid integer {text!r}") from None


def _bounded_int(option: str):
    """An argparse type: an integer within BUILD_LIMITS[option], checked as the flag is read."""
    lo, hi = BUILD_LIMITS[option]

    def parse(text: str) -> int:
        value = _int(text)
        if not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"{value} is outside {lo}..{hi}")
        return value

    parse.__name__ = option  # argparse names the type in some messages
    return parse


def _scene_count(text: str) -> int:
    from simgen.pipeline.corpus import MAX_SCENES

    value = _int(text)
    if not 1 <= value <= MAX_SCENES:
        raise argparse.ArgumentTypeError(f"{value} is outside 1..{MAX_SCENES}")
    return value


def _limits(option: str) -> str:
    lo, hi = BUILD_LIMITS[option]
    return f"{lo} to {hi}"


def add_build_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--rooms", type=_int, default=None,
                   help=f"number of rooms, {_limits('rooms')} (default: the preset's)")
    p.add_argument("--seed", type=_bounded_int("seed"), default=0,
                   help=f"random seed, {_limits('seed')} (default 0)")
    p.add_argument("--out", type=Path, default=Path("out"), help="output folder (default out/)")
    p.add_argument("--preset", default="default",
                   help="preset name in scenes/ or a path to a .toml file (default: default)")
    p.add_argument("--sequences", type=_bounded_int("sequences"), default=None,
                   help=f"posed RGB-D sequences per scene, {_limits('sequences')} (default: the "
                        "preset's, 2 unless it says otherwise)")
    p.add_argument("--frames", type=_bounded_int("frames"), default=None,
                   help=f"stop each sequence after N saved frames, {_limits('frames')} "
                        "(default: the whole tour)")
    p.add_argument("--fps", type=_bounded_int("fps"), default=30,
                   help=f"sensor clock in frames per second, {_limits('fps')} (default 30, TUM's)")
    p.add_argument("--stride", type=_bounded_int("stride"), default=None,
                   help=f"save every K-th sensor frame, {_limits('stride')} "
                        "(default: the preset's trajectory.stride)")
    p.add_argument("--size", default="640x480",
                   help="image size WIDTHxHEIGHT, 64x48 to 4096x4096 (default 640x480)")
    p.add_argument("--workers", type=_bounded_int("workers"), default=None,
                   help=f"processes rendering sequences in parallel, {_limits('workers')} "
                        "(default: one per 4 CPUs, at most one per sequence)")
    from simgen.sensors import list_sensors, sensor_help

    p.add_argument("--sensor", choices=list_sensors(), default=None, metavar="NAME",
                   help=f"camera sensor model: {sensor_help()} (default: the preset's [sensor], "
                        "ideal unless it says otherwise)")
    p.add_argument("--antialias", action="store_true",
                   help="4x MSAA on the colour images (smoother edges, about 40%% slower)")
    p.add_argument("--textures", action=argparse.BooleanOptionalAction, default=None,
                   help="procedural textures with wear on every surface, or flat colours "
                        "(default: the preset's [materials] textures; docs/materials.md)")
    p.add_argument("--shadows", action=argparse.BooleanOptionalAction, default=None,
                   help="shadows from the ceiling lights (default: the preset's [materials] "
                        "shadows)")
    p.add_argument("--assets", type=Path, default=None, metavar="DIR",
                   help="folder of your own meshes with an assets.toml manifest, joining the "
                        "catalog (default: the preset's assets key, if any; docs/assets.md)")
    p.add_argument("--resume", action="store_true", help="finish an interrupted build")
    p.add_argument("--overwrite", action="store_true",
                   help="replace an existing output folder that simgen built (only once the new "
                        "one is complete; any other folder is refused)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    from simgen.pipeline.executors import executor_names

    p.add_argument("--scenes", type=_scene_count, default=None, metavar="N",
                   help="build a corpus: N scenes, seeds --seed .. --seed+N-1, in OUT/scene_0000/ "
                        "... with OUT/manifest.jsonl; --resume finishes one (docs/scale.md)")
    p.add_argument("--executor", choices=executor_names(), default=None,
                   help="where a corpus's scenes are built: local (a process pool, the default) or "
                        "ray (one Ray task per scene; pip install -e .[ray])")
    p.add_argument("--ray-address", default=None, metavar="ADDRESS",
                   help="with --executor ray: join this Ray cluster ('auto': the one this machine "
                        "belongs to; default: a Ray of this machine's CPUs)")


CPUS_PER_RENDER_PROCESS = 4


def default_workers(sequences: int, cpus: int) -> int:
    """--workers when not given: one render process per CPUS_PER_RENDER_PROCESS CPUs, at least
    one, at most one per sequence. A process already spreads each frame over every core
    (llvmpipe's rasteriser threads, beside its two writer threads), so on 2 CPUs a second one
    only adds its start-up and renderer set-up: one process built the default scene faster in
    4 of 4 interleaved pairs, and a 2-scene corpus 10-22% faster as two 1-process scenes."""
    return max(1, min(sequences, cpus // CPUS_PER_RENDER_PROCESS, BUILD_LIMITS["workers"][1]))


def build_request(args: argparse.Namespace):
    """The preset and the checked BuildOptions the build flags ask for; UserError when a flag
    is out of range. Nothing is generated or written."""
    from simgen.api import build_options
    from simgen.config import load_preset, parse_size

    width, height = parse_size(args.size)
    preset = load_preset(args.preset)
    sequences = preset.sequences if args.sequences is None else args.sequences
    workers = args.workers or default_workers(sequences, os.cpu_count() or 1)
    # The Python API's constructor: one place turns build keywords into checked BuildOptions.
    options = build_options(preset, seed=args.seed, rooms=args.rooms, sequences=sequences,
                            frames=args.frames, fps=args.fps, stride=args.stride,
                            size=(width, height), workers=workers, antialias=args.antialias)
    sensor = getattr(args, "sensor", None)
    if sensor is not None and sensor != preset.sensor.name:  # the preset's own keeps its overrides
        from dataclasses import replace

        from simgen.config import SensorConfig

        preset = replace(preset, sensor=SensorConfig(name=sensor))
    looks = {name: getattr(args, name, None) for name in ("textures", "shadows")}
    looks = {name: value for name, value in looks.items() if value is not None}
    if looks:
        from dataclasses import replace

        preset = replace(preset, materials=replace(preset.materials, **looks))
    assets = getattr(args, "assets", None) or preset.assets
    if assets is not None:  # loaded and checked now: a bad manifest or mesh writes nothing
        from dataclasses import replace

        from simgen.catalog.assets import use_assets

        preset = replace(preset, assets=str(use_assets(assets).folder))
    return preset, options


def run_build(args: argparse.Namespace) -> int:
    from simgen.pipeline.build import build

    scenes = getattr(args, "scenes", None)
    if scenes is None and (getattr(args, "executor", None) or getattr(args, "ray_address", None)):
        raise UserError("--executor and --ray-address build corpora: add --scenes N")
    preset, options = build_request(args)
    if scenes is not None:
        from simgen.pipeline.corpus import build_corpus

        build_corpus(preset, options, args.out, scenes, executor=args.executor or "local",
                     ray_address=args.ray_address, resume=args.resume, overwrite=args.overwrite,
                     progress=not args.quiet)
        return 0
    build(preset, options, args.out, resume=args.resume, overwrite=args.overwrite,
          progress=not args.quiet)
    return 0


def _optional_command(sub, name: str, help_text: str, module: str, add: str, run: str) -> None:
    """Register a subcommand implemented in another module, if that module is present."""
    import importlib

    try:
        mod = importlib.import_module(module)
    except ModuleNotFoundError as exc:
        if exc.name != module:
            raise
        return
    p = sub.add_parser(name, help=help_text, description=help_text)
    getattr(mod, add)(p)
    p.set_defaults(func=getattr(mod, run))


# The subcommands implemented in other modules: (name, help, module, add-arguments, run)
COMMANDS = (
    ("reid", "export a ReID set (Market-1501 layout) from built scenes",
     "simgen.export.reid", "add_reid_arguments", "run_reid"),
    ("train", "train DATOR on a ReID set", "dator.cli", "add_train_arguments", "run_train"),
    ("localize", "object-map global localization benchmark on a scene",
     "eval.localize_cmd", "add_localize_arguments", "run_localize"),
    ("bench", "regression suites (localization, ReID)", "eval.regression", "add_bench_arguments",
     "run_bench"),
    ("export", "export a built scene to other tools' formats (COCO)", "simgen.export.coco",
     "add_export_arguments", "run_export"),
    ("view", "write a rerun recording (.rrd) of a built scene", "simgen.export.viewer",
     "add_view_arguments", "run_view"),
    ("stats", "dataset statistics of built scenes or corpora (Table 1)", "simgen.io.stats",
     "add_stats_arguments", "run_stats"),
)


def make_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The parser of every command, or, given a `command` to run, of build and that one only:
    the other commands' modules are not imported (a tenth of a second of start-up)."""
    from simgen import __version__

    parser = OneLineParser(prog="simgen", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"simgen {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=OneLineParser)
    b = sub.add_parser("build", help="generate a scene and render its RGB-D sequences",
                       description="Generate a multi-room scene with repeated furniture and "
                                   "render posed RGB-D sequences (TUM layout) with instance masks.")
    add_build_arguments(b)
    b.set_defaults(func=run_build)
    known = command == "build" or any(c[0] == command for c in COMMANDS)
    for name, help_text, module, add, run_name in COMMANDS:
        if known and name != command:
            continue
        _optional_command(sub, name, help_text, module, add, run_name)
    # The first line lists every command registered above, so a new one cannot be left out.
    parser.description = f"The `simgen` command: {', '.join(sub.choices)}."
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = make_parser(argv[0] if argv else None)
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except UserError as exc:
        print(f"simgen {args.command}: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print(f"simgen {args.command}: interrupted", file=sys.stderr)
        return 130
    except OSError as exc:  # a disk or permission problem, not a bug: one line naming the path
        print(f"simgen {args.command}: error: {describe_os_error(exc)}", file=sys.stderr)
        return 2


def describe_os_error(exc: OSError) -> str:
    reason = exc.strerror or str(exc) or type(exc).__name__
    paths = [p for p in (exc.filename, exc.filename2) if p is not None]
    return f"{reason}: {' -> '.join(map(str, paths))}" if paths else reason


def run() -> None:
    """The `simgen` command: main(), then exit_now with its code."""
    exit_now(main())


def exit_now(code: int) -> None:
    """Exit with `code`, the heap frozen first (gc.freeze) so that the interpreter's last
    collections skip it: after a build they walked its scene, meshes and geometries for about
    0.4 s, frozen 0.05 s. Objects still referenced are freed as before, atexit handlers run and
    the standard streams are flushed; every file of ours is closed by then."""
    gc.freeze()
    sys.exit(code)


if __name__ == "__main__":
    run()
