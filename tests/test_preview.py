"""preview.png: the floor plan draws rooms, instances and trajectories where scene.json puts them,
and the whole preview is an image of the documented layout."""

import numpy as np
import pytest
from png_checks import png_chunks

from simgen.io.dataset import CameraModel, SequenceWriter
from simgen.io.preview import _draw_plan, class_colours, make_preview, mask_colours, room_fill

SCENE = {
    "rooms": [{"id": 0, "type": "office", "polygon": [[0, 0], [6, 0], [6, 4], [0, 4]]}],
    "walls": [{"min": [-0.1, -0.1, 0.0], "max": [6.1, 0.0, 2.8]},
              {"min": [2.0, 3.9, 2.1], "max": [3.0, 4.0, 2.8]}],  # a lintel: not drawn
    "doors": [{"centre": [6.0, 2.0], "width": 1.0, "axis": "x"}],
    "instances": [
        {"id": 1, "class": "desk", "colour": "#8040c0", "support": None,
         "aabb": [[1.0, 1.0, 0.0], [2.6, 1.8, 0.75]]},
        {"id": 2, "class": "monitor", "colour": "#20a040", "support": 1,
         "aabb": [[1.6, 1.2, 0.75], [2.0, 1.4, 1.2]]},
        {"id": 3, "class": "desk", "colour": "#8040c0", "support": None,
         "aabb": [[4.0, 2.5, 0.0], [5.6, 3.3, 0.75]]},
    ],
}
PATH = np.array([[0.5, 0.5], [3.0, 3.0], [5.0, 1.0]])


@pytest.fixture
def plan_axes():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4), dpi=100)
    _draw_plan(ax, SCENE, [PATH])
    fig.canvas.draw()
    yield fig, ax
    plt.close(fig)


def _pixel(fig, ax, x: float, y: float) -> np.ndarray:
    rgba = np.asarray(fig.canvas.buffer_rgba())
    px, py = ax.transData.transform((x, y))
    return rgba[int(round(rgba.shape[0] - py)), int(round(px)), :3].astype(float) / 255


def _hex(colour: str) -> np.ndarray:
    return np.array([int(colour[i:i + 2], 16) for i in (1, 3, 5)]) / 255


def test_plan_draws_each_instance_box_where_scene_json_says(plan_axes):
    from matplotlib.patches import Rectangle

    _, ax = plan_axes
    boxes = {(round(p.get_x(), 6), round(p.get_y(), 6), round(p.get_width(), 6),
              round(p.get_height(), 6)) for p in ax.patches if isinstance(p, Rectangle)}
    for inst in SCENE["instances"]:
        (x0, y0, _), (x1, y1, _) = inst["aabb"]
        assert (x0, y0, round(x1 - x0, 6), round(y1 - y0, 6)) in boxes, inst["id"]
    assert (-0.1, -0.1, 6.2, 0.1) in boxes  # the floor-level wall
    assert not any(abs(b[1] - 3.9) < 1e-6 for b in boxes)  # the lintel is left out


def test_plan_pixels_show_instances_over_the_room_fill(plan_axes):
    fig, ax = plan_axes
    room = _hex(room_fill("office"))
    fills = class_colours(["desk", "monitor"])  # instances are filled with their class's colour
    # A floor instance is drawn at alpha 0.8 over the room fill; the monitor on it at 0.95.
    desk = 0.8 * np.array(fills["desk"]) + 0.2 * room
    np.testing.assert_allclose(_pixel(fig, ax, 4.3, 2.7), desk, atol=3 / 255)
    monitor = 0.95 * np.array(fills["monitor"]) + 0.05 * desk
    np.testing.assert_allclose(_pixel(fig, ax, 1.8, 1.3), monitor, atol=3 / 255)
    np.testing.assert_allclose(_pixel(fig, ax, 0.6, 3.5), room, atol=3 / 255)  # empty floor


def test_plan_legend_counts_classes_and_names_the_trajectory(plan_axes):
    _, ax = plan_axes
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert labels == ["seq_00", "desk (2)", "monitor (1)"]
    assert ax.get_title() == "floor plan: 1 room, 3 instances"
    line = next(h for h in ax.get_lines() if h.get_label() == "seq_00")
    np.testing.assert_array_equal(np.column_stack(line.get_data()), PATH)


def test_every_class_has_its_own_legend_colour():
    """All the catalog's classes and two user classes in one plan: as many legend colours as
    classes, the same for a class in another scene, and the boxes filled with them."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from simgen.catalog import CLASSES

    classes = [*CLASSES, "zz_user_class", "crate"]
    instances = [{"id": k + 1, "class": c, "colour": [0.5, 0.5, 0.5], "support": None,
                  "aabb": [[k % 6, k // 6, 0.0], [k % 6 + 0.8, k // 6 + 0.8, 0.5]]}
                 for k, c in enumerate(classes)]
    fig, ax = plt.subplots()
    _draw_plan(ax, {**SCENE, "instances": instances}, [PATH])
    legend = ax.get_legend()
    patches = {t.get_text().rsplit(" (", 1)[0]: h.get_facecolor()[:3]
               for t, h in zip(legend.get_texts(), legend.legend_handles, strict=True)
               if not t.get_text().startswith("seq_")}
    plt.close(fig)
    assert set(patches) == set(classes)
    assert len({tuple(np.round(c, 4)) for c in patches.values()}) == len(classes)
    assert class_colours(["desk"])["desk"] == class_colours(classes)["desk"]  # scene-independent
    assert class_colours(["desk"])["desk"] == class_colours(["monitor", "desk"])["desk"]
    np.testing.assert_allclose(patches["crate"], class_colours(classes)["crate"])


def test_the_mapping_run_is_drawn_over_the_run_that_retraces_it():
    """seq_01 retraces seq_00 exactly: both lines are drawn, in distinct styles, the mapping run
    (scene.json's mapping_run) above, and its pixels show both colours."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scene = {**SCENE, "sequences": [{"name": "seq_00", "mapping_run": True},
                                    {"name": "seq_01", "mapping_run": False}]}
    fig, ax = plt.subplots(figsize=(6, 4), dpi=100)
    _draw_plan(ax, scene, [PATH, PATH.copy()])
    fig.canvas.draw()
    lines = {h.get_label(): h for h in ax.get_lines() if h.get_label().startswith("seq_")}
    assert set(lines) == {"seq_00", "seq_01"}
    mapping, other = lines["seq_00"], lines["seq_01"]
    np.testing.assert_array_equal(np.column_stack(other.get_data()), PATH)
    assert mapping.get_zorder() > other.get_zorder()
    assert other.get_linewidth() > mapping.get_linewidth() and other.get_linestyle() != "-"
    # Across the segment (0.5, 0.5) -> (3, 3): the thin red line on top, blue on either side.
    rgba = np.asarray(fig.canvas.buffer_rgba())[..., :3].astype(int)
    px, py = ax.transData.transform((1.75, 1.75))
    row, col = int(round(rgba.shape[0] - py)), int(round(px))
    around = rgba[row - 4:row + 5, col - 4:col + 5].reshape(-1, 3)
    plt.close(fig)
    red = (around[:, 0] > 180) & (around[:, 1] < 90) & (around[:, 2] < 90)
    blue = (around[:, 2] > 150) & (around[:, 0] < 170)
    assert red.any() and blue.any()


def test_mask_colours_are_stable_per_id_and_black_for_background():
    ids = np.array([[0, 1, 2], [2, 1, 0]])
    colours = mask_colours(ids)
    assert colours.shape == (2, 3, 3)
    np.testing.assert_array_equal(colours[0, 0], 0.0)
    np.testing.assert_array_equal(colours[0, 1], colours[1, 1])
    assert not np.allclose(colours[0, 1], colours[0, 2])
    np.testing.assert_array_equal(mask_colours(np.array([[1, 2]]))[0], colours[0, 1:])


def test_preview_image_holds_the_plan_and_the_sample_frames(tmp_path):
    import cv2

    rng = np.random.default_rng(1)
    _write_frames(tmp_path, lambda i: rng.integers(0, 255, (48, 64, 3), dtype=np.uint8))
    out = tmp_path / "preview.png"
    make_preview(tmp_path, SCENE, [PATH], out)
    image = cv2.imread(str(out), cv2.IMREAD_UNCHANGED)
    assert image is not None and image.ndim == 3 and image.dtype == np.uint8
    height, width = image.shape[:2]
    # A 16 x 7.5 inch figure at 110 dpi (1760 x 825 pixels).
    assert (width, height) == (1760, 825)
    assert 1.6 < width / height < 2.8


def _red(i: int) -> np.ndarray:
    rgb = np.zeros((48, 64, 3), np.uint8)
    rgb[..., 0] = 200  # a red frame: its panel cannot be the blank of the first pass
    return rgb


def _write_frames(folder, rgb=_red, n=5):
    """seq_00 of `n` 64x48 frames: colour rgb(i), depth 1 + i m, instance 1 in a moving box."""
    camera = CameraModel.from_fov(64, 48, 60.0)
    writer = SequenceWriter(folder / "seq_00", camera)
    for i in range(n):
        ids = np.zeros((48, 64), np.uint16)
        ids[10:30, 5 + i:40] = 1
        writer.write_frame(i, i / 30, rgb(i), np.full((48, 64), 1.0 + i), ids, np.eye(4),
                           {"lighting": {}})
    writer.finish()


def test_sample_frames_are_read_only_after_the_first_pass(tmp_path):
    """simgen.io.scene_files draws the plan while the frames render: make_preview must not touch
    seq_00 before before_frames() returns, and must then show its frames."""
    import cv2

    out = tmp_path / "preview.png"
    calls = []

    def frames_now_exist() -> bool:
        calls.append(1)
        _write_frames(tmp_path)
        return True

    make_preview(tmp_path, SCENE, [PATH], out, before_frames=frames_now_exist)
    assert calls == [1]
    later = tmp_path / "later.png"
    make_preview(tmp_path, SCENE, [PATH], later)  # the frames on disk from the start
    assert out.read_bytes() == later.read_bytes()
    image = cv2.imread(str(out))
    red = (image[..., 2] > 180) & (image[..., 1] < 40) & (image[..., 0] < 40)
    assert red.sum() > 3 * 1000  # three colour panels of the red frames


def test_a_preview_given_up_before_its_frames_writes_nothing(tmp_path):
    out = tmp_path / "preview.png"
    make_preview(tmp_path, SCENE, [PATH], out, before_frames=lambda: False)
    assert not out.exists()


def test_preview_png_is_deflated_by_libdeflate(tmp_path):
    """preview.png's bytes must depend on its pixels alone (a corpus built on Ray and locally is
    compared byte for byte): its IDAT is libdeflate's level-6 stream of the filtered rows."""
    import zlib

    import deflate

    _write_frames(tmp_path)
    out = tmp_path / "preview.png"
    make_preview(tmp_path, SCENE, [PATH], out)
    idat = png_chunks(out.read_bytes())[b"IDAT"]
    assert idat == deflate.zlib_compress(zlib.decompress(idat), 6)
