"""Books in bookshelves are instances of their own: the bookshelf models draw no books, their
book rows are filled with `book/upright` instances standing on the shelf boards, and the
instance mask gives a bookshelf only the pixels of its own boards, sides and back."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scene_checks import interpenetrations

from simgen import catalog
from simgen.config import BuildOptions, load_preset
from simgen.geometry import backproject, intrinsics_matrix
from simgen.io.dataset import open_scene
from simgen.pipeline.build import build
from simgen.pipeline.clutter import surface_height
from simgen.pipeline.furnish import RoomFurnisher
from simgen.pipeline.shelf_rows import UPRIGHT_BOOK, instance_book_rows
from simgen.scene import Instance

BOOKSHELVES = ["bookshelf/tall", "bookshelf/low_wide"]


@pytest.mark.parametrize("model", BOOKSHELVES)
def test_a_bookshelf_mesh_is_its_boards_sides_and_back_only(model):
    spec = catalog.get_model(model)
    for material in spec.materials:
        parts = catalog.build_parts(spec, material.name, catalog.Variation())
        assert {p.role for p in parts} <= set(material.colours), model
        assert "books" not in {p.role for p in parts}
    assert all(shape.rgb is None for shape in catalog.nominal(model).shapes)


@pytest.mark.parametrize("model", BOOKSHELVES)
def test_book_rows_lie_on_the_boards_beside_their_ledges(model):
    spec = catalog.get_model(model)
    variation = catalog.Variation(scale=(1.1, 0.9, 1.2))
    rows = instance_book_rows(spec, variation)
    ledges = {ledge.name: ledge for ledge in catalog.instance_ledges(spec, variation)}
    assert [row.surface for row in rows] == list(ledges)
    lo, hi = catalog.build_geometry(spec, spec.materials[0].name, variation).bounds
    for row in rows:
        ledge = ledges[row.surface]
        assert row.z == pytest.approx(ledge.z) and row.headroom == pytest.approx(ledge.headroom)
        assert row.rect[2] <= ledge.rect[0] + 1e-9  # the row ends where the ledge begins
        assert lo[0] < row.rect[0] < row.rect[2] and lo[1] < row.rect[1] < row.rect[3] < hi[1]


def test_rules_of_class_book_never_pick_the_upright_book():
    preset = load_preset("default")
    rule = next(r for rp in preset.room_programs for r in rp.clutter if r.cls == "book")
    rule = replace(rule, models=5)
    furnisher = RoomFurnisher.__new__(RoomFurnisher)
    for seed in range(5):
        furnisher.rng = np.random.default_rng(seed)
        names = {m.name for m, _ in furnisher.choose_models(rule)}
        assert names and UPRIGHT_BOOK not in names


@pytest.fixture(scope="module")
def living_build(tmp_path_factory):
    """The default preset's living room alone (it has a bookshelf) with full book rows, a few
    small frames."""
    preset = load_preset("default")
    living = tuple(p for p in preset.room_programs if p.type == "living_room")
    out = tmp_path_factory.mktemp("living") / "scene"
    build(replace(preset, room_programs=living, first_rooms=("living_room",), book_rows=1.0),
          BuildOptions(rooms=1, seed=2, sequences=1, frames=16, width=160, height=120, workers=1),
          out, progress=False, log=lambda s: None)
    return open_scene(out)


def _instances(dataset) -> dict[int, Instance]:
    return {i["id"]: Instance.from_dict(i) for i in dataset.scene["instances"]}


def test_upright_books_stand_on_shelf_boards_inside_their_bookshelf(living_build):
    instances = _instances(living_build)
    books = [i for i in instances.values() if i.model == UPRIGHT_BOOK]
    shelves = {i.id for i in instances.values() if i.cls == "bookshelf"}
    assert shelves and len(books) >= 10 * len(shelves)
    assert {b.support for b in books} == shelves
    for book in books:
        shelf = instances[book.support]
        assert book.cls == "book" and book.surface.startswith("shelf_")
        assert abs(book.aabb[0][2] - surface_height(shelf, book.surface)) < 0.003
        corners = np.array([[x, y, z, 1.0] for x in (book.aabb[0][0], book.aabb[1][0])
                            for y in (book.aabb[0][1], book.aabb[1][1])
                            for z in (book.aabb[0][2], book.aabb[1][2])])
        local = (corners @ np.linalg.inv(shelf.pose).T)[:, :3]
        half = np.asarray(catalog.instance_size(catalog.get_model(shelf.model),
                                                catalog.Variation.from_dict(shelf.variation)))
        assert np.all(np.abs(local[:, :2]) < half[:2] / 2 + 1e-3), book.id
    assert interpenetrations(list(instances.values())) == []


def test_bookshelf_mask_pixels_lie_on_the_bookshelf_and_books_have_masks(living_build):
    """Back-projected, every pixel the mask gives a bookshelf is within 1 cm of the boxes of the
    parts of its material (boards, sides, back), and some pixels are masked as upright books."""
    instances = _instances(living_build)
    seq = living_build.sequence(living_build.sequence_names[0])
    cam = seq.camera
    k = intrinsics_matrix(cam.fx, cam.fy, cam.cx, cam.cy)
    shelves = [i for i in instances.values() if i.cls == "bookshelf"]
    boxes = {}  # the boxes of each bookshelf's material parts (every part is a box), its frame
    for shelf in shelves:
        spec = catalog.get_model(shelf.model)
        roles = set(spec.material(shelf.material).colours)
        parts = [p for p in catalog.build_parts(spec, shelf.material,
                                                catalog.Variation.from_dict(shelf.variation))
                 if p.role in roles]
        boxes[shelf.id] = np.array([(p.vertices.min(axis=0), p.vertices.max(axis=0))
                                    for p in parts])
    book_ids = {i.id for i in instances.values() if i.model == UPRIGHT_BOOK}
    shelf_pixels = book_pixels = 0
    for f in range(len(seq)):
        ids, depth = seq.instance(f), seq.depth(f)
        book_pixels += int(np.isin(ids, list(book_ids)).sum())
        for shelf in shelves:
            points = backproject(depth, ids == shelf.id, k, seq.poses[f])
            if not len(points):
                continue
            local = (points - shelf.pose[:3, 3]) @ shelf.pose[:3, :3]
            lo, hi = boxes[shelf.id][:, 0], boxes[shelf.id][:, 1]
            outside = np.maximum(lo[None] - local[:, None], 0) + np.maximum(local[:, None] - hi[None], 0)
            distance = np.linalg.norm(outside, axis=2).min(axis=1)
            assert distance.max() < 0.01, (f, shelf.id, float(distance.max()))
            shelf_pixels += len(points)
    assert shelf_pixels > 0 and book_pixels > 0


def test_settling_keeps_row_books_where_they_stand(living_build):
    """book/upright does not settle: settle() returns its pose unchanged, exactly on its board,
    and even when lifted off it (a settling model would drop: tests/test_clutter.py)."""
    from simgen.pipeline.settle import settle

    instances = list(_instances(living_build).values())
    assert not catalog.get_model(UPRIGHT_BOOK).dynamic
    books = [i for i in instances if i.model == UPRIGHT_BOOK]
    for book in books:
        board = surface_height(next(i for i in instances if i.id == book.support), book.surface)
        assert abs(book.aabb[0][2] - board) < 1e-6
    book = books[0]
    lifted = book.pose.copy()
    lifted[2, 3] += 0.02
    out, _ = settle([*(i for i in instances if i.id != book.id), replace(book, pose=lifted)])
    np.testing.assert_array_equal({i.id: i for i in out}[book.id].pose, lifted)


def test_book_rows_sets_how_full_the_rows_are():
    """The preset's `book_rows`: 0 stands no upright book (the default presets), 1 fills each
    row as far as the design allows, 0.5 about half as far; nothing else in the scene moves."""
    from simgen.pipeline.generate import generate_scene

    preset = load_preset("default")
    counts, others = {}, {}
    for fill in (0.0, 0.5, 1.0):
        scene = generate_scene(replace(preset, book_rows=fill), BuildOptions(rooms=4, seed=1))
        counts[fill] = sum(i.model == UPRIGHT_BOOK for i in scene.instances)
        others[fill] = sorted((i.model, tuple(np.round(i.pose[:3, 3], 6)))
                              for i in scene.instances if i.model != UPRIGHT_BOOK
                              and i.support is None)
    assert counts[0.0] == 0 and counts[1.0] > 40
    assert 0.3 * counts[1.0] < counts[0.5] < 0.7 * counts[1.0]
    assert others[0.0] == others[0.5] == others[1.0]  # the furniture stands where it stood
    assert load_preset("home").book_rows == 1.0 and preset.book_rows == 0.0
