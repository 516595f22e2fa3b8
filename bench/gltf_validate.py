"""The Khronos glTF-Validator on scene.glb files: its numbers of errors, warnings, infos and hints
and its messages (code, severity, pointer), per file. The validator is the npm package
`gltf-validator` (the official validator compiled to JS), run with node; it is not a dependency
of simgen: install it anywhere, e.g. `npm install --prefix /tmp/gltfv gltf-validator`, and pass
that folder (or the package's own) with --validator or $GLTF_VALIDATOR.
Writes OUT/NAME.{json,md} (--out, default out/bench_results; --name, default gltf_validate).

    python -m bench.gltf_validate SCENE.glb [SCENE.glb ...] [--validator DIR] [--out DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
from pathlib import Path

from bench import common
from simgen.errors import UserError

ENV = "GLTF_VALIDATOR"
PACKAGE = Path("node_modules") / "gltf-validator"
SEVERITIES = ("error", "warning", "info", "hint")  # the validator's severities 0..3
# node: validate the file argv[2] with the package argv[1]; print its issues as JSON
NODE_SCRIPT = """
const fs = require("fs");
const validator = require(process.argv[1]);
validator.validateBytes(new Uint8Array(fs.readFileSync(process.argv[2])), {maxIssues: 0})
  .then((report) => console.log(JSON.stringify(report.issues)))
  .catch((error) => { console.error(String(error)); process.exit(1); });
"""


def package_folder(folder: Path) -> Path | None:
    """The gltf-validator package in `folder`: the folder itself, or its node_modules copy."""
    for candidate in (folder, folder / PACKAGE):
        if (candidate / "package.json").is_file() and (candidate / "index.js").is_file():
            return candidate.resolve()
    return None


def find_validator(folder: Path | str | None = None) -> tuple[str, Path] | None:
    """(node, the package folder) from `folder`, else $GLTF_VALIDATOR; None where node or the
    package is missing."""
    node = shutil.which("node")
    folder = folder or os.environ.get(ENV)
    if node is None or not folder:
        return None
    package = package_folder(Path(folder))
    return None if package is None else (node, package)


def validate(glb: Path, validator: tuple[str, Path]) -> dict:
    """The validator's issues of one file: numErrors, numWarnings, numInfos, numHints and the
    messages (each code, message, severity, pointer)."""
    node, package = validator
    proc = subprocess.run([node, "-e", NODE_SCRIPT, str(package), str(glb)], capture_output=True,
                          text=True)
    if proc.returncode != 0:
        lines = proc.stderr.strip().splitlines() or [f"exit code {proc.returncode}"]
        raise UserError(f"gltf-validator on {glb}: {lines[-1]}")
    return json.loads(proc.stdout)


def report_lines(results: dict[str, dict]) -> list[str]:
    lines = ["| file | errors | warnings | infos | hints |", "|---|---:|---:|---:|---:|"]
    for name, issues in results.items():
        lines.append(f"| {name} | {issues['numErrors']} | {issues['numWarnings']} | "
                     f"{issues['numInfos']} | {issues['numHints']} |")
    for name, issues in results.items():
        for m in issues["messages"]:
            lines.append(f"- {name}: {SEVERITIES[m['severity']]} {m['code']} at "
                         f"{m.get('pointer', '?')}: {m['message']}")
    return lines


def run(args: argparse.Namespace, argv: list[str] | None) -> int:
    common.check_stem("--name", args.name)
    validator = find_validator(args.validator)
    if validator is None:
        raise UserError(f"no glTF validator: needs node on PATH and the npm package gltf-validator "
                        f"in --validator DIR or ${ENV}")
    for glb in args.files:
        if not glb.is_file():
            raise UserError(f"{glb}: no such file")
    results = {str(glb): validate(glb, validator) for glb in args.files}
    doc = {"command": common.command_line("gltf_validate", argv), "commit": common.commit(),
           "date": common.utc_now(), "validator": str(validator[1]), "files": results}
    common.write_report(args.out, args.name, doc, report_lines(results))
    return 1 if any(r["numErrors"] for r in results.values()) else 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("files", nargs="+", type=Path, metavar="SCENE.glb")
    ap.add_argument("--validator", type=Path, default=None, metavar="DIR",
                    help=f"folder of the npm package gltf-validator (default ${ENV})")
    ap.add_argument("--name", default="gltf_validate", help="results file stem")
    common.results_flag(ap)
    args = ap.parse_args(argv)
    return common.run_main("bench/gltf_validate.py", lambda: run(args, argv))


if __name__ == "__main__":
    raise SystemExit(main())
