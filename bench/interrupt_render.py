"""A Ctrl-C at a random moment of rendering: what simgen's SIGINT handler (simgen.cli.sigint)
makes of it, beside Python's own, in one run.

    python -m bench.interrupt_render [--tries 300] [--seed 0] [--out DIR]

Each try builds a small pyrender scene from trimesh boxes (pyrender computes their vertex
normals with trimesh) and renders it offscreen in a loop, with a timer that fires once at a
random moment in the first 20 ms. The timer's signal goes to the handler under test; each try
ends as a KeyboardInterrupt (what a Ctrl-C must be), another exception (ctypes'
ArgumentError when the interrupt landed in PyOpenGL's conversion of a GL call's arguments),
or no exception at all (the interrupt was swallowed: trimesh catches BaseException around its
vertex-normal sums and logs it). Writes OUT/interrupt_render.md and .json.
"""

from __future__ import annotations

import argparse
import logging
import os
import random
import signal
import sys
from collections import Counter

from bench import common
from simgen.errors import UserError

HANDLERS = ("python", "simgen")
FIRST_S, LAST_S = 0.0005, 0.02  # the timer fires this long into a try
MESHES, RENDERS = 20, 50  # a try's work: far longer than LAST_S
MAX_TRIES = 100_000


class _CountRecords(logging.Handler):
    def __init__(self):
        super().__init__()
        self.count = 0

    def emit(self, record):
        self.count += 1


def python_handler(signum, frame):
    """What Python's own SIGINT handler does: raise at once, wherever the main thread is."""
    raise KeyboardInterrupt


def _scene():
    """MESHES trimesh boxes made pyrender meshes, and a camera."""
    import numpy as np
    import pyrender
    import trimesh

    scene = pyrender.Scene()
    for _ in range(MESHES):
        scene.add(pyrender.Mesh.from_trimesh(trimesh.creation.box(extents=(1, 1, 1))),
                  pose=np.eye(4))
    scene.add(pyrender.PerspectiveCamera(yfov=1.0), pose=np.eye(4))
    return scene


def one_try(renderer, delay: float) -> str:
    signal.setitimer(signal.ITIMER_REAL, delay)
    try:
        scene = _scene()
        for _ in range(RENDERS):
            renderer.render(scene)
        return "swallowed (no exception)"
    except KeyboardInterrupt:
        return "KeyboardInterrupt"
    except Exception as exc:  # what the interrupt turned into
        return type(exc).__name__
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)


def measure(handler_name: str, tries: int, seed: int) -> dict:
    import pyrender

    from simgen.cli.sigint import handle_sigint

    handler = handle_sigint if handler_name == "simgen" else python_handler
    previous = {s: signal.getsignal(s) for s in (signal.SIGALRM, signal.SIGINT)}
    for s in previous:
        signal.signal(s, handler)
    logged = _CountRecords()
    logging.getLogger("trimesh").addHandler(logged)
    renderer = pyrender.OffscreenRenderer(160, 120)
    # Rendered once before any timer: pyrender makes its framebuffer and shader programs at the
    # first render, and an interrupt in the middle of that would leave the renderer itself torn
    # (what a try measures is the scene's work, not the renderer's set-up).
    renderer.render(_scene())
    rng = random.Random(seed)
    try:
        outcomes = Counter(one_try(renderer, rng.uniform(FIRST_S, LAST_S)) for _ in range(tries))
    finally:
        logging.getLogger("trimesh").removeHandler(logged)
        for s, h in previous.items():
            signal.signal(s, h)
        renderer.delete()
    return {"handler": handler_name, "tries": tries, "outcomes": dict(outcomes),
            "trimesh_log_records": logged.count}


def report_lines(runs: list[dict], seed: int, command: str) -> list[str]:
    kinds = sorted({k for r in runs for k in r["outcomes"]})
    lines = ["# A Ctrl-C at a random moment of rendering", "",
             f"{runs[0]['tries']} tries per handler, timer seed {seed}, fired "
             f"{FIRST_S * 1000:g}-{LAST_S * 1000:g} ms into a try of {MESHES} trimesh boxes "
             f"made pyrender meshes and {RENDERS} offscreen renders (160x120). "
             f"{os.cpu_count()} CPU cores, load {common.load_averages()}.", "",
             "| handler | " + " | ".join(kinds) + " | trimesh log records |",
             "|---|" + "---:|" * (len(kinds) + 1)]
    for r in runs:
        cells = " | ".join(str(r["outcomes"].get(k, 0)) for k in kinds)
        lines.append(f"| {r['handler']} | {cells} | {r['trimesh_log_records']} |")
    lines += ["", "Every try should end as a KeyboardInterrupt: anything else is a Ctrl-C that "
              "became a traceback (another exception) or was lost (swallowed).", "",
              "    " + command]
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tries", type=int, default=300)
    ap.add_argument("--seed", type=int, default=0)
    common.results_flag(ap)
    args = ap.parse_args(argv)

    def run() -> int:
        if not 1 <= args.tries <= MAX_TRIES:
            raise UserError(f"--tries: {args.tries} is outside 1..{MAX_TRIES}")
        os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
        runs = [measure(name, args.tries, args.seed) for name in HANDLERS]
        command = common.command_line("interrupt_render", argv)
        doc = {"command": command, "runs": runs, "seed": args.seed,
               "machine": common.machine(), "commit": common.commit()}
        common.write_report(args.out, "interrupt_render", doc,
                            report_lines(runs, args.seed, command))
        return 0

    return common.run_main("bench/interrupt_render.py", run)


if __name__ == "__main__":
    sys.exit(main())
