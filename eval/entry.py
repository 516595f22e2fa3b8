"""The tail every `main()` of a script shares: bad input is one line on stderr and its exit code.

    return report_user_errors("reid_ties", lambda: run(args))
"""

from __future__ import annotations

import sys
from collections.abc import Callable

from simgen.errors import UserError


def report_user_errors(prog: str, body: Callable[[], int | None]) -> int:
    """Run `body` with the exit codes of `simgen`: a UserError becomes `PROG: error: MESSAGE` on
    stderr and its exit code (2), a disk or permission problem (OSError) one line naming the path
    and 2, Ctrl-C `PROG: interrupted` and 130."""
    from simgen.cli import describe_os_error

    try:
        return int(body() or 0)
    except UserError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
    except OSError as exc:
        print(f"{prog}: error: {describe_os_error(exc)}", file=sys.stderr)
        return 2
