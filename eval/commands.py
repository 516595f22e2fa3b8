"""The `simgen` commands of the eval layer, registered in pyproject.toml's entry-point group
simgen.commands: `simgen localize` (simgen_eval.localize_cmd) and `simgen evaluate` (simgen_eval.evaluate)
here; `simgen bench` is simgen_eval.regression.cli's COMMAND."""

from __future__ import annotations

from simgen.cli.registry import Command
from simgen_eval.evaluate import add_evaluate_arguments, run_evaluate
from simgen_eval.localize_cmd import add_localize_arguments, run_localize

LOCALIZE = Command(help="object-map global localization benchmark on a scene",
                   add_arguments=add_localize_arguments, run=run_localize)

EVALUATE = Command(help="ReID figures of embedders (a checkpoint included) on ReID sets",
                   add_arguments=add_evaluate_arguments, run=run_evaluate,
                   description="mAP, rank-1/5/10 and mINP of each embedder on each ReID set's "
                               "query vs gallery: overall, per class, per lighting-profile pair "
                               "(OUT/table.md, OUT/results.json)")
