"""Tests of the furniture catalog: the mesh frame contract, variation and the registry."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import trimesh

from simgen import catalog
from simgen.catalog import (
    CLASSES,
    PLACEMENTS,
    Variation,
    all_models,
    build_mesh,
    build_parts,
    design_size,
    get_model,
    list_models,
    models_of,
    sample_variation,
)
from simgen.catalog.palette import mat
from simgen.catalog.shapes import Assembly, box, pillow, tube

FURNITURE_CLASSES = {"chair", "office_chair", "table", "desk", "sofa", "bed", "bookshelf", "cabinet",
                     "monitor", "lamp", "plant", "bin", "whiteboard"}
MODEL_IDS = list(list_models())
MODELS = tuple(get_model(name) for name in MODEL_IDS)
FACE_BUDGET = 3000
DECORATION_ROLES = {"wear", "sticker", "accessory"}
# Outward direction a sticker site's name promises (frame: front +y, back -y, x to the side).
SITE_DIRECTION = {
    "front": (0, 1, 0), "bezel": (0, 1, 0), "modesty": (0, 1, 0), "plinth": (0, 1, 0),
    "head": (0, 1, 0), "leg": (0, 1, 0), "edge": (0, 1, 0), "pot": (0, 1, 0), "shade": (0, 1, 0),
    "back": (0, -1, 0), "side": (1, 0, 0), "top": (0, 0, 1),
}


def ray_hits(vertices: np.ndarray, faces: np.ndarray, origin, direction) -> np.ndarray:
    """Sorted distances along a ray to every triangle it crosses (Moller-Trumbore)."""
    tri = vertices[faces]
    d = np.asarray(direction, dtype=float)
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    p = np.cross(d, e2)
    det = np.einsum("ij,ij->i", e1, p)
    ok = np.abs(det) > 1e-14
    inv = 1.0 / np.where(ok, det, 1.0)
    s = np.asarray(origin, dtype=float) - tri[:, 0]
    u = np.einsum("ij,ij->i", s, p) * inv
    q = np.cross(s, e1)
    v = (q @ d) * inv
    t = np.einsum("ij,ij->i", e2, q) * inv
    hit = ok & (u >= -1e-12) & (v >= -1e-12) & (u + v <= 1 + 1e-12) & (t > 1e-9)
    return np.sort(t[hit])


def body_of(parts) -> tuple[np.ndarray, np.ndarray]:
    body = [p for p in parts if p.role not in DECORATION_ROLES]
    offsets = np.cumsum([0] + [len(p.vertices) for p in body[:-1]])
    return (np.concatenate([p.vertices for p in body]),
            np.concatenate([p.faces + o for p, o in zip(body, offsets, strict=True)]))


def mesh_arrays(mesh) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return np.asarray(mesh.vertices), np.asarray(mesh.faces), np.asarray(mesh.visual.face_colors)


def all_sites_variation(model, k: int) -> Variation:
    """A variation with every kind of decoration, cycling through the model's sites."""
    return Variation(colour_shift=(0.05, -0.05, 0.02), scale=(1.03, 0.97, 1.02), wear=5,
                     sticker=model.sticker_sites[k % len(model.sticker_sites)],
                     sticker_colour=(1.0, 0.0, 1.0),
                     accessory=model.accessories[k % len(model.accessories)] if model.accessories
                     else None, pattern_seed=k)


# ---------------------------------------------------------------------------- registry


def test_catalog_has_the_classes_models_and_materials_it_promises():
    assert FURNITURE_CLASSES <= set(CLASSES)
    assert len(CLASSES) >= 12
    assert len(set(MODEL_IDS)) == len(MODEL_IDS)
    for cls in CLASSES:
        models = models_of(cls)
        assert len(models) >= 2, cls
        assert len({m.name for m in models}) == len(models)
    for m in MODELS:
        assert m.name.startswith(m.cls + "/") and m.cls in CLASSES
        assert m.placement in PLACEMENTS
        # surface models settle with physics, except those registered with settles=False (the
        # upright books of a bookshelf's rows, which stand exactly on their board)
        assert m.dynamic == (m.placement == "surface" and m.name != "book/upright")
        assert m.mass > 0
        assert len(m.materials) >= 2
        assert len({mat.name for mat in m.materials}) == len(m.materials)
        assert m.sticker_sites
        assert m.accessories or m.cls not in FURNITURE_CLASSES
        assert all(0.0 <= c <= 1.0 for mat in m.materials for rgb in mat.colours.values()
                   for c in rgb)
    assert set(catalog.all_models()) == {get_model(n) for n in MODEL_IDS}  # hashable specs


def test_list_models_filters_by_class_and_placement():
    assert list_models() == tuple(m.name for m in all_models())
    for cls in CLASSES:
        assert list_models(cls) == tuple(m.name for m in models_of(cls))
    seats = list_models(placement="seat")
    assert seats and all(get_model(n).placement == "seat" for n in seats)
    assert set(list_models("desk", placement="desk")) == set(list_models("desk"))
    assert list_models("desk", placement="seat") == ()
    with pytest.raises(ValueError, match="sofaa.*chair"):
        list_models("sofaa")
    with pytest.raises(ValueError, match="ceiling.*surface"):
        list_models(placement="ceiling")


def _builder() -> Assembly:
    return Assembly((box("body", (0.4, 0.3, 0.2), (0.0, 0.0, 0.1)),), {})


@pytest.mark.parametrize("name, kwargs, message", [
    ("chair/four_leg", {}, "registered twice"),
    ("chair", {}, "'<class>/<model>'"),
    ("chair/a/b", {}, "'<class>/<model>'"),
    ("crate/wooden", {"placement": "ceiling"}, "placement 'ceiling'"),
    ("crate/wooden", {"mass": 0.0}, "mass"),
    ("crate/wooden", {"mass": float("nan")}, "mass"),
    ("crate/wooden", {"materials": ()}, "materials"),
    ("crate/wooden", {"materials": (mat("pine", body=(0.8, 0.7, 0.5)),) * 2}, "materials"),
    ("crate/wooden", {"placement": "wall_mounted"}, "mount height"),
    ("crate/wooden", {"mount_height": 1.5}, "mount height"),
    ("crate/wooden", {"placement": "wall_mounted", "mount_height": -1.0}, "mount height"),
])
def test_registering_a_bad_model_fails_and_registers_nothing(name, kwargs, message):
    args = {"placement": "free", "mass": 2.0, "materials": (mat("pine", body=(0.8, 0.7, 0.5)),),
            "stickers": (), "accessories": ()} | kwargs
    before = list_models()
    with pytest.raises(ValueError, match=message):
        catalog.model(name, **args)(_builder)
    assert list_models() == before


def test_clutter_classes_have_models_materials_and_a_placement():
    clutter = [cls for cls in CLASSES if cls not in FURNITURE_CLASSES]
    assert len(clutter) >= 15
    for cls in clutter:
        models = models_of(cls)
        assert len(models) >= 2, cls
        for m in models:
            assert m.placement in ("surface", "free", "wall_mounted"), m.name
            assert len(m.materials) >= 2 and m.sticker_sites, m.name
            assert 0.0 < m.mass < 12.0, m.name
    placements = {get_model(n).placement for cls in clutter for n in list_models(cls)}
    assert placements == {"surface", "free", "wall_mounted"}
    # Clutter comes after the furniture, so furniture draws and error lists keep their order.
    furniture = [n for n in MODEL_IDS if get_model(n).cls in FURNITURE_CLASSES]
    assert MODEL_IDS[:len(furniture)] == furniture


@pytest.mark.parametrize("model", [m for m in MODELS if m.placement == "wall_mounted"],
                         ids=lambda m: m.name)
def test_wall_mounted_models_hang_flat_against_the_wall_at_a_plausible_height(model):
    vertices = np.asarray(build_mesh(model, model.materials[0].name, Variation()).vertices)
    back = vertices[vertices[:, 1] < vertices[:, 1].min() + 1e-9]
    assert vertices[:, 1].min() == pytest.approx(-model.size[1] / 2)
    assert np.ptp(back[:, 0]) > 0.8 * model.size[0] and np.ptp(back[:, 2]) > 0.8 * model.size[2]
    assert model.size[1] < 0.1  # a thin object, not furniture against a wall
    assert 1.0 <= model.mount_height and model.mount_height + model.size[2] <= 2.3
    assert all(m.mount_height is None for m in MODELS if m.placement != "wall_mounted")


@pytest.mark.parametrize("model", MODELS, ids=MODEL_IDS)
def test_every_part_is_a_closed_mesh_without_degenerate_faces(model):
    """Each shape is a closed surface (wear patches are flat fans by design), so physics hulls,
    ray tests and renders see solid objects."""
    for material, variation in ((model.materials[0].name, Variation()),
                                (model.materials[-1].name, all_sites_variation(model, 0))):
        for part in build_parts(model, material, variation):
            tri = part.vertices[part.faces]
            areas = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1) / 2
            assert areas.min() > 1e-10, (part.role, areas.min())
            if part.role != "wear":
                mesh = trimesh.Trimesh(part.vertices, part.faces, process=False)
                assert mesh.is_watertight and mesh.is_winding_consistent, part.role
                assert mesh.volume > 0.0, part.role  # outward normals


def test_pillow_has_a_flat_bottom_and_squares_its_footprint():
    round_ = pillow("fabric", (0.2, 0.2, 0.06), (0.0, 0.0, 0.036), floor=-0.6)
    square = pillow("fabric", (0.2, 0.2, 0.06), (0.0, 0.0, 0.036), squareness=0.8, floor=-0.6)
    for shape in (round_, square):
        z = shape.vertices[:, 2]
        assert z.min() == pytest.approx(0.0, abs=1e-12)
        bottom = shape.vertices[z < 1e-12]
        assert np.ptp(bottom[:, 0]) > 0.5 * 0.4  # a resting patch, not a point
        assert np.abs(shape.vertices[:, :2]).max() <= 0.2 + 1e-12
    diagonal = [np.abs(s.vertices[:, 0] + s.vertices[:, 1]).max() for s in (round_, square)]
    assert diagonal[1] > 1.2 * diagonal[0]


def test_tube_is_open_so_the_inside_shows():
    ring = tube("body", 0.12, 0.13, 0.0, 0.3)
    mesh = trimesh.Trimesh(ring.vertices, ring.faces, process=False)
    radial = np.hypot(ring.vertices[:, 0], ring.vertices[:, 1])
    assert radial.min() == pytest.approx(0.12) and radial.max() == pytest.approx(0.13)
    # A ray straight down the middle meets nothing.
    assert len(ray_hits(ring.vertices, ring.faces, (0.0, 0.0, 1.0), (0, 0, -1))) == 0
    assert mesh.is_watertight and mesh.volume == pytest.approx(np.pi * (0.13**2 - 0.12**2) * 0.3,
                                                                 rel=0.05)


def test_design_size_rounds_the_extent_to_the_millimetre():
    assembly = Assembly((box("body", (0.4004, 0.2, 0.3), (0.3, -1.0, 0.15)),
                         box("body", (0.1, 0.1, 0.1), (0.3, -0.8, 0.3496))), {})
    assert design_size(assembly) == (0.4, 0.35, 0.4)


def test_importing_the_catalog_builds_no_geometry():
    code = ("from simgen import catalog; n = catalog.nominal.cache_info().currsize; "
            "catalog.get_model('desk/straight'); print(n, catalog.nominal.cache_info().currsize)")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.split() == ["0", "1"]


def test_materials_of_a_model_look_different():
    for m in MODELS:
        colours = [mesh_arrays(build_mesh(m, mat.name, Variation()))[2] for mat in m.materials]
        for a in range(len(colours)):
            for b in range(a + 1, len(colours)):
                assert not np.array_equal(colours[a], colours[b]), m.name


def test_unknown_names_raise_value_errors_that_name_them():
    with pytest.raises(ValueError, match="sofaa.*chair"):
        models_of("sofaa")
    with pytest.raises(ValueError, match="chair/nope.*chair/four_leg"):
        get_model("chair/nope")
    chair = get_model("chair/four_leg")
    with pytest.raises(ValueError, match="velvet.*oak_burgundy"):
        build_mesh(chair, "velvet", Variation())
    with pytest.raises(ValueError, match="'roof'.*back"):
        build_mesh(chair, "oak_burgundy", Variation(sticker="roof"))
    with pytest.raises(ValueError, match="'mug'.*cushion"):
        build_mesh(chair, "oak_burgundy", Variation(accessory="mug"))


# ---------------------------------------------------------------------------- mesh frame


@pytest.mark.parametrize("model", MODELS, ids=MODEL_IDS)
def test_identity_mesh_fits_its_size_on_the_floor_centred(model):
    for material in model.materials:
        mesh = build_mesh(model, material.name, Variation())
        lo, hi = mesh.bounds
        assert lo[2] == pytest.approx(0.0, abs=1e-9)
        assert (lo[:2] + hi[:2]) / 2 == pytest.approx((0.0, 0.0), abs=1e-9)
        assert hi - lo == pytest.approx(model.size, abs=1e-9)
        assert np.isfinite(mesh.vertices).all()
        assert len(mesh.faces) < FACE_BUDGET
        colours = mesh.visual.face_colors
        assert mesh.visual.kind == "face"
        assert colours.shape == (len(mesh.faces), 4) and colours.dtype == np.uint8
        assert (colours[:, 3] == 255).all()


@pytest.mark.parametrize("model", MODELS, ids=MODEL_IDS)
def test_size_is_the_designs_own_extent_to_the_millimetre(model):
    """No size is written down: it is the builder's bounding box, and the fit only rounds it."""
    shapes = catalog.nominal(model.name).shapes
    stacked = np.concatenate([s.vertices for s in shapes])
    extent = stacked.max(axis=0) - stacked.min(axis=0)
    assert np.abs(extent - np.asarray(model.size)).max() <= 0.0005 + 1e-12
    assert all(round(s, 3) == s for s in model.size)
    if model.support_height is not None:
        assert model.support_height == model.size[2]


def test_scale_variation_sets_the_body_extent_exactly():
    for m in MODELS:
        v = Variation(scale=(1.03, 0.97, 1.02))
        lo, hi = build_mesh(m, m.materials[0].name, v).bounds
        assert hi - lo == pytest.approx(catalog.instance_size(m, v), abs=1e-9)
        assert lo[2] == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize("model", MODELS, ids=MODEL_IDS)
def test_decorations_stay_on_the_floor_inside_the_footprint_under_budget(model):
    identity_faces = len(build_mesh(model, model.materials[0].name, Variation()).faces)
    for k in range(max(len(model.sticker_sites), len(model.accessories))):
        v = all_sites_variation(model, k)
        mesh = build_mesh(model, model.materials[-1].name, v)
        half = np.asarray(catalog.instance_size(model, v)) / 2
        lo, hi = mesh.bounds
        assert lo[2] == pytest.approx(0.0, abs=1e-9)
        assert (np.abs(lo[:2]) <= half[:2] + 0.01).all() and (hi[:2] <= half[:2] + 0.01).all()
        assert hi[2] <= 2 * half[2] + 0.12  # a mug may stand on a support's top
        assert identity_faces < len(mesh.faces) < FACE_BUDGET


# ---------------------------------------------------------------------------- front is +y


def _points_above(mesh, fraction: float) -> np.ndarray:
    v = np.asarray(mesh.vertices)
    return v[v[:, 2] > fraction * v[:, 2].max()]


@pytest.mark.parametrize("model", [m for m in MODELS if m.cls in ("chair", "office_chair")],
                         ids=lambda m: m.name)
def test_seats_have_their_backrest_at_minus_y(model):
    mesh = build_mesh(model, model.materials[0].name, Variation())
    backrest = _points_above(mesh, 0.8)
    assert backrest[:, 1].max() < 0.0
    assert backrest[:, 1].mean() < -0.3 * model.size[1] / 2


@pytest.mark.parametrize("name", ["sofa/armchair", "sofa/three_seat", "bed/single", "bed/double"])
def test_wall_seating_and_beds_have_their_back_at_minus_y(name):
    model = get_model(name)
    top = _points_above(build_mesh(model, model.materials[0].name, Variation()), 0.8)
    assert top[:, 1].max() < 0.0
    assert top[:, 1].mean() < -0.4 * model.size[1] / 2


@pytest.mark.parametrize("model", models_of("monitor"), ids=lambda m: m.name)
def test_monitor_screen_faces_plus_y_in_front_of_the_stand(model):
    parts = build_parts(model, model.materials[0].name, Variation())
    screen = next(p for p in parts if p.role == "screen")
    stand = [p for p in parts if p.role == "stand"]
    tri = screen.vertices[screen.faces]
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    largest = normals[np.argmax(np.linalg.norm(normals, axis=1))]
    # The two largest faces of the thin screen box point +y and -y; the front one is further +y.
    front = tri[np.argmax(tri[:, :, 1].mean(axis=1))]
    front_normal = np.cross(front[1] - front[0], front[2] - front[0])
    assert abs(largest[1]) / np.linalg.norm(largest) > 0.99
    assert front_normal[1] / np.linalg.norm(front_normal) > 0.99
    assert screen.vertices[:, 1].min() > max(p.vertices[:, 1].mean() for p in stand)


@pytest.mark.parametrize("model", [m for m in MODELS if m.cls in ("bookshelf", "cabinet")],
                         ids=lambda m: m.name)
def test_storage_opens_to_plus_y(model):
    parts = build_parts(model, model.materials[0].name, Variation())
    if model.cls == "bookshelf":
        back = np.concatenate([p.vertices for p in parts if p.role == "back"])
        assert back[:, 1].max() < -0.4 * model.size[1]
        # A ray from the front into the middle shelf meets a book before the back panel.
        vertices, faces = body_of(parts)
        hits = ray_hits(vertices, faces, (-0.3 * model.size[0], 1.0, 0.45 * model.size[2] - 0.05),
                        (0, -1, 0))
        assert len(hits) and 1.0 - hits[0] < model.size[1] / 2
    else:
        fronts = np.concatenate([p.vertices for p in parts if p.role in ("door", "handle")])
        assert fronts[:, 1].min() > 0.3 * model.size[1]


def test_desk_lamp_head_reaches_forward():
    desk_lamp = get_model("lamp/desk")
    shade = next(p for p in build_parts(desk_lamp, desk_lamp.materials[0].name, Variation())
                 if p.role == "shade")
    assert shade.vertices[:, 1].mean() > 0.2 * desk_lamp.size[1]


# ---------------------------------------------------------------------------- surfaces


def _stickered(model, site: str, seed: int):
    v = Variation(sticker=site, sticker_colour=(1.0, 0.0, 1.0), pattern_seed=seed)
    return build_parts(model, model.materials[0].name, v)


@pytest.mark.parametrize("model", MODELS, ids=MODEL_IDS)
def test_stickers_lie_on_the_named_face_just_off_the_surface(model):
    for site in model.sticker_sites:
        for seed in (0, 1):
            parts = _stickered(model, site, seed)
            sticker = next(p for p in parts if p.role == "sticker")
            assert sticker.rgb == (1.0, 0.0, 1.0)
            vertices, faces = body_of(parts)
            tri = sticker.vertices[sticker.faces]
            normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
            axis = normals[np.argmax(np.linalg.norm(normals, axis=1))]
            axis /= np.linalg.norm(axis)
            centre = sticker.vertices.mean(axis=0)
            near = {}
            for sign in (1.0, -1.0):
                hits = ray_hits(vertices, faces, centre, sign * axis)
                near[sign] = hits[0] if len(hits) else np.inf
            toward_body = min(near, key=near.get)
            assert 0.0005 < near[toward_body] < 0.008, (site, near)
            if site in SITE_DIRECTION:
                outward = -toward_body * axis
                assert outward @ np.asarray(SITE_DIRECTION[site]) > 0.8, (site, outward)


@pytest.mark.parametrize("model", MODELS, ids=MODEL_IDS)
def test_every_decoration_panel_lies_on_the_body(model):
    nominal = catalog.nominal(model.name)
    vertices = np.concatenate([s.vertices for s in nominal.shapes])
    offsets = np.cumsum([0] + [len(s.vertices) for s in nominal.shapes[:-1]])
    faces = np.concatenate([s.faces + o for s, o in zip(nominal.shapes, offsets, strict=True)])
    assert set(model.sticker_sites) <= set(nominal.panels)
    for name, panel in nominal.panels.items():
        u, v, n = panel.axes()
        assert np.cross(u, v) @ n == pytest.approx(1.0)
        for cu, cv in ((0, 0), (0.9, 0.9), (-0.9, 0.9), (0.9, -0.9), (-0.9, -0.9)):
            point = np.asarray(panel.centre) + cu * panel.half[0] * u + cv * panel.half[1] * v
            hits = ray_hits(vertices, faces, point + 0.002 * n, -n)
            assert len(hits) and 0.0 < hits[0] < 0.008, (name, cu, cv)


@pytest.mark.parametrize("model", MODELS, ids=MODEL_IDS)
def test_wear_patches_are_darkened_body_colours_on_the_surface(model):
    parts = build_parts(model, model.materials[0].name, Variation(wear=5, pattern_seed=3))
    vertices, faces = body_of(parts)
    wear = [p for p in parts if p.role == "wear"]
    assert len(wear) == 5
    body_rgbs = {p.rgb for p in parts if p.role not in DECORATION_ROLES}
    for patch in wear:
        assert patch.rgb not in body_rgbs
        a, b, c = patch.vertices[patch.faces[0]]
        normal = np.cross(b - a, c - a)
        normal /= np.linalg.norm(normal)
        hits = ray_hits(vertices, faces, patch.vertices[0], -normal)
        assert len(hits) and hits[0] < 0.007


@pytest.mark.parametrize("model", [m for m in MODELS if m.support_height is not None],
                         ids=lambda m: m.name)
def test_support_height_is_the_top_surface(model):
    for v in (Variation(), Variation(scale=(0.97, 1.02, 1.04))):
        mesh = build_mesh(model, model.materials[0].name, v)
        top = catalog.instance_support_height(model, v)
        assert mesh.bounds[1][2] == pytest.approx(top, abs=1e-9)
        w, d = catalog.instance_size(model, v)[:2]
        for fx, fy in ((0.013, -0.021), (0.2, 0.15), (-0.2, 0.1), (-0.15, -0.2)):
            hits = ray_hits(np.asarray(mesh.vertices), np.asarray(mesh.faces),
                            (fx * w, fy * d, top + 1.0), (0, 0, -1))
            assert len(hits) and 1.0 - hits[0] == pytest.approx(0.0, abs=1e-6)
    assert all(m.support_height is None for m in MODELS
               if m.cls in ("chair", "office_chair", "monitor", "lamp", "plant", "bin"))


@pytest.mark.parametrize("model", MODELS, ids=MODEL_IDS)
def test_lying_accessories_rest_on_the_body(model):
    for accessory in model.accessories:
        if accessory not in ("cushion", "book", "mug", "marker"):
            continue
        for seed in (0, 1, 2):
            v = Variation(accessory=accessory, pattern_seed=seed)
            parts = build_parts(model, model.materials[0].name, v)
            extra = np.concatenate([p.vertices for p in parts if p.role == "accessory"])
            vertices, faces = body_of(parts)
            centre = (extra.min(axis=0) + extra.max(axis=0)) / 2
            hits = ray_hits(vertices, faces, centre, (0, 0, -1))
            assert len(hits), (accessory, seed)
            gap = extra[:, 2].min() - (centre[2] - hits[0])  # accessory bottom above the surface
            assert abs(gap) < 0.01, (accessory, seed, gap)


# ---------------------------------------------------------------------------- variation


def test_strength_zero_gives_identity_twins_whatever_the_rng():
    for model in MODELS:
        rng = np.random.default_rng(7)
        variations = [sample_variation(rng, 0.0, model) for _ in range(5)]
        assert all(v == Variation() and v.is_identity() for v in variations)
    model = get_model("bookshelf/tall")
    twins = [mesh_arrays(build_mesh(model, "oak", sample_variation(np.random.default_rng(s), 0.0,
                                                                   model))) for s in range(3)]
    for arrays in twins[1:]:
        for a, b in zip(twins[0], arrays, strict=True):
            assert np.array_equal(a, b)


def test_pattern_seed_alone_changes_nothing():
    model = get_model("chair/four_leg")
    a = mesh_arrays(build_mesh(model, "black_grey", Variation()))
    b = mesh_arrays(build_mesh(model, "black_grey", Variation(pattern_seed=99)))
    assert Variation(pattern_seed=99).is_identity()
    for x, y in zip(a, b, strict=True):
        assert np.array_equal(x, y)


@pytest.mark.parametrize("model", MODELS, ids=MODEL_IDS)
def test_build_is_deterministic(model):
    sampled = sample_variation(np.random.default_rng(len(model.name)), 1.0, model)
    for v in (sampled, all_sites_variation(model, 1)):
        first = mesh_arrays(build_mesh(model, model.materials[1].name, v))
        catalog.nominal.cache_clear()  # rebuilds the design from scratch too
        second = mesh_arrays(build_mesh(model, model.materials[1].name, Variation.from_dict(
            v.to_dict())))
        for x, y in zip(first, second, strict=True):
            assert x.dtype == y.dtype and np.array_equal(x, y)


@pytest.mark.parametrize("model", MODELS, ids=MODEL_IDS)
def test_strength_one_makes_every_instance_different(model):
    rng = np.random.default_rng(5)
    meshes = [build_mesh(model, model.materials[0].name, sample_variation(rng, 1.0, model))
              for _ in range(6)]
    signatures = {(m.vertices.tobytes(), m.visual.face_colors.tobytes()) for m in meshes}
    assert len(signatures) == len(meshes)
    identity = build_mesh(model, model.materials[0].name, Variation())
    identity_signature = (identity.vertices.tobytes(), identity.visual.face_colors.tobytes())
    assert identity_signature not in signatures


def test_variation_kinds_and_magnitudes_grow_with_strength():
    model = get_model("desk/pedestal")
    stats = {}
    for strength in (0.1, 0.5, 1.0):
        rng = np.random.default_rng(3)
        vs = [sample_variation(rng, strength, model) for _ in range(400)]
        for v in vs:
            assert not v.is_identity()
            assert max(abs(c) for c in v.colour_shift) <= catalog.MAX_COLOUR_SHIFT * strength
            assert max(abs(s - 1) for s in v.scale) <= catalog.MAX_SCALE_CHANGE * strength + 1e-9
            assert 0 <= v.wear <= catalog.MAX_WEAR_PATCHES
            assert v.sticker in (None, *model.sticker_sites)
            assert v.accessory in (None, *model.accessories)
        stats[strength] = (
            np.mean([max(abs(c) for c in v.colour_shift) for v in vs]),
            np.mean([v.sticker is not None for v in vs]),
            np.mean([v.accessory is not None for v in vs]),
            np.mean([v.wear for v in vs]),
            np.mean([v.scale != (1.0, 1.0, 1.0) for v in vs]),
        )
    for low, high in ((0.1, 0.5), (0.5, 1.0)):
        assert all(h > lo for lo, h in zip(stats[low], stats[high], strict=True)), stats
    assert stats[1.0][1] == pytest.approx(0.5, abs=0.08)  # sticker probability at strength 1
    with pytest.raises(ValueError, match="strength"):
        sample_variation(np.random.default_rng(0), 1.5, model)
    with pytest.raises(ValueError, match="strength"):
        sample_variation(np.random.default_rng(0), -0.1, model)
    with pytest.raises(ValueError, match="strength"):
        sample_variation(np.random.default_rng(0), float("nan"), model)


def test_colour_shift_moves_the_palette_but_not_the_screen():
    model = get_model("monitor/standard")
    shift = (0.1, -0.05, 0.08)
    plain = build_parts(model, "white", Variation())
    shifted = build_parts(model, "white", Variation(colour_shift=shift))
    for a, b in zip(plain, shifted, strict=True):
        if a.role == "screen":
            assert b.rgb == a.rgb
        else:
            expected = np.clip(np.asarray(a.rgb) + shift, 0, 1)
            assert np.asarray(b.rgb) == pytest.approx(expected)


def test_variation_round_trips_through_json():
    for model in MODELS:
        v = sample_variation(np.random.default_rng(len(model.name)), 1.0, model)
        d = json.loads(json.dumps(v.to_dict()))
        assert Variation.from_dict(d) == v
        assert hash(Variation.from_dict(d)) == hash(v)
    assert Variation.from_dict({}) == Variation()
    with pytest.raises(ValueError, match="colour"):
        Variation.from_dict({"color_shift": [0, 0, 0]})


@pytest.mark.parametrize("bad", [
    {"scale": (1.0, 0.0, 1.0)}, {"scale": (1.0, 1.0)}, {"wear": -1}, {"wear": 1.5},
    {"sticker_colour": (2.0, 0.0, 0.0)}, {"colour_shift": (float("nan"), 0.0, 0.0)},
    {"pattern_seed": -3},
])
def test_variation_rejects_bad_values(bad):
    with pytest.raises(ValueError, match="Variation"):
        Variation(**bad)


def test_returned_meshes_and_parts_are_fresh_copies():
    model = get_model("table/dining_rect")
    first = build_mesh(model, "oak", Variation())
    first.vertices[:] = 0.0
    first.visual.face_colors = np.zeros((len(first.faces), 4), dtype=np.uint8)
    parts = build_parts(model, "oak", Variation())
    parts[0].vertices[:] = 5.0
    parts[0].faces[:] = 0
    again = build_mesh(model, "oak", Variation())
    assert again.bounds[1] == pytest.approx((0.8, 0.45, 0.75))
    assert (again.visual.face_colors[:, 3] == 255).all()


def test_geometry_is_the_meshs_triangles_and_bounds():
    """Furnishing measures build_geometry instead of build_mesh's trimesh: the same vertices and
    faces, and the bounds trimesh gives (of the vertices the faces use), for every model."""
    from simgen.catalog import all_models, build_geometry, sample_variation

    rng = np.random.default_rng(11)
    for model in all_models():
        for material in model.materials:
            variation = sample_variation(rng, 1.0, model)
            mesh = build_mesh(model, material.name, variation)
            geometry = build_geometry(model, material.name, variation)
            assert np.array_equal(geometry.vertices, mesh.vertices), model.name
            assert np.array_equal(geometry.faces, mesh.faces), model.name
            assert np.array_equal(geometry.bounds, mesh.bounds), model.name


def test_families_are_every_module_of_the_two_folders_furniture_first():
    from pathlib import Path

    root = Path(catalog.__file__).parent
    expected = [f"{folder}.{p.stem}" for folder in catalog.FAMILY_FOLDERS
                for p in sorted((root / folder).glob("*.py")) if p.stem != "__init__"]
    assert list(catalog.FAMILIES) == expected and len(expected) >= 12
