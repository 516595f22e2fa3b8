"""What the wheel installs: every package folder under its import name (dator/ as simgen_dator,
eval/ as simgen_eval), the data files the commands read, and names that a user's own `eval` or
`dator` package neither shadows nor is shadowed by. .ci/wheel-check runs the installed wheel."""

from __future__ import annotations

import subprocess
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SETUPTOOLS = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]


def import_name(folder: Path) -> str:
    """A package folder's installed name, by pyproject's package-dir mapping."""
    parts = list(folder.relative_to(ROOT).parts)
    by_folder = {source: name for name, source in SETUPTOOLS["package-dir"].items()}
    parts[0] = by_folder.get(parts[0], parts[0])
    return ".".join(parts)


def test_every_package_folder_is_installed_under_its_name():
    folders = {import_name(p.parent) for top in ("simgen", "dator", "eval")
               for p in (ROOT / top).rglob("__init__.py")}
    assert set(SETUPTOOLS["packages"]) == folders


def test_no_top_level_package_is_named_like_a_folder_of_a_user():
    tops = {name.split(".")[0] for name in SETUPTOOLS["packages"]}
    assert tops == {"simgen", "simgen_dator", "simgen_eval"}


def test_the_data_files_the_commands_read_are_package_data():
    data = SETUPTOOLS["package-data"]
    folders = {"simgen": ROOT / "simgen", "simgen_eval": ROOT / "eval"}
    wanted = {"simgen": ["presets/default.toml", "render/shaders/frame.vert",
                         "render/shaders/mesh_lambert.frag"],
              "simgen_eval": ["suites/ci.toml", "suites/full.toml", "baselines/ci.json"]}
    for package, files in wanted.items():
        for name in files:
            path = folders[package] / name
            assert path.is_file(), path
            assert any(path.match(str(folders[package] / glob)) for glob in data[package]), name
    for package, globs in data.items():
        for glob in globs:
            assert list(folders[package].glob(glob)), f"{package}: {glob} matches nothing"


USER_PACKAGE = "WHO = 'the user'\n"


def test_a_users_eval_and_dator_packages_shadow_nothing(tmp_path):
    """From a folder holding packages of its own named eval and dator, with that folder first on
    sys.path (python -c): simgen's packages import as simgen's, and the user's as the user's."""
    for name in ("eval", "dator"):
        (tmp_path / name).mkdir()
        (tmp_path / name / "__init__.py").write_text(USER_PACKAGE)
    code = ("import simgen_eval.embedders, simgen_dator.cli, simgen.cli.registry as r\n"
            "import eval, dator\n"
            "assert eval.WHO == dator.WHO == 'the user'\n"
            "command = r.load_command(r.command_sources()['localize'])\n"
            "print(simgen_eval.__file__, simgen_dator.__file__, command.run.__module__)\n")
    done = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    eval_file, dator_file, module = done.stdout.split()
    assert Path(eval_file) == ROOT / "eval" / "__init__.py"
    assert Path(dator_file) == ROOT / "dator" / "__init__.py"
    assert module.startswith("simgen_eval.")
