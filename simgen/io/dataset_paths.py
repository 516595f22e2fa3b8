"""The path policy of a built scene folder, for every command that reads one: a sequence folder
or a frame file is read only where it really lies inside the dataset folder, links followed.

A link that stays inside (one frame file aliasing another, `seq_01` naming `seq_00`) is read
like the file it names; a link that leads out of the dataset (a `seq_00` borrowed from another
build, a frame linked to /dev/zero) is refused with one line naming the path, before it is read.
"""

from __future__ import annotations

import os
from pathlib import Path

from simgen.errors import UserError


def inside_dataset(path: Path, root: Path, what: str = "frame file") -> Path:
    """`path` with its links resolved, or a UserError naming it (a `what`) when that lies
    outside the dataset folder `root` (itself resolved too)."""
    real = Path(os.path.realpath(path))
    if not real.is_relative_to(os.path.realpath(root)):
        raise UserError(f"{what} links outside the dataset {root} (to {real}): {path}")
    return real
