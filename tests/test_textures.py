"""Procedural textures, UVs, texture kinds and twin texture variation (simgen.render.textures,
simgen.catalog.shapes.box_uv, palette.texture_kind, variation.texture_shift/texture_wear)."""

import json

import numpy as np
import pytest

from simgen import catalog
from simgen.catalog import palette, variation
from simgen.catalog.shapes import box, box_uv
from simgen.pipeline.rooms import get_room_type, room_type_names
from simgen.render import textures
from simgen.render.textures import TILES_PER_TEXTURE, WEAVE_THREADS, texture, texture_kinds

SIZE = 128
PATTERNED = [k for k in texture_kinds() if k != "plain"]


def grey(kind: str, seed: int = 0, size: int = SIZE) -> np.ndarray:
    return texture(kind, seed, size)[..., 0].astype(np.float64)


def power(image: np.ndarray) -> np.ndarray:
    return np.abs(np.fft.fft2(image - image.mean())) ** 2


def anisotropy(image: np.ndarray) -> float:
    """Spectral power near the v-frequency axis (patterns that vary along v: lines along u)
    over the power near the u-frequency axis."""
    p = power(image)
    along_v = p[1:, :2].sum() + p[1:, -1].sum()
    along_u = p[:2, 1:].sum() + p[-1, 1:].sum()
    return along_v / along_u


def test_kinds_match_the_palette_and_every_kind_has_a_tile_size():
    assert texture_kinds() == palette.TEXTURE_KINDS
    assert set(palette.TILE_METRES) == set(texture_kinds())
    assert {get_room_type(n).floor_kind for n in room_type_names()} <= set(texture_kinds())


@pytest.mark.parametrize("kind", texture_kinds())
def test_texture_is_deterministic_per_seed_and_read_only(kind):
    a = texture(kind, 3, 64)
    texture.cache_clear()
    b = texture(kind, 3, 64)
    assert a is not b and np.array_equal(a, b)
    assert a.shape == (64, 64, 4) and a.dtype == np.uint8 and not a.flags.writeable
    if kind != "plain":
        assert not np.array_equal(texture(kind, 4, 64)[..., :3], a[..., :3])


def test_kinds_are_distinct_images():
    images = {k: texture(k, 0, SIZE)[..., 0] for k in texture_kinds()}
    for i, a in enumerate(texture_kinds()):
        for b in texture_kinds()[i + 1:]:
            assert not np.array_equal(images[a], images[b]), (a, b)


@pytest.mark.parametrize("kind", texture_kinds())
def test_detail_is_grey_around_the_neutral_value(kind):
    t = texture(kind, 0, SIZE)
    assert (t[..., 0] == t[..., 1]).all() and (t[..., 1] == t[..., 2]).all()
    assert abs(t[..., 0].mean() - textures.NEUTRAL) < 1.0  # the palette colour on average
    if kind == "plain":
        assert (t[..., 0] == textures.NEUTRAL).all()


@pytest.mark.parametrize("kind", PATTERNED)
def test_textures_tile_seamlessly(kind):
    """The step across the tile's wrap-around edge is like any step inside it."""
    g = grey(kind)
    for axis in (0, 1):
        inner = np.abs(np.diff(g, axis=axis)).mean()
        first = np.take(g, 0, axis=axis)
        last = np.take(g, -1, axis=axis)
        assert np.abs(first - last).mean() < 2.0 * inner + 1.0, (kind, axis)


def test_wood_and_brushed_metal_run_along_u_carpet_and_plaster_are_isotropic():
    assert anisotropy(grey("wood")) > 8.0
    assert anisotropy(grey("metal")) > 20.0
    for kind in ("carpet", "plaster", "fabric", "tiles"):
        assert 0.5 < anisotropy(grey(kind)) < 2.0, kind


def test_wood_rings_have_the_ring_count():
    """|sin|^3 rings: the strongest v-frequency is twice the ring count (warp spreads it a
    little)."""
    p = power(grey("wood"))
    column = p[: SIZE // 2, 0]
    assert abs(int(np.argmax(column)) - 2 * textures.WOOD_RINGS) <= 2


def test_fabric_weave_peaks_at_the_thread_frequency():
    p = power(grey("fabric"))
    fv, fu = np.unravel_index(np.argmax(p), p.shape)
    freqs = sorted((min(fv, SIZE - fv), min(fu, SIZE - fu)))
    assert freqs == [0, WEAVE_THREADS]


def test_tile_grout_repeats_at_the_tile_period():
    g = grey("tiles")
    rows = g.mean(axis=1) - g.mean()
    lags = np.arange(SIZE // 8, 3 * SIZE // 8)  # one period of 4 in the window
    auto = [np.dot(rows, np.roll(rows, lag)) for lag in lags]
    assert lags[int(np.argmax(auto))] == SIZE // TILES_PER_TEXTURE
    grout_rows = np.flatnonzero(rows < rows.min() / 2)  # the darkest rows are grout
    period = SIZE // TILES_PER_TEXTURE
    assert np.all(np.abs(((grout_rows + period // 2) % period) - period // 2) <= 2)


def test_plaster_is_faint_and_carpet_is_fine():
    assert grey("plaster").std() < 0.5 * grey("carpet").std()
    high = lambda g: power(g)[SIZE // 8: SIZE - SIZE // 8].sum() / power(g).sum()  # noqa: E731
    assert high(grey("carpet")) > 5 * high(grey("plaster"))


@pytest.mark.parametrize("kind", texture_kinds())
def test_wear_field_is_uniform_so_a_threshold_marks_that_fraction(kind):
    alpha = texture(kind, 0, SIZE)[..., 3]
    counts = np.bincount(alpha.ravel(), minlength=256)
    assert (counts == SIZE * SIZE // 256).all()
    for w in (0.1, 0.5, 0.9):
        assert (alpha < 255 * w).mean() == pytest.approx(w, abs=1 / 255 + 1e-9)


def test_bad_kind_and_size_are_refused():
    with pytest.raises(ValueError, match="unknown texture kind 'marble'; known: plain, wood"):
        texture("marble")
    with pytest.raises(ValueError, match="power of two in 32..512, got 100"):
        texture("wood", 0, 100)


# --------------------------------------------------------------------------------------------
# UVs


def test_box_uv_keeps_distances_and_puts_u_along_the_longer_side():
    b = box("x", (2.0, 0.5, 0.1), (1.0, 0.0, 0.0))
    uv = box_uv(b.vertices, b.faces, 0.5, shift=(0.25, 0.5))
    corners = b.vertices[b.faces]
    normals = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    for f in range(len(b.faces)):
        axis = int(np.argmax(np.abs(normals[f])))
        rel = corners[f] - b.vertices.min(axis=0)
        if axis == 2:  # top and bottom: u along x (2 m), v along y (0.5 m)
            np.testing.assert_allclose(uv[f], rel[:, [0, 1]] / 0.5 + (0.25, 0.5))
        elif axis == 1:  # front and back: u along x, v along z
            np.testing.assert_allclose(uv[f], rel[:, [0, 2]] / 0.5 + (0.25, 0.5))
        else:  # the ends: u along y (0.5 m, longer than z's 0.1 m)
            np.testing.assert_allclose(uv[f], rel[:, [1, 2]] / 0.5 + (0.25, 0.5))
    assert uv.min() == pytest.approx(0.25) and uv.max() == pytest.approx(0.25 + 2.0 / 0.5)
    with pytest.raises(ValueError, match="positive number of metres"):
        box_uv(b.vertices, b.faces, 0.0)


def test_parts_box_uv_is_box_uv_part_by_part_to_the_bit():
    from simgen.catalog.shapes import parts_box_uv

    model = catalog.get_model("desk/pedestal")
    parts = list(catalog.build_parts(model, model.materials[0].name, catalog.Variation()))
    tiles = [0.3 + 0.1 * (k % 4) for k in range(len(parts))]
    expected = np.concatenate([box_uv(p.vertices, p.faces, t, shift=(0.125, 0.75))
                               for p, t in zip(parts, tiles, strict=True)])
    got = parts_box_uv([p.vertices for p in parts], [p.faces for p in parts], tiles,
                       shift=(0.125, 0.75))
    assert len(parts) > 3
    np.testing.assert_array_equal(got, expected)
    with pytest.raises(ValueError, match="positive number of metres, got nan"):
        parts_box_uv([parts[0].vertices], [parts[0].faces], [float("nan")])


@pytest.mark.parametrize("name", catalog.list_models())
def test_every_catalog_model_has_uvs_in_range(name):
    model = catalog.get_model(name)
    rng = np.random.default_rng(7)
    for material in model.materials:
        for var in (catalog.Variation(), catalog.sample_variation(rng, 1.0, model)):
            surf = textures.model_surface(model, material.name, var, wear=0.5)
            mesh = catalog.build_mesh(model, material.name, var)
            assert len(surf) == len(mesh.faces)
            np.testing.assert_array_equal(surf.colours[::3], mesh.visual.face_colors)
            np.testing.assert_allclose(surf.positions.reshape(-1, 3, 3),
                                       np.asarray(mesh.vertices)[mesh.faces])
            assert np.isfinite(surf.uv).all()
            extent = float(np.max(mesh.bounds[1] - mesh.bounds[0]))
            tiles = np.array([palette.TILE_METRES[texture_kinds()[k]] for k in surf.kinds])
            upper = 1.0 + extent / np.repeat(tiles, 3) + 1e-9
            assert (surf.uv >= -1e-12).all() and (surf.uv <= upper[:, None]).all()
            np.testing.assert_allclose(np.linalg.norm(surf.normals, axis=1), 1.0, atol=1e-6)
            assert ((surf.wear >= 0) & (surf.wear <= 0.5)).all()


# --------------------------------------------------------------------------------------------
# Texture kinds of parts


def test_texture_kind_from_colour_then_role():
    chair = catalog.get_model("chair/four_leg")
    oak = chair.material("oak_burgundy")
    assert palette.texture_kind(oak, "frame") == "wood"  # OAK
    assert palette.texture_kind(oak, "seat") == "fabric"  # upholstery, whatever its colour
    stool = catalog.get_model("chair/stool_back")
    assert palette.texture_kind(stool.material("black_oak"), "seat") == "wood"  # OAK seat
    assert palette.texture_kind(stool.material("chrome_red"), "frame") == "metal"
    assert palette.texture_kind(oak, "sticker") == "plain"
    executive = catalog.get_model("office_chair/executive")
    assert palette.texture_kind(executive.material("black_leather"), "seat") == "plain"
    assert palette.floor_kind("office") == "carpet" and palette.floor_kind("kitchen") == "tiles"


def test_catalog_draws_every_patterned_kind_except_the_floor_ones():
    kinds = set()
    for model in catalog.all_models():
        for material in model.materials:
            surf = textures.model_surface(model, material.name, catalog.Variation())
            kinds |= {texture_kinds()[k] for k in np.unique(surf.kinds)}
    assert {"plain", "wood", "fabric", "metal"} <= kinds


# --------------------------------------------------------------------------------------------
# Twins


def test_twins_share_texture_kinds_but_differ_by_shift_and_wear():
    model = catalog.get_model("desk/straight")
    material = model.materials[0].name
    rng = np.random.default_rng(0)
    twins = [catalog.sample_variation(rng, 0.3, model) for _ in range(6)]
    shifts = {variation.texture_shift(v) for v in twins}
    assert len(shifts) == len(twins)  # every twin starts its grain elsewhere
    bodies = []
    for v in twins:
        surf = textures.model_surface(model, material, v, wear=0.8)
        du, dv = variation.texture_shift(v)
        assert 0.0 <= du < 1.0 and 0.0 <= dv < 1.0
        bodies.append(surf)
        expected = 0.8 * v.wear / catalog.MAX_WEAR_PATCHES
        patterned = surf.kinds != texture_kinds().index("plain")
        np.testing.assert_allclose(np.repeat(patterned, 3) * expected, surf.wear)
    # Same body faces, same kinds: the first faces are the body parts in design order.
    n = min(len(b) for b in bodies)
    for b in bodies[1:]:
        np.testing.assert_array_equal(b.kinds[:n], bodies[0].kinds[:n])


def test_shift_moves_every_body_uv_by_the_same_amount():
    model = catalog.get_model("table/dining_rect")
    material = model.materials[0].name
    plain = catalog.Variation()
    shifted = catalog.Variation(colour_shift=(0.01, 0.0, -0.02))
    a = textures.model_surface(model, material, plain)
    b = textures.model_surface(model, material, shifted)
    np.testing.assert_array_equal(a.kinds, b.kinds)
    np.testing.assert_allclose(b.uv - a.uv, np.tile(variation.texture_shift(shifted),
                                                    (len(a.uv), 1)), atol=1e-9)


def test_identity_twins_are_identical_and_carry_no_wear():
    model = catalog.get_model("chair/four_leg")
    rng = np.random.default_rng(1)
    a, b = (catalog.sample_variation(rng, 0.0, model) for _ in range(2))
    assert variation.texture_shift(a) == (0.0, 0.0) and variation.texture_wear(a, 1.0) == 0.0
    sa = textures.model_surface(model, "oak_burgundy", a, wear=1.0)
    sb = textures.model_surface(model, "oak_burgundy", b, wear=1.0)
    for field in ("positions", "colours", "uv", "wear", "kinds"):
        np.testing.assert_array_equal(getattr(sa, field), getattr(sb, field))
    assert not sa.wear.any()


def test_texture_seed_is_stable_and_wear_amount_is_checked():
    v = catalog.Variation(colour_shift=(0.05, 0.0, 0.0), wear=2, pattern_seed=11)
    assert variation.texture_seed(v) == variation.texture_seed(catalog.Variation.from_dict(
        v.to_dict()))
    assert variation.texture_seed(v) != variation.texture_seed(
        catalog.Variation(colour_shift=(0.05, 0.0, 0.0), wear=2, pattern_seed=12))
    assert variation.texture_wear(v, 0.5) == pytest.approx(0.5 * 2 / catalog.MAX_WEAR_PATCHES)
    with pytest.raises(ValueError, match=r"wear amount must be in \[0, 1\]"):
        variation.texture_wear(v, 1.5)


# --------------------------------------------------------------------------------------------
# Surfaces


def test_surface_transform_and_split_by_kind():
    b = box("x", (1.0, 2.0, 3.0), (0.0, 0.0, 0.0))
    surf = textures.surface(b.vertices, b.faces, (0.2, 0.4, 0.6), "wood", 0.8, wear=0.25)
    pose = np.eye(4)
    pose[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]
    pose[:3, 3] = (5.0, 1.0, 0.0)
    moved = surf.transformed(pose)
    np.testing.assert_allclose(moved.positions, surf.positions @ pose[:3, :3].T + pose[:3, 3])
    np.testing.assert_allclose(moved.normals, surf.normals @ pose[:3, :3].T, atol=1e-12)
    np.testing.assert_array_equal(moved.uv, surf.uv)  # texture stays on the object
    other = textures.surface(b.vertices, b.faces, (1.0, 1.0, 1.0), "plain", 1.0)
    both = textures.concatenate([surf, other])
    parts = both.by_kind()
    assert list(parts) == ["plain", "wood"]
    np.testing.assert_array_equal(parts["wood"].positions, surf.positions)
    assert (parts["wood"].colours[:, :3] == np.round(np.array([0.2, 0.4, 0.6]) * 255)).all()
    with pytest.raises(ValueError, match=r"wear must be in \[0, 1\]"):
        textures.surface(b.vertices, b.faces, (1, 1, 1), "wood", 1.0, wear=2.0)


def test_parts_surface_is_the_concatenated_part_surfaces_to_the_bit():
    a = box("x", (1.0, 2.0, 3.0), (0.0, 0.0, 0.0))
    b = box("y", (0.4, 0.5, 0.1), (2.0, 0.0, 1.0))
    specs = [(a, (0.2, 0.4, 0.6), "wood", 0.8, 0.25), (b, (1.0, 1.0, 1.0), "plain", 1.0, 0.0),
             (a, (0.9, 0.1, 0.3), "fabric", 0.35, 0.5)]
    shift = (0.3, 0.7)
    expected = textures.concatenate([textures.surface(m.vertices, m.faces, rgb, kind, tile,
                                                      shift, wear)
                                     for m, rgb, kind, tile, wear in specs])
    got = textures.parts_surface([textures.Part(m.vertices, m.faces, rgb, kind, tile, wear)
                                  for m, rgb, kind, tile, wear in specs], shift)
    for name in ("positions", "normals", "colours", "uv", "wear", "kinds"):
        np.testing.assert_array_equal(getattr(got, name), getattr(expected, name), err_msg=name)
    with pytest.raises(ValueError, match="unknown texture kind 'velvet'"):
        textures.parts_surface([textures.Part(a.vertices, a.faces, (1, 1, 1), "velvet", 1.0)])

# --------------------------------------------------------------------------------------------
# Rendering: textures reach the colour only


LIGHTING = {"profile": "bright", "ambient": 0.4, "colour": [1, 1, 1], "lights": {0: 5.0}}


def one_room_renderers(light=(2.5, 2.0, 2.65), **looks):
    from simgen.io.dataset import CameraModel
    from simgen.pipeline.layout import make_walls
    from simgen.pipeline.light import CeilingLight
    from simgen.render.renderer import SceneRenderer
    from simgen.scene import FloorPlan, Instance, Rect, Room

    rooms = [Room(0, "office", Rect(0, 0, 5, 4), 2.8)]
    plan = FloorPlan(tuple(rooms), (), tuple(make_walls(rooms, [], 0.1)), 0.1)
    model = catalog.get_model("desk/straight")
    pose = np.eye(4)
    pose[:3, 3] = (2.5, 2.0, 0.0)
    var = catalog.Variation(colour_shift=(0.02, 0.0, -0.01), wear=3, pattern_seed=5)
    desk = Instance(1, "desk", model.name, "oak_black", var.to_dict(), 0, pose)
    colours = {"office": ((0.5, 0.5, 0.5), (0.8, 0.8, 0.8))}
    lights = [CeilingLight(0, 0, tuple(light))]
    cam = CameraModel.from_fov(160, 120, 60.0)
    return SceneRenderer(plan, [desk], colours, lights, cam, **looks)


@pytest.fixture(scope="module")
def flat_and_textured():
    from simgen.geometry import camera_pose_look

    poses = [camera_pose_look(np.array([0.8, 2.0, 1.3]), yaw=0.0, pitch=-0.35),
             camera_pose_look(np.array([4.2, 0.8, 1.5]), yaw=2.4, pitch=-0.6)]
    frames = {}
    for name, looks in (("flat", {}), ("textured", {"textured": True, "wear": 1.0})):
        r = one_room_renderers(**looks)
        frames[name] = [r.render(p, LIGHTING) for p in poses]
        r.close()
    return frames


def test_textures_change_colour_only(flat_and_textured):
    for flat, tex in zip(flat_and_textured["flat"], flat_and_textured["textured"], strict=True):
        np.testing.assert_array_equal(flat.instance, tex.instance)
        np.testing.assert_array_equal(flat.depth, tex.depth)
        assert flat.visible == tex.visible
        assert not np.array_equal(flat.rgb, tex.rgb)


def _pairs(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Horizontally and vertically adjacent pixel pairs with both pixels in `mask`."""
    h, w = mask.shape
    idx = np.arange(h * w).reshape(h, w)
    a = np.concatenate([idx[:, :-1][mask[:, :-1] & mask[:, 1:]], idx[:-1][mask[:-1] & mask[1:]]])
    b = np.concatenate([idx[:, 1:][mask[:, :-1] & mask[:, 1:]], idx[1:][mask[:-1] & mask[1:]]])
    return a, b


def test_textured_surfaces_vary_where_flat_ones_are_smooth(flat_and_textured):
    """Mean squared step between neighbouring pixels inside a face: ~0 on a flat colour (its
    Lambert shading changes slowly), clearly not 0 on a textured one. Pairs straddling a face
    edge (a jump in the flat image) are left out of both."""
    flat, tex = flat_and_textured["flat"][1], flat_and_textured["textured"][1]
    floor = (flat.instance == 0) & (flat.depth > 0)
    floor[: floor.shape[0] // 2] = False  # well below the camera: floor
    desk = flat.instance == 1
    g_flat = flat.rgb.astype(np.float64).mean(axis=2).ravel()
    g_tex = tex.rgb.astype(np.float64).mean(axis=2).ravel()
    for mask, least in ((floor, 500), (desk, 200)):
        assert mask.sum() > least
        a, b = _pairs(mask)
        inside = np.abs(g_flat[a] - g_flat[b]) <= 2  # the flat image is smooth here
        assert inside.mean() > 0.8
        flat_var = np.mean((g_flat[a] - g_flat[b])[inside] ** 2)
        tex_var = np.mean((g_tex[a] - g_tex[b])[inside] ** 2)
        assert flat_var < 1.0
        assert tex_var > 3.0 and tex_var > 5 * flat_var


def test_texturing_keeps_the_mean_colour(flat_and_textured):
    """The detail factor averages 1, so a textured surface keeps its palette colour on average
    (the worn fraction moves it towards grey: compare unworn structure)."""
    flat, tex = flat_and_textured["flat"][0], flat_and_textured["textured"][0]
    walls = (flat.instance == 0) & (flat.depth > 0)
    diff = tex.rgb[walls].astype(float).mean(axis=0) - flat.rgb[walls].astype(float).mean(axis=0)
    assert np.abs(diff).max() < 4.0


def test_wear_shows_on_the_worn_fraction():
    """Full wear (the highest wear count, materials.wear = 1) against none on the same instance:
    the worn part of the desk's oak top moves towards grey; the structure does not change."""
    from simgen.geometry import camera_pose_look

    pose = camera_pose_look(np.array([2.5, 0.9, 1.6]), yaw=np.pi / 2, pitch=-0.9)
    frames = []
    for wear in (0.0, 1.0):
        r = one_room_renderers(textured=True, wear=wear)
        frames.append(r.render(pose, LIGHTING))
        r.close()
    unworn, worn = frames
    desk = unworn.instance == 1
    changed = np.abs(worn.rgb.astype(int) - unworn.rgb.astype(int)).max(axis=2) > 3
    share = changed[desk].mean()
    expected = 3 / catalog.MAX_WEAR_PATCHES  # wear 3 of 5 at materials.wear = 1
    assert 0.25 * expected < share < 1.2 * expected
    assert not changed[unworn.instance == 0].any()


def test_light_view_projection_looks_down_from_the_light():
    from simgen.render.shadows import SHADOW_HALF_ANGLE, light_view_projection

    light = np.array([2.0, 1.0, 2.6])
    clip = light_view_projection(light)

    def ndc(p):
        q = clip @ np.r_[p, 1.0]
        return q[:3] / q[3]

    np.testing.assert_allclose(ndc([2.0, 1.0, 0.0])[:2], 0.0, atol=1e-12)  # straight below
    edge = light + np.array([2.6 * np.tan(SHADOW_HALF_ANGLE), 0.0, -2.6])  # on the cone's edge
    assert ndc(edge)[0] == pytest.approx(1.0)
    assert ndc([2.0, 3.0, 0.0])[1] > 0  # world +y is the map's +y
    assert ndc([2.0, 1.0, 0.0])[2] > ndc([2.0, 1.0, 1.0])[2]  # farther below is deeper


def test_shadows_darken_the_floor_behind_the_desk_and_nothing_else():
    """A light at (1, 2, 2.65) west of the desk (x 1.8..3.2, y 1.65..2.35, top at 0.74 m): its
    top throws a shadow on the floor up to x = 1 + 2.2 * 2.65 / 1.91 = 4.05 beyond the desk.
    With shadows that floor gets ambient light only (0.05 against about 0.35 from the light);
    floor beside it keeps its light; ids and depth are unchanged."""
    from simgen.geometry import camera_pose_look
    from simgen.io.dataset import CameraModel

    pose = camera_pose_look(np.array([4.6, 2.0, 1.5]), yaw=np.pi, pitch=-0.9)
    frames = {}
    for shadows in (False, True):
        r = one_room_renderers(light=(1.0, 2.0, 2.65), textured=True, shadows=shadows)
        frames[shadows] = r.render(pose, dict(LIGHTING, ambient=0.05, lights={0: 20.0}))
        r.close()
    lit, shaded = frames[False], frames[True]
    np.testing.assert_array_equal(lit.instance, shaded.instance)
    np.testing.assert_array_equal(lit.depth, shaded.depth)
    camera = CameraModel.from_fov(160, 120, 60.0)
    v, u = np.mgrid[0:camera.height, 0:camera.width]
    rays = np.stack([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy,
                     np.ones(u.shape)], axis=-1)
    points = (rays * lit.depth[..., None]) @ pose[:3, :3].T + pose[:3, 3]
    x, y = points[..., 0], np.abs(points[..., 1] - 2.0)
    floor = (lit.instance == 0) & (lit.depth > 0) & (np.abs(points[..., 2]) < 1e-3)
    behind = floor & (x > 3.35) & (x < 3.9)
    shadow = behind & (y < 0.3)  # inside the shadow of the top (half width 0.35 * 1.39)
    beside = behind & (y > 0.8) & (y < 1.5)
    assert shadow.sum() > 30 and beside.sum() > 30
    grey = lambda f, m: f.rgb[m].astype(float).mean()  # noqa: E731
    assert grey(shaded, shadow) < 0.6 * grey(lit, shadow)  # ambient only: sqrt(0.05 / 0.4)
    assert abs(grey(shaded, beside) - grey(lit, beside)) < 1.5


# --------------------------------------------------------------------------------------------
# Preset and flags


def test_materials_preset_section_and_bad_values():
    from simgen.config import MaterialsConfig, load_preset, validate_preset
    from simgen.errors import UserError

    preset = load_preset("default")
    assert preset.materials == MaterialsConfig()
    from dataclasses import replace

    for field, value, message in (("texture_size", 100, "materials.texture_size: 100 must be a "
                                                        "power of two"),
                                  ("wear", 1.5, "materials.wear"),
                                  ("wear", float("nan"), "materials.wear")):
        bad = replace(preset, materials=replace(preset.materials, **{field: value}))
        with pytest.raises(UserError, match=message.replace(".", r"\.")) as err:
            validate_preset(bad)
        assert "\n" not in str(err.value)


def test_textures_flag_overrides_the_preset():
    from simgen.cli import build_request, make_parser

    parser = make_parser()
    base = ["build", "--rooms", "1", "--frames", "4", "--size", "64x48"]
    for flags, want in (([], True), (["--textures"], True), (["--no-textures"], False)):
        preset, _ = build_request(parser.parse_args(base + flags))
        assert preset.materials.textures is want
        assert preset.materials.shadows is False
    preset, _ = build_request(parser.parse_args(base + ["--textures", "--shadows"]))
    assert preset.materials.textures and preset.materials.shadows


def test_tiny_textured_build_changes_rgb_only(tmp_path):
    from dataclasses import replace

    from simgen.config import BuildOptions, load_preset
    from simgen.pipeline.build import build

    opts = BuildOptions(rooms=1, seed=2, sequences=1, frames=4, width=64, height=48)
    preset = load_preset("default")
    outs = {}
    for textured in (False, True):
        out = tmp_path / f"t{int(textured)}"
        build(replace(preset, materials=replace(preset.materials, textures=textured)), opts, out,
              progress=False, log=lambda s: None)
        outs[textured] = out
    flat, tex = outs[False] / "seq_00", outs[True] / "seq_00"
    scene = json.loads((outs[True] / "scene.json").read_text())
    assert scene["config"]["preset"]["materials"]["textures"] is True
    rgb_differs = 0
    for f in sorted((flat / "rgb").glob("*.png")):
        for sub in ("depth", "instance"):
            assert (flat / sub / f.name).read_bytes() == (tex / sub / f.name).read_bytes()
        rgb_differs += f.read_bytes() != (tex / "rgb" / f.name).read_bytes()
    assert rgb_differs == 4


def test_bad_materials_section_is_one_line_exit_2_and_writes_nothing(tmp_path, capsys):
    from simgen.cli import main
    from simgen.config import PRESET_DIR

    text = (PRESET_DIR / "default.toml").read_text()
    bad = tmp_path / "bad.toml"
    bad.write_text(text + "\n[materials]\ntextures = true\nwear = 2.0\n")
    out = tmp_path / "out"
    rc = main(["build", "--preset", str(bad), "--out", str(out), "--rooms", "1", "--frames", "2",
               "--size", "64x48", "--quiet"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and not out.exists() and not list(tmp_path.glob(".out*"))
    assert err.count("\n") == 0 and "materials.wear" in err and "2.0" in err


# --------------------------------------------------------------------------------------------
# The atlas the renderer samples


def test_atlas_cells_hold_each_tile_inside_a_wrapped_gutter():
    size = 64
    image = textures.atlas(size)
    gutter = int(textures.ATLAS_GUTTER * size)
    pitch = size + 2 * gutter
    assert image.shape == (textures.ATLAS_ROWS * pitch, textures.ATLAS_COLUMNS * pitch, 4)
    assert len(texture_kinds()) <= textures.ATLAS_ROWS * textures.ATLAS_COLUMNS
    for k, kind in enumerate(texture_kinds()):
        row, col = divmod(k, textures.ATLAS_COLUMNS)
        cell = image[row * pitch:(row + 1) * pitch, col * pitch:(col + 1) * pitch]
        tile = texture(kind, 0, size)
        np.testing.assert_array_equal(cell[gutter:gutter + size, gutter:gutter + size], tile)
        np.testing.assert_array_equal(cell[:gutter, gutter:gutter + size], tile[-gutter:])
        np.testing.assert_array_equal(cell[gutter:gutter + size, :gutter], tile[:, -gutter:])


def test_encoded_uvs_decode_to_the_kind_and_the_same_place_on_the_tile():
    model = catalog.get_model("sofa/two_seat")
    var = catalog.Variation(colour_shift=(0.03, 0.0, 0.0), wear=1, pattern_seed=4)
    surf = textures.model_surface(model, model.materials[0].name, var)
    enc = textures.encode_uv(surf).astype(np.float64).reshape(-1, 3, 2)
    kind = np.floor(enc[..., 0] / textures.KIND_STRIDE)
    assert (kind == surf.kinds[:, None]).all()
    local = enc - np.stack([kind * textures.KIND_STRIDE, np.zeros_like(kind)], axis=-1)
    assert (local.min(axis=1) >= 0).all() and (local.min(axis=1) < 1).all()
    # Moved by whole tiles, the same for a triangle's corners (float32 at u ~ 6 * 256: 2e-4).
    moved = local - surf.uv.reshape(-1, 3, 2)
    np.testing.assert_allclose(moved, np.round(moved), rtol=0, atol=1e-3)
    np.testing.assert_allclose(moved, np.repeat(moved[:, :1], 3, axis=1), rtol=0, atol=1e-3)


def test_shader_uses_the_atlas_constants():
    from simgen.render.renderer import FRAGMENT_SHADER

    source = FRAGMENT_SHADER.read_text()
    for name in ("ATLAS_COLUMNS", "ATLAS_ROWS", "ATLAS_GUTTER", "KIND_STRIDE"):
        assert f"const float {name} = {float(getattr(textures, name))};" in source, name
