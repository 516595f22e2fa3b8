"""`simgen build`: its flags, the build request they make (preset and checked BuildOptions), and
the run (one scene, or a corpus with --scenes). The defaults of --seed, --fps and --size are
BuildOptions' (simgen.config, through simgen.api), the bounds simgen.limits'."""

from __future__ import annotations

import argparse
import os
from dataclasses import replace
from pathlib import Path

from simgen.api import DEFAULT_FPS, DEFAULT_SEED, DEFAULT_SIZE
from simgen.cli.common import bounded_int, integer
from simgen.cli.registry import Command
from simgen.errors import UserError
from simgen.limits import BUILD_LIMITS

CPUS_PER_RENDER_PROCESS = 4


def limited_int(option: str):
    """An argparse type: an integer within BUILD_LIMITS[option], checked as the flag is read."""
    return bounded_int(*BUILD_LIMITS[option], name=option)


def _limits(option: str) -> str:
    lo, hi = BUILD_LIMITS[option]
    return f"{lo} to {hi}"


def _scene_count(text: str) -> int:
    from simgen.pipeline.corpus import MAX_SCENES

    return bounded_int(1, MAX_SCENES, name="scenes")(text)


def _size_help() -> str:
    (w_lo, w_hi), (h_lo, h_hi) = BUILD_LIMITS["width"], BUILD_LIMITS["height"]
    width, height = DEFAULT_SIZE
    return (f"image size WIDTHxHEIGHT, {w_lo}x{h_lo} to {w_hi}x{h_hi} "
            f"(default {width}x{height})")


def _optional_stream_help() -> str:
    from simgen.render.streams import get_stream, optional_streams

    return "; ".join(f"{name} ({get_stream(name).help})" for name in optional_streams())


def add_build_arguments(p: argparse.ArgumentParser) -> None:
    """Every flag of `simgen build`."""
    from simgen.config import available_presets
    from simgen.pipeline.executors import executor_names
    from simgen.render.streams import optional_streams
    from simgen.sensors import list_sensors, sensor_help

    p.add_argument("--rooms", type=integer, default=None,
                   help=f"number of rooms, {_limits('rooms')} (default: the preset's)")
    p.add_argument("--seed", type=limited_int("seed"), default=DEFAULT_SEED,
                   help=f"random seed, {_limits('seed')} (default {DEFAULT_SEED})")
    p.add_argument("--out", type=Path, default=Path("out"), help="output folder (default out/)")
    p.add_argument("--preset", default="default",
                   help=f"preset name in scenes/ ({', '.join(available_presets())}) or a path to "
                        "a .toml file (default: default)")
    p.add_argument("--sequences", type=limited_int("sequences"), default=None,
                   help=f"posed RGB-D sequences per scene, {_limits('sequences')} (default: the "
                        "preset's, 2 unless it says otherwise)")
    p.add_argument("--frames", type=limited_int("frames"), default=None,
                   help=f"stop each sequence after N saved frames, {_limits('frames')} "
                        "(default: the whole tour)")
    p.add_argument("--fps", type=limited_int("fps"), default=DEFAULT_FPS,
                   help=f"sensor clock in frames per second, {_limits('fps')} "
                        f"(default {DEFAULT_FPS})")
    p.add_argument("--stride", type=limited_int("stride"), default=None,
                   help=f"save every K-th sensor frame, {_limits('stride')} "
                        "(default: the preset's trajectory.stride)")
    p.add_argument("--size", default="{}x{}".format(*DEFAULT_SIZE), help=_size_help())
    p.add_argument("--workers", type=limited_int("workers"), default=None,
                   help=f"processes rendering sequences in parallel, {_limits('workers')} "
                        "(default: one per 4 CPUs, at most one per sequence)")
    p.add_argument("--sensor", choices=list_sensors(), default=None, metavar="NAME",
                   help=f"camera sensor model: {sensor_help()} (default: the preset's [sensor], "
                        "ideal unless it says otherwise)")
    p.add_argument("--streams", nargs="+", choices=optional_streams(), default=[], metavar="NAME",
                   help=f"optional per-frame outputs beside rgb, depth and instance, each a folder "
                        f"of every sequence (of every scene with --scenes): {_optional_stream_help()} "
                        "(default: none)")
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
    p.add_argument("--scenes", type=_scene_count, default=None, metavar="N",
                   help="build a corpus: N scenes, seeds --seed .. --seed+N-1, in OUT/scene_0000/ "
                        "... with OUT/manifest.jsonl; --resume finishes one (docs/scale.md)")
    p.add_argument("--executor", choices=executor_names(), default=None,
                   help="where a corpus's scenes are built: local (a process pool, the default) or "
                        "ray (one Ray task per scene; pip install -e .[ray])")
    p.add_argument("--ray-address", default=None, metavar="ADDRESS",
                   help="with --executor ray: join this Ray cluster ('auto': the one this machine "
                        "belongs to; default: a Ray of this machine's CPUs)")


def default_workers(sequences: int, cpus: int) -> int:
    """--workers when not given: one render process per CPUS_PER_RENDER_PROCESS CPUs, at least
    one, at most one per sequence. A process already spreads each frame over every core
    (llvmpipe's rasteriser threads, beside its two writer threads), so on a few CPUs a second
    one only adds its start-up and renderer set-up."""
    return max(1, min(sequences, cpus // CPUS_PER_RENDER_PROCESS, BUILD_LIMITS["workers"][1]))


def _with_looks(preset, args: argparse.Namespace):
    """`preset` with the --textures / --shadows choices that were given."""
    looks = {name: getattr(args, name, None) for name in ("textures", "shadows")}
    looks = {name: value for name, value in looks.items() if value is not None}
    return replace(preset, materials=replace(preset.materials, **looks)) if looks else preset


def _with_assets(preset, args: argparse.Namespace):
    """`preset` with --assets (or its own assets key) loaded and checked now, so that a bad
    manifest or mesh writes nothing."""
    assets = getattr(args, "assets", None) or preset.assets
    if assets is None:
        return preset
    from simgen.catalog.assets import use_assets

    return replace(preset, assets=str(use_assets(assets).folder))


def build_request(args: argparse.Namespace):
    """The preset and the checked BuildOptions the build flags ask for; UserError when a flag
    is out of range. Nothing is generated or written."""
    from simgen.api import build_options, with_sensor
    from simgen.config import load_preset, parse_size

    width, height = parse_size(args.size)
    preset = load_preset(args.preset)
    sequences = preset.sequences if args.sequences is None else args.sequences
    workers = args.workers or default_workers(sequences, os.cpu_count() or 1)
    # The Python API's constructor: one place turns build keywords into checked BuildOptions.
    options = build_options(preset, seed=args.seed, rooms=args.rooms, sequences=sequences,
                            frames=args.frames, fps=args.fps, stride=args.stride,
                            size=(width, height), workers=workers, antialias=args.antialias)
    preset = with_sensor(preset, getattr(args, "sensor", None))
    return _with_assets(_with_looks(preset, args), args), options


# Bytes a frame's colour, depth and id PNGs take per pixel, at the least: a default textured build
# writes about 0.87, flat colours less; the estimate errs low so that only a build that cannot fit
# is refused.
FRAME_BYTES_PER_PIXEL_FLOOR = 0.3


def _existing_ancestor(path: Path) -> Path:
    path = path.absolute()
    while not path.exists() and path != path.parent:
        path = path.parent
    return path


def check_disk_space(out: Path, options, scenes: int = 1) -> None:
    """UserError before any work when the frames asked for (--frames, per sequence and scene)
    cannot fit in the free space under `out`, at FRAME_BYTES_PER_PIXEL_FLOOR. Without --frames a
    sequence is one tour, whose length is known only once the scene is generated."""
    import shutil

    from simgen.io.staging import check_out_location

    if options.frames is None:
        return
    check_out_location(out)  # a folder that cannot be written is named as such first
    frames = scenes * options.sequences * options.frames
    need = frames * options.width * options.height * FRAME_BYTES_PER_PIXEL_FLOOR
    where = _existing_ancestor(out)
    free = shutil.disk_usage(where).free
    if need > free:
        raise UserError(f"{frames} frames of {options.width}x{options.height} need at least "
                        f"{need / 1e9:.1f} GB and {where} has {free / 1e9:.1f} GB free: ask for "
                        "fewer --frames, --sequences or --scenes, a smaller --size, or another --out")


def run_build(args: argparse.Namespace) -> int:
    """`simgen build`: one scene in --out, or a corpus of --scenes N."""
    scenes = getattr(args, "scenes", None)
    if scenes is None and (getattr(args, "executor", None) or getattr(args, "ray_address", None)):
        raise UserError("--executor and --ray-address build corpora: add --scenes N")
    preset, options = build_request(args)
    check_disk_space(args.out, options, scenes or 1)
    if scenes is not None:
        from simgen.pipeline.corpus import build_corpus

        build_corpus(preset, options, args.out, scenes, executor=args.executor or "local",
                     ray_address=args.ray_address, resume=args.resume, overwrite=args.overwrite,
                     progress=not args.quiet, streams=tuple(args.streams))
        return 0
    from simgen.pipeline.build import build

    build(preset, options, args.out, resume=args.resume, overwrite=args.overwrite,
          progress=not args.quiet, streams=tuple(args.streams))
    return 0


COMMAND = Command(
    help="generate a scene and render its RGB-D sequences",
    description="Generate a multi-room scene with repeated furniture and render posed RGB-D "
                "sequences (TUM layout) with instance masks.",
    add_arguments=add_build_arguments,
    run=run_build,
)
