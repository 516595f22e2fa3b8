"""PNG encoding benchmark: the frame writer's encoder (rows Up-filtered in numpy, deflated by
libdeflate at level 1 for colour and depth and by zlib-ng at level 2 for instance ids) against
libdeflate and zlib-ng alone, ISA-L's level 1 (the frame writer before; where the isal package is
installed), zlib's level 1 (before ISA-L) and OpenCV's libpng at its fastest level, on the colour,
depth and instance images of rendered frames of the default 4-room scene. Per encoder and
stream: milliseconds per image and KiB per file, and every file checked to decode to the frame's
pixels. Writes OUT/encode.{json,md} (--out, default out/bench_results; --out bench/results for
the tracked figures).

    python -m bench.encode [--frames 40] [--size 640x480] [--rounds 3] [--out DIR]
"""

from __future__ import annotations

import argparse
import sys
import time
import zlib
from collections.abc import Callable

import numpy as np

from bench import common
from simgen import api
from simgen.config import parse_size
from simgen.errors import UserError
from simgen.io.dataset import STREAM_DEFLATE, encode_depth, encode_png
from simgen.pipeline.build import make_renderer
from simgen.pipeline.light import frame_lighting


def zlib_png(image: np.ndarray, level: int = 1, strategy: int = zlib.Z_DEFAULT_STRATEGY) -> bytes:
    """The encoder simgen used before ISA-L: the same Up-filtered rows, deflated by zlib."""
    def deflate(raw: np.ndarray) -> bytes:
        stream = zlib.compressobj(level, zlib.DEFLATED, 15, 9, strategy)
        return stream.compress(raw) + stream.flush()

    return encode_png(image, deflate=deflate)


def opencv_png(image: np.ndarray) -> bytes:
    import cv2

    bgr = image[..., ::-1] if image.ndim == 3 else image
    ok, data = cv2.imencode(".png", bgr, [cv2.IMWRITE_PNG_COMPRESSION, 1])
    assert ok
    return data.tobytes()


def libdeflate_png(image: np.ndarray, level: int) -> bytes:
    import deflate

    return encode_png(image, lambda raw: deflate.zlib_compress(raw, level))


def zlib_ng_png(image: np.ndarray, level: int) -> bytes:
    from zlib_ng import zlib_ng

    return encode_png(image, lambda raw: zlib_ng.compress(raw, level))


def isal_png(image: np.ndarray, level: int = 1) -> bytes:
    from isal import isal_zlib

    return encode_png(image, lambda raw: isal_zlib.compress(raw, level))


def isal_installed() -> bool:
    import importlib.util

    return importlib.util.find_spec("isal") is not None


ENCODERS: dict[str, tuple[str, Callable[[np.ndarray, str], bytes]]] = {
    "simgen": ("simgen: Up filter + libdeflate level 1 (colour, depth), zlib-ng level 2 "
               "(instance)", lambda im, s: encode_png(im, STREAM_DEFLATE[s])),
    "libdeflate_1": ("Up filter + libdeflate level 1", lambda im, s: libdeflate_png(im, 1)),
    "libdeflate_2": ("Up filter + libdeflate level 2", lambda im, s: libdeflate_png(im, 2)),
    "zlib_ng_1": ("Up filter + zlib-ng level 1", lambda im, s: zlib_ng_png(im, 1)),
    "zlib_ng_2": ("Up filter + zlib-ng level 2", lambda im, s: zlib_ng_png(im, 2)),
    **({"isal_1": ("before: Up filter + ISA-L level 1 (bytes not a function of the pixels)",
                   lambda im, s: isal_png(im))} if isal_installed() else {}),
    "zlib_1": ("before ISA-L: Up filter + zlib level 1 (run-length for colour)",
               lambda im, s: zlib_png(im, 1, zlib.Z_RLE if s == "rgb" else zlib.Z_DEFAULT_STRATEGY)),
    "opencv_1": ("OpenCV libpng, compression 1", lambda im, s: opencv_png(im)),
}


def render_frames(n: int, size: tuple[int, int]) -> list[dict[str, np.ndarray]]:
    g = api.generate_scene("default", rooms=4, seed=0, sequences=1, frames=n, size=size)
    gen, renderer = g.generated, make_renderer(g.data, g.camera)
    profile, poses = gen.sequences[0]["_profile"], gen.poses[0]
    frames = []
    for i, pose in enumerate(poses):
        f = renderer.render(pose, frame_lighting(profile, gen.lights, i, len(poses)))
        frames.append({"rgb": f.rgb, "depth": encode_depth(f.depth), "instance": f.instance})
    renderer.close()
    return frames


def decodes_to(data: bytes, image: np.ndarray) -> bool:
    import cv2

    back = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    return np.array_equal(back[..., ::-1] if image.ndim == 3 else back, image)


def measure(frames: list[dict], rounds: int = 3) -> dict:
    out = {}
    for key, (_, encode) in ENCODERS.items():
        per = {}
        for stream in ("rgb", "depth", "instance"):
            images = [f[stream] for f in frames]
            best = np.inf
            for _ in range(rounds):  # interleaved with nothing: the best round, the least noise
                t = time.perf_counter()
                files = [encode(im, stream) for im in images]
                best = min(best, time.perf_counter() - t)
            per[stream] = {"ms": 1000 * best / len(images),
                           "kib": sum(map(len, files)) / len(files) / 1024,
                           "lossless": all(decodes_to(d, im) for d, im in zip(files, images,
                                                                              strict=True))}
        per["frame_ms"] = sum(per[s]["ms"] for s in ("rgb", "depth", "instance"))
        per["frame_kib"] = sum(per[s]["kib"] for s in ("rgb", "depth", "instance"))
        out[key] = per
    return out


def report(results: dict) -> list[str]:
    enc = results["encoders"]
    base = enc["simgen"]["frame_ms"]
    lines = [f"Run: `{common.command_line('encode', ['--frames', str(results['frames'])])}` at "
             f"{results['commit']} ({results['date']}).", "",
             "| encoder | colour ms | depth ms | instance ms | frame ms | frame KiB | "
             "CPU time / simgen's | lossless |", "|---|---:|---:|---:|---:|---:|---:|---|"]
    for key, r in enc.items():
        lines.append(f"| {ENCODERS[key][0]} | {r['rgb']['ms']:.2f} | {r['depth']['ms']:.2f} | "
                     f"{r['instance']['ms']:.2f} | {r['frame_ms']:.2f} | {r['frame_kib']:.0f} | "
                     f"{r['frame_ms'] / base:.2f} | "
                     f"{all(r[s]['lossless'] for s in ('rgb', 'depth', 'instance'))} |")
    m = results["machine"]
    w, h = results["size"]
    lines.append(f"\n{results['frames']} frames of the default 4-room scene at {w}x{h} (colour "
                 "RGB8, depth 16-bit TUM, instance ids 16-bit), each encoder timed over all "
                 f"of them, best of {results['rounds']} rounds, one thread; {m['cpus']} CPUs, "
                 f"1-min load average {m['load_average_1min_before']:.1f} before and "
                 f"{m['load_average_1min_after']:.1f} after. Lossless: every file decodes "
                 "(OpenCV) to the frame's pixels."
                 + ("" if "isal_1" in enc else " ISA-L's row is missing: the isal package is "
                    "not installed."))
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--size", default="640x480")
    ap.add_argument("--rounds", type=int, default=3)
    common.results_flag(ap)
    args = ap.parse_args(argv)
    return common.run_main("bench/encode.py", lambda: run(args))


def run(args: argparse.Namespace) -> int:
    """The comparison; bad flags are a UserError before any work."""
    if not 1 <= args.rounds <= 100:
        raise UserError(f"--rounds: {args.rounds} is outside 1..100")
    size = parse_size(args.size)
    frames = render_frames(args.frames, size)
    results = {"machine": common.machine(load_average_1min_before=common.load_1min()),
               "frames": len(frames), "size": list(size), "rounds": args.rounds,
               "commit": common.commit(), "date": common.utc_now()}
    results["encoders"] = measure(frames, args.rounds)
    results["machine"]["load_average_1min_after"] = common.load_1min()
    common.write_report(args.out, "encode", results, report(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
