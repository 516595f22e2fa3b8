"""The benchmark scripts: each measures one thing and writes its figures as NAME.md and NAME.json.

Run one from the repository root as a module:

    python -m bench.render --frames 40
    python -m bench.render --out bench/results     # update the tracked figures the docs quote

Their results go to out/bench_results/ unless --out says otherwise (bench.common.RESULTS). bench is
the top layer: it may import simgen, dator and eval; nothing imports bench.
"""

import os

# Every script that renders does so headless; OpenGL reads this when it is first imported.
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
