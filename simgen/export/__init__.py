"""Exports of built scenes to other tools' formats: `simgen export FORMAT OUT` (COCO, BOP), and the two
exports with commands of their own, the Market-1501-style ReID set (`simgen reid`,
simgen.export.reid) and the rerun recording (`simgen view`, simgen.export.viewer).

A format of `simgen export` registers itself in its own module, with `export_format` on the
function that writes it:

    @export_format("coco", help="COCO instance annotations, one JSON per sequence",
                   out_help="folder for seq_XX.json (default OUT/coco)")
    def write_coco(dataset: Path, out: Path | None, *, overwrite: bool, progress: bool) -> str:
        ...  # write the files; return the one line `simgen export` prints

and FORMAT_MODULES names that module, so that `simgen export` imports it: a new format is its
module and one line here. A format registered from any other module that is imported before
`simgen.cli.main` runs (a test, a script of yours) is offered the same way.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

# The modules whose import registers simgen's own export formats.
FORMAT_MODULES = ("simgen.export.coco", "simgen.export.bop")


@dataclass(frozen=True)
class ExportFormat:
    """One format of `simgen export`: `write(dataset, out, overwrite=, progress=)` writes a
    built scene's export (out None: the format's default place) and returns a one-line summary."""

    name: str
    help: str
    out_help: str
    write: Callable[..., str]


_FORMATS: dict[str, ExportFormat] = {}


def export_format(name: str, *, help: str, out_help: str = "where to write (default: the "
                  "format's own place)") -> Callable[[Callable[..., str]], Callable[..., str]]:
    """A decorator registering the function it decorates as the writer of format `name`."""

    def register(write: Callable[..., str]) -> Callable[..., str]:
        known = _FORMATS.get(name)
        if known is not None and _origin(known.write) != _origin(write):
            raise ValueError(f"export format {name!r} is registered twice: "
                             f"{'.'.join(_origin(known.write))} and {'.'.join(_origin(write))}")
        _FORMATS[name] = ExportFormat(name, help, out_help, write)
        return write

    return register


def _origin(function: Callable) -> tuple[str, str]:
    """Where a function is defined (the same after its module is reloaded)."""
    return function.__module__, function.__qualname__


def export_formats() -> dict[str, ExportFormat]:
    """Every registered format by name, sorted (simgen's own modules imported first)."""
    for module in FORMAT_MODULES:
        importlib.import_module(module)
    return dict(sorted(_FORMATS.items()))


def write_export(name: str, dataset: Path, out: Path | None = None, *, overwrite: bool = False,
                 progress: bool = True) -> str:
    """Write format `name` of the built scene `dataset`; returns the format's summary line."""
    from simgen.errors import UserError

    formats = export_formats()
    if name not in formats:
        raise UserError(f"unknown export format {name!r} (known: {', '.join(formats)})")
    return formats[name].write(Path(dataset), None if out is None else Path(out),
                               overwrite=overwrite, progress=progress)
