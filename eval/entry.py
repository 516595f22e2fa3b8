"""The tail every `main()` of a script shares: bad input is one line on stderr and its exit code.

    return report_user_errors("reid_ties", lambda: run(args))
"""

from __future__ import annotations

import sys
from collections.abc import Callable

from simgen.errors import UserError


def report_user_errors(prog: str, body: Callable[[], int | None]) -> int:
    """Run `body`; a UserError becomes `PROG: error: MESSAGE` on stderr and its exit code (2)."""
    try:
        return int(body() or 0)
    except UserError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return exc.exit_code
