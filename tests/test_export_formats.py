"""`simgen export FORMAT`: formats register themselves (simgen.export.export_format); one
registered here, outside simgen, is offered, refused and written like simgen's own."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from simgen.cli import main
from simgen.errors import UserError
from simgen.export import FORMAT_MODULES, export_format, export_formats, write_export


@export_format("toy", help="the scene's instance count in one line",
               out_help="file to write (default OUT/toy.txt)")
def write_toy(dataset: Path, out: Path | None, *, overwrite: bool, progress: bool) -> str:
    target = out or dataset / "toy.txt"
    if target.exists() and not overwrite:
        raise UserError(f"output exists: {target} (use --overwrite to replace it)")
    count = len(json.loads((dataset / "scene.json").read_text())["instances"])
    target.write_text(f"{count}\n")
    return f"toy {target}: {count} instances"


@pytest.fixture
def dataset(tmp_path) -> Path:
    folder = tmp_path / "scene"
    folder.mkdir()
    (folder / "scene.json").write_text(json.dumps({"instances": [{"id": 1}, {"id": 2}]}))
    return folder


def test_simgens_own_formats_and_a_registered_one_are_known():
    assert FORMAT_MODULES == ("simgen.export.coco", "simgen.export.bop")
    formats = export_formats()
    assert list(formats) == sorted(formats) and {"coco", "toy"} <= set(formats)
    assert formats["toy"].write is write_toy


def test_a_registered_format_is_in_the_help(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["export", "--help"])
    assert exc.value.code == 0
    text = " ".join(capsys.readouterr().out.split())
    assert "coco COCO instance annotations" in text
    assert "toy the scene's instance count in one line" in text
    with pytest.raises(SystemExit):
        main(["export", "toy", "--help"])
    assert "file to write (default OUT/toy.txt)" in " ".join(capsys.readouterr().out.split())


def test_an_unknown_format_is_one_line_naming_the_known_ones(dataset, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["export", "nope", str(dataset)])
    err = capsys.readouterr().err.strip().splitlines()
    assert exc.value.code == 2 and len(err) == 1, err
    assert err[0].startswith("simgen export: error: ") and "'nope'" in err[0]
    assert "'coco'" in err[0] and "'toy'" in err[0]
    assert sorted(p.name for p in dataset.iterdir()) == ["scene.json"]
    with pytest.raises(UserError, match=r"^unknown export format 'nope' \(known: .*coco.*toy"):
        write_export("nope", dataset)


def test_a_registered_format_writes_its_output(dataset, tmp_path, capsys):
    assert main(["export", "toy", str(dataset), "--quiet"]) == 0
    assert (dataset / "toy.txt").read_text() == "2\n"
    assert capsys.readouterr().out == f"toy {dataset / 'toy.txt'}: 2 instances\n"
    assert main(["export", "toy", str(dataset)]) == 2  # the format's own checks apply
    assert "output exists" in capsys.readouterr().err
    assert main(["export", "toy", str(dataset), "--out", str(tmp_path / "n.txt")]) == 0
    assert (tmp_path / "n.txt").read_text() == "2\n"


def test_a_name_is_registered_once():
    def other(dataset, out, *, overwrite, progress):
        return ""

    with pytest.raises(ValueError, match="export format 'toy' is registered twice"):
        export_format("toy", help="another")(other)
    assert export_formats()["toy"].write is write_toy
