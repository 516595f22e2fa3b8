"""The `simgen` commands of the eval layer, registered in pyproject.toml's entry-point group
simgen.commands: `simgen localize` (eval.localize_cmd) here; `simgen bench` is
eval.regression.cli's COMMAND."""

from __future__ import annotations

from eval.localize_cmd import add_localize_arguments, run_localize
from simgen.cli.registry import Command

LOCALIZE = Command(help="object-map global localization benchmark on a scene",
                   add_arguments=add_localize_arguments, run=run_localize)
