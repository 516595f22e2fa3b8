"""open_scene / open_sequence on folders that are not a built scene: one-line UserErrors."""

import re

import pytest

from simgen.errors import UserError
from simgen.io.dataset import open_scene, open_sequence


def test_open_scene_names_a_missing_folder_and_a_missing_scene_json(tmp_path):
    with pytest.raises(UserError, match="^dataset folder does not exist: "):
        open_scene(tmp_path / "absent")
    with pytest.raises(UserError, match=r"^not a simgen dataset \(no scene.json\): "):
        open_scene(tmp_path)


def test_open_sequence_names_a_missing_folder_and_a_missing_camera_json(tmp_path):
    with pytest.raises(UserError, match="^sequence folder does not exist: "):
        open_sequence(tmp_path / "seq_00")
    with pytest.raises(UserError, match=f"^missing camera.json in {re.escape(str(tmp_path))}$"):
        open_sequence(tmp_path)
