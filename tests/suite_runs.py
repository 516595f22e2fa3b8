"""Run a suite file end to end for the bench tests, as `simgen bench --suite FILE` does."""

from __future__ import annotations

import argparse
from pathlib import Path


def bench_args(tmp_path: Path, text: str, name: str) -> argparse.Namespace:
    """`simgen bench`'s arguments for the suite `text`, written to tmp_path/NAME.toml, with its
    report in tmp_path/out and its baseline written to tmp_path/NAME.json."""
    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    return argparse.Namespace(suite=str(path), out=tmp_path / "out",
                              baseline=tmp_path / f"{name}.json", update_baseline=True,
                              results=None, overwrite=False, fresh=False, quiet=True)
