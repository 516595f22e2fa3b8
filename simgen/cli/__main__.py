"""`python -m simgen.cli`: the `simgen` command."""

from simgen.cli import run

run()
