"""Stage 2: furniture and clutter. Rule-based placement per room (rows of desks, chairs at
tables and desks, storage against walls), then the room's clutter (keyboards in front of
monitors, mugs near seats, books on shelves and cabinets, frames and clocks on walls, baskets and
bags on the floor), each rule laid out by an arrangement from simgen.pipeline.arrangements, after
the rows of upright books in the bookshelves (simgen.pipeline.shelf_rows). A 2-D
footprint + height-interval check keeps floor and wall objects apart; objects on supports keep
clear world boxes (simgen.pipeline.clutter) and start a few centimetres above their support, for the
settle stage to drop them with pybullet."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from shapely.geometry import Polygon, box
from shapely.ops import unary_union

from simgen import catalog
from simgen.config import FurnitureRule, Preset, RoomProgram
from simgen.geometry import pose_from_xy_yaw
from simgen.pipeline import arrangements as arr
from simgen.pipeline.clutter import (
    Placed,
    Surface,
    collides,
    fits_on_wall,
    footprint_of,
    place_on_surface,
    surfaces_named,
    surfaces_of,
    wall_mounted_height,
    wall_reach,
    world_aabb,
)
from simgen.pipeline.randomise import SceneLook, instance_variation
from simgen.pipeline.shelf_rows import (
    UPRIGHT_BOOK,
    RowBook,
    book_variation,
    instance_book_rows,
    row_books,
)
from simgen.scene import Door, FloorPlan, Instance, Rect, Room

__all__ = ["Asked", "Placed", "RoomFurnisher", "Shortfall", "collides", "footprint_fits",
           "footprint_of", "furnish", "furnish_room", "furnish_with_shortfalls",
           "keep_doors_reachable", "renumber", "world_aabb"]

DOOR_KEEPOUT_DEPTH = 1.0  # free floor in front of each door, metres
WALL_GAP = 0.02
MAX_TRIES = 60
WALL_CANDIDATES = 24  # candidate spots per wall item, the most open one wins

CLASS_COLOURS = {  # preview colours, stable per class
    "chair": (0.12, 0.47, 0.71), "office_chair": (1.0, 0.5, 0.05), "table": (0.17, 0.63, 0.17),
    "desk": (0.84, 0.15, 0.16), "sofa": (0.58, 0.4, 0.74), "bed": (0.55, 0.34, 0.29),
    "bookshelf": (0.89, 0.47, 0.76), "cabinet": (0.5, 0.5, 0.5), "monitor": (0.74, 0.74, 0.13),
    "lamp": (0.09, 0.75, 0.81), "plant": (0.2, 0.8, 0.3), "bin": (0.3, 0.3, 0.3),
}
CLUTTER_COLOUR = (0.62, 0.55, 0.45)  # preview colour of every other class


@dataclass(frozen=True)
class Asked:
    """What one rule asked of a room: `count` instances as drawn (None: nothing to place them
    on, so no count was drawn), `minimum` the fewest its count range allows, and why an instance
    that is missing found no place."""

    count: int | None
    minimum: int
    reason: str


@dataclass(frozen=True)
class Shortfall:
    """A rule of one room that placed fewer instances than the least its count range allows (a
    draw above the minimum that does not all fit is a scene the preset allows: not reported)."""

    room: int
    room_type: str
    cls: str
    asked: int | None
    minimum: int
    placed: int
    reason: str

    def message(self) -> str:
        if self.asked is None:
            asked = f"at least {self.minimum}"
        elif self.asked != self.minimum:
            asked = f"{self.asked} (at least {self.minimum})"
        else:
            asked = str(self.asked)
        return (f"placed {self.placed} of {asked} {self.cls} in room {self.room} "
                f"({self.room_type}): {self.reason}")

    def to_dict(self) -> dict:
        """The build summary's record: room, class, asked (null: none drawn), minimum, placed, why."""
        return {"room": self.room, "class": self.cls, "asked": self.asked,
                "minimum": self.minimum, "placed": self.placed, "reason": self.reason}


def footprint_fits(size: tuple[float, float], area: tuple[float, float]) -> bool:
    """False when a w x d footprint cannot fit in a W x D rectangle at any turn: its short side
    is longer than the rectangle's, or its diagonal longer than the rectangle's diagonal (a
    necessary test, not a sufficient one)."""
    return min(size) <= min(area) and np.hypot(*size) <= np.hypot(*area)


def door_keepouts(room: Room, doors: list[Door]) -> list[Polygon]:
    zones = []
    for d in doors:
        if room.id not in d.rooms:
            continue
        x, y = d.centre
        h = d.width / 2 + 0.2
        k = DOOR_KEEPOUT_DEPTH
        if d.axis == "x":
            zones.append(box(x - k, y - h, x + k, y + h))
        else:
            zones.append(box(x - h, y - k, x + h, y + k))
    return zones


def _upright_box(pose: np.ndarray, size: tuple[float, float, float]) -> Polygon:
    w, d, _ = size
    corners = np.array([[-w / 2, -d / 2, 0, 1], [w / 2, -d / 2, 0, 1], [w / 2, d / 2, 0, 1],
                        [-w / 2, d / 2, 0, 1]]) @ pose.T
    return Polygon(corners[:, :2])


class RoomFurnisher:
    """Places the furniture and clutter of one room; holds the partial state while the rules
    run."""

    def __init__(self, room: Room, plan: FloorPlan, preset: Preset, rng: np.random.Generator,
                 next_id: int, look: SceneLook | None = None):
        self.room = room
        self.preset = preset
        self.rng = rng
        self.look = look
        self.next_id = next_id
        self.walls: Rect = room.rect.inset(plan.wall_thickness / 2)
        self.walls_poly = box(self.walls.x0, self.walls.y0, self.walls.x1, self.walls.y1)
        self.wall_reach = wall_reach(self.walls_poly)
        self.inner: Rect = room.rect.inset(plan.wall_thickness / 2 + WALL_GAP)
        self.inner_poly = box(self.inner.x0, self.inner.y0, self.inner.x1, self.inner.y1)
        self.keepout = unary_union(door_keepouts(room, list(plan.doors)))
        self.placed: list[Placed] = []
        self.by_class: dict[str, list[Placed]] = {}
        self.by_id: dict[int, Placed] = {}
        self.seat_target: dict[int, Placed] = {}  # seat id -> the table or desk it faces
        self.site = arr.FloorSite(rng, self.inner, self._fits_box)

    # --- model choice ---------------------------------------------------------------------

    def choose_models(self, rule: FurnitureRule) -> list[tuple[catalog.ModelSpec, str]]:
        models = [m for m in catalog.models_of(rule.cls) if m.name != UPRIGHT_BOOK]
        kind = arr.get_arrangement(rule.arrangement).kind
        if rule.on is not None or kind == "surface":
            fitting = [m for m in models if m.placement == "surface"]
        elif kind == "wall":
            fitting = [m for m in models if m.placement == "wall_mounted"]
        elif kind == "floor":
            fitting = [m for m in models if m.placement not in ("surface", "wall_mounted")]
        else:
            fitting = [m for m in models if m.placement != "surface"]
        fitting = fitting or models
        n = min(rule.models, len(fitting))
        picks = self.rng.choice(len(fitting), size=n, replace=False)
        out = []
        for i in picks:
            m = fitting[int(i)]
            out.append((m, m.materials[int(self.rng.integers(len(m.materials)))].name))
        return out

    def make_candidate(self, model: catalog.ModelSpec, material: str
                       ) -> tuple[catalog.Geometry, dict]:
        variation = instance_variation(self.look, self.rng, self.preset.twin_variation, model, material)
        return catalog.build_geometry(model, material, variation), variation.to_dict()

    # --- acceptance -----------------------------------------------------------------------

    def fits_floor(self, fp: Polygon, z0: float, z1: float) -> bool:
        return (self.inner_poly.contains(fp) and fp.intersection(self.keepout).area < 1e-6
                and not collides(fp, z0, z1, self.placed))

    def _fits_box(self, pose: np.ndarray, size: tuple[float, float, float]) -> bool:
        return self.fits_floor(_upright_box(pose, size), 0.0, size[2])

    def accept(self, model: catalog.ModelSpec, material: str, mesh: catalog.Geometry,
               variation: dict, pose: np.ndarray, on: Surface | None = None) -> Placed:
        fp, z0, z1 = footprint_of(mesh, pose)
        inst = Instance(self.next_id, model.cls, model.name, material, variation, self.room.id,
                        pose, world_aabb(mesh, pose), None if on is None else on.support,
                        CLASS_COLOURS.get(model.cls, CLUTTER_COLOUR),
                        None if on is None else on.name)
        self.next_id += 1
        placed = Placed(inst, fp, z0, z1, mesh.bounds.copy(), surfaces_of(inst, mesh))
        self.placed.append(placed)
        self.by_class.setdefault(model.cls, []).append(placed)
        self.by_id[inst.id] = placed
        return placed

    def try_poses(self, model, material, poses) -> Placed | None:
        """Place one instance at the first candidate pose that fits (floor objects)."""
        mesh, variation = self.make_candidate(model, material)
        for pose in poses:
            fp, z0, z1 = footprint_of(mesh, pose)
            if self.fits_floor(fp, z0, z1):
                return self.accept(model, material, mesh, variation, pose)
        return None

    # --- rules ----------------------------------------------------------------------------

    def apply(self, rule: FurnitureRule, density: float = 1.0) -> Asked:
        """Place the rule's instances; how many it asked for and why a missing one is missing."""
        choices = self.choose_models(rule)
        placement = choices[0][0].placement
        if rule.arrangement == "auto" and rule.on is not None:
            arrangement = arr.get_arrangement("scatter")
        elif rule.arrangement == "auto" and rule.per is not None and placement == "seat":
            return Asked(*self.apply_seats(rule, choices), f"no free floor beside its {rule.per}")
        elif (rule.arrangement == "auto"
              and arr.get_arrangement(arr.resolve_auto(placement, 0)).kind == "floor"):
            minimum, count = self.minimum_for(rule, density), self.count_for(rule, density)
            # three or more desks stand in rows
            self.apply_floor(choices, arr.get_arrangement(arr.resolve_auto(placement, count)),
                             count)
            return Asked(count, minimum, self.floor_reason(choices))
        else:
            arrangement = arr.get_arrangement(arr.resolve_auto(placement, 0)
                                              if rule.arrangement == "auto" else rule.arrangement)
        if arrangement.kind == "surface":
            return self.apply_on(rule, choices, arrangement, density)
        minimum = self.minimum_for(rule, density)
        if arrangement.kind == "wall":
            return Asked(self.apply_wall_mounted(rule, choices, arrangement, density), minimum,
                         "no free stretch of wall left")
        count = self.count_for(rule, density)
        self.apply_floor(choices, arrangement, count)
        return Asked(count, minimum, self.floor_reason(choices))

    def floor_reason(self, choices) -> str:
        """Why a floor rule's instance found no spot: a model larger than the room's free floor,
        or the floor taken."""
        w, d = (self.inner.x1 - self.inner.x0), (self.inner.y1 - self.inner.y0)
        for model, _ in choices:
            if not footprint_fits(model.size[:2], (w, d)):
                return (f"{model.name} ({model.size[0]:g} x {model.size[1]:g} m) is larger than "
                        f"the room's free floor ({w:.2f} x {d:.2f} m)")
        return "no more free floor"

    def draw_count(self, rule: FurnitureRule, density: float = 1.0) -> int:
        """One draw of the rule's count; a room-level count (no `per`) is scaled by `density`
        (rounded at random, unbiased). A count per instance is never scaled: it is how many
        each desk or seat gets."""
        n = int(self.rng.integers(rule.count[0], rule.count[1] + 1))
        if density != 1.0 and rule.per is None:
            n = int(np.floor(n * density + self.rng.random()))
        return n

    def minimum_for(self, rule: FurnitureRule, density: float = 1.0) -> int:
        """The fewest instances `count_for` can ask for now (it draws nothing)."""
        if rule.per is not None:
            return rule.count[0] * len(self.by_class.get(rule.per, []))
        return rule.count[0] if density == 1.0 else int(np.floor(rule.count[0] * density))

    def count_for(self, rule: FurnitureRule, density: float = 1.0) -> int:
        if rule.per is not None:
            return sum(self.draw_count(rule) for _ in self.by_class.get(rule.per, []))
        return self.draw_count(rule, density)

    def apply_floor(self, choices, arrangement: arr.Arrangement, count: int) -> None:
        if arrangement.slots:
            placed = 0
            for pose in arrangement.poses(self.site, choices[0][0].size, MAX_TRIES):
                if placed == count:
                    break
                model, material = choices[placed % len(choices)]
                placed += self.try_poses(model, material, [pose]) is not None
            return
        for k in range(count):
            model, material = choices[k % len(choices)]
            self.try_poses(model, material, arrangement.poses(self.site, model.size, MAX_TRIES))

    def apply_seats(self, rule: FurnitureRule, choices) -> tuple[int, int]:
        """Chairs facing their table or desk: in front of a desk, around a table. Returns how
        many seats it tried to place (the slots it had) and the fewest the count allows there."""
        per_target = int(self.rng.integers(rule.count[0], rule.count[1] + 1))
        k = minimum = 0
        for target in list(self.by_class.get(rule.per, [])):
            (tx0, ty0, _), (tx1, ty1, _) = target.local_bounds
            is_desk = target.instance.cls == "desk"
            # Slots in the target frame: (x, y, facing yaw in the target frame).
            if is_desk:
                slots = [((tx0 + tx1) / 2, ty1, -np.pi / 2)]
            else:
                slots = _table_slots(tx0, tx1, ty0, ty1, per_target)
            minimum += min(rule.count[0], len(slots))
            for sx, sy, toward in slots[:per_target]:
                model, material = choices[k % len(choices)]
                k += 1
                mesh, variation = self.make_candidate(model, material)
                (cx0, cy0, _), (cx1, cy1, _) = mesh.bounds
                half_depth = (cy1 - cy0) / 2
                for gap in (0.08, 0.15, 0.25, 0.35):
                    # Chair front (+y) must face the target: yaw so that +y points along
                    # `toward + pi` (from the chair back to the target).
                    out_dir = np.array([np.cos(toward + np.pi), np.sin(toward + np.pi)])
                    local = np.array([sx, sy]) + out_dir * (gap + half_depth)
                    yaw_local = toward + np.pi / 2 + np.pi + float(self.rng.normal(0, 0.12))
                    pose = target.instance.pose @ pose_from_xy_yaw(local[0], local[1], 0.0,
                                                                   yaw_local)
                    pose[2, 3] = 0.0
                    fp, z0, z1 = footprint_of(mesh, pose)
                    if self.fits_floor(fp, z0, z1):
                        seat = self.accept(model, material, mesh, variation, pose)
                        self.seat_target[seat.instance.id] = target
                        break
        return k, minimum

    def surface_targets(self, rule: FurnitureRule, arrangement: arr.Arrangement, density: float
                        ) -> tuple[list[tuple[Surface, arr.Anchor | None]], int]:
        """(surface, anchor) for every instance the rule asks for, in order, and the fewest
        instances the rule's count allows on the surfaces it found."""
        out: list[tuple[Surface, arr.Anchor | None]] = []
        groups = 0  # anchors or supports that each get a count of their own
        if arrangement.needs_anchor == "per":
            for anchor in list(self.by_class.get(rule.per or "", [])):
                if anchor.instance.support is not None:
                    holder = self.by_id.get(anchor.instance.support)
                else:
                    holder = self.seat_target.get(anchor.instance.id)
                if holder is None or (rule.on is not None and holder.instance.cls != rule.on):
                    continue
                # the surface the anchor stands on (a chair's table: its top), if of the kind
                named = {s.name: s for s in surfaces_named(holder.surfaces, rule.surface)}
                surface = named.get(anchor.instance.surface or "top")
                if surface is None:
                    continue
                x, y, yaw = surface.to_local(anchor.instance.pose)
                a = arr.Anchor(x, y, yaw, tuple(float(v) for v in np.max(
                    np.abs(anchor.local_bounds[:, :2]), axis=0)))
                out += [(surface, a)] * self.draw_count(rule)
                groups += 1
            return out, rule.count[0] * groups
        # Every surface of the rule's kind on every support, each drawn as often as the rest.
        surfaces = [surface for p in self.by_class.get(rule.on or "", [])
                    for surface in surfaces_named(p.surfaces, rule.surface)]
        if not surfaces:
            return out, 0 if rule.per is not None else self.minimum_for(rule, density)
        if rule.per is not None:
            for support in self.by_class.get(rule.on or "", []):
                named = surfaces_named(support.surfaces, rule.surface)
                groups += bool(named)
                for _ in range(self.draw_count(rule) if named else 0):
                    out.append((named[int(self.rng.integers(len(named)))], None))
            return out, rule.count[0] * groups
        n = self.draw_count(rule, density)
        out = [(surfaces[int(self.rng.integers(len(surfaces)))], None) for _ in range(n)]
        return out, self.minimum_for(rule, density)

    def apply_on(self, rule: FurnitureRule, choices, arrangement: arr.Arrangement,
                 density: float) -> Asked:
        targets, minimum = self.surface_targets(rule, arrangement, density)
        on = rule.on or "support"
        if not targets and minimum > 0:  # nothing to stand on, so no count was drawn
            there = "stands in the room" if not self.by_class.get(rule.on or "") else \
                f"in the room has a {rule.surface}"
            return Asked(None, minimum, f"no {on} {there}")
        for k, (surface, anchor) in enumerate(targets):
            surface = self.without_accessory(self.by_id[surface.support]).surfaces[surface.name]
            model, material = choices[k % len(choices)]
            mesh, variation = self.make_candidate(model, material)
            self.place_on(surface, model, material, mesh, variation,
                          arrangement.poses(arr.SurfaceSite(self.rng, surface.rect, anchor),
                                            _half_extent(mesh), MAX_TRIES))
        return Asked(len(targets), minimum, f"no free spot on the {on}'s {rule.surface}")

    def place_on(self, surface: Surface, model: catalog.ModelSpec, material: str,
                 mesh: catalog.Geometry, variation: dict, candidates) -> Placed | None:
        """The instance at the first candidate spot on the surface that fits, if any."""
        pose = place_on_surface(surface, mesh, candidates, self.placed)
        if pose is None:
            return None
        return self.accept(model, material, mesh, variation, pose, on=surface)

    # --- bookshelf rows -------------------------------------------------------------------

    def fill_book_rows(self) -> None:
        """Upright books in the book rows of every support of the room that has rows (the
        bookshelves), as full as the preset's `book_rows`, and its accessory (a lying book or a
        mug its mesh would draw) made an instance of its own on one of its shelves. Each support
        draws from a generator spawned off the room's, so that no draw of the rules after it
        changes."""
        for shelf in [p for p in self.placed if p.instance.support is None]:
            inst = shelf.instance
            rows = instance_book_rows(catalog.get_model(inst.model),
                                      catalog.Variation.from_dict(inst.variation))
            if not rows:
                continue
            rng = self.rng.spawn(1)[0]
            accessory = inst.variation.get("accessory")
            shelf = self.without_accessory(shelf)
            for row in rows:
                for book in row_books(row, rng, self.preset.book_rows):
                    self.stand_book(shelf.surfaces[row.surface], book)
            if accessory is not None:
                self.realise_accessory(shelf, accessory, rng)

    def stand_book(self, surface: Surface, book: RowBook) -> Placed:
        spec = catalog.get_model(UPRIGHT_BOOK)
        variation = book_variation(book)
        mesh = catalog.build_geometry(spec, book.material, variation)
        pose = surface.world_pose(book.x, book.y, 0.0, lift=0.0)
        return self.accept(spec, book.material, mesh, variation.to_dict(), pose, on=surface)

    def realise_accessory(self, shelf: Placed, cls: str, rng: np.random.Generator) -> None:
        """An instance of class `cls` (a model that stands on supports) somewhere on the
        shelf's boards beside the rows, or none where none fits."""
        models = [m for m in catalog.models_of(cls) if m.placement == "surface"
                  and m.name != UPRIGHT_BOOK] if cls in catalog.classes() else []
        surfaces = surfaces_named(shelf.surfaces, "shelf")
        if not models or not surfaces:
            return
        model = models[int(rng.integers(len(models)))]
        material = model.materials[int(rng.integers(len(model.materials)))].name
        variation = instance_variation(self.look, rng, self.preset.twin_variation, model, material)
        mesh = catalog.build_geometry(model, material, variation)
        surface = surfaces[int(rng.integers(len(surfaces)))]
        poses = arr.get_arrangement("scatter").poses(arr.SurfaceSite(rng, surface.rect, None),
                                                     _half_extent(mesh), MAX_TRIES)
        self.place_on(surface, model, material, mesh, variation.to_dict(), poses)

    def without_accessory(self, support: Placed) -> Placed:
        """A support that carries objects loses its own accessory (a mug or book modelled as
        part of it, which physics ignores): what stands on it is real instances."""
        inst = support.instance
        if inst.variation.get("accessory") is None:
            return support
        inst.variation = {**inst.variation, "accessory": None}
        spec = catalog.get_model(inst.model)
        mesh = catalog.build_geometry(spec, inst.material,
                                      catalog.Variation.from_dict(inst.variation))
        support.footprint, support.z0, support.z1 = footprint_of(mesh, inst.pose)
        support.local_bounds = mesh.bounds.copy()
        support.surfaces = surfaces_of(inst, mesh)
        inst.aabb = world_aabb(mesh, inst.pose)
        return support

    def apply_wall_mounted(self, rule: FurnitureRule, choices, arrangement: arr.Arrangement,
                           density: float) -> int:
        """Each item at the fitting candidate farthest from everything already placed (best of
        WALL_CANDIDATES), so that wall items spread over the bare walls instead of clustering.
        Returns how many it tried to place."""
        site = arr.FloorSite(self.rng, self.walls, self._fits_box)
        count = self.count_for(rule, density)
        for k in range(count):
            model, material = choices[k % len(choices)]
            if model.mount_height is None:
                continue
            mesh, variation = self.make_candidate(model, material)
            others = unary_union([p.footprint for p in self.placed])
            best, best_gap = None, -1.0
            for pose in arrangement.poses(site, model.size, WALL_CANDIDATES):
                pose[2, 3] = wall_mounted_height(model, self.rng)
                fp, z0, z1 = footprint_of(mesh, pose)
                if fits_on_wall(fp, z0, z1, self.wall_reach, self.keepout, self.room.height,
                                self.placed):
                    gap = fp.distance(others) if not others.is_empty else 0.0
                    if gap > best_gap:
                        best, best_gap = pose, gap
            if best is not None:
                self.accept(model, material, mesh, variation, best)
        return count


def _half_extent(mesh: catalog.Geometry) -> tuple[float, float]:
    """The largest |x| and |y| of a mesh's bounds (its half extent about its origin)."""
    return tuple(float(v) for v in np.max(np.abs(mesh.bounds[:, :2]), axis=0))  # type: ignore


def _table_slots(x0, x1, y0, y1, n):
    """Seat slots around a rectangular table, long sides first, evenly spaced."""
    long_is_x = (x1 - x0) >= (y1 - y0)
    slots = []
    per_long = max(int(round(n / 2 - (0.5 if n > 4 else 0))), 1) if n > 1 else 1
    for i in range(per_long):
        t = (i + 0.5) / per_long
        if long_is_x:
            x = x0 + t * (x1 - x0)
            slots += [(x, y1, -np.pi / 2), (x, y0, np.pi / 2)]
        else:
            y = y0 + t * (y1 - y0)
            slots += [(x1, y, np.pi), (x0, y, 0.0)]
    if long_is_x:
        slots += [(x1, (y0 + y1) / 2, np.pi), (x0, (y0 + y1) / 2, 0.0)]
    else:
        slots += [((x0 + x1) / 2, y1, -np.pi / 2), ((x0 + x1) / 2, y0, np.pi / 2)]
    return slots


def furnish_room(room: Room, program: RoomProgram, plan: FloorPlan, preset: Preset,
                 rng: np.random.Generator, next_id: int,
                 shortfalls: list[Shortfall] | None = None, look: SceneLook | None = None
                 ) -> list[Instance]:
    """The room's furniture and clutter; every rule that placed fewer than its count's minimum
    is appended to `shortfalls` (when given). `look`: the scene's domain randomisation."""
    f = RoomFurnisher(room, plan, preset, rng, next_id, look)
    found: list[Shortfall] = []
    _apply_rules(f, [(rule, 1.0) for rule in program.furniture], found)
    if program.clutter_density > 0:
        f.fill_book_rows()
    _apply_rules(f, [(rule, program.clutter_density) for rule in program.clutter], found)
    if shortfalls is not None:
        shortfalls += found
    return [p.instance for p in f.placed]


def _apply_rules(f: RoomFurnisher, rules: list[tuple[FurnitureRule, float]],
                 shortfalls: list[Shortfall]) -> None:
    """Apply the rules (each with its density) in order; append every rule that placed fewer
    than its count's minimum to `shortfalls`."""
    for rule, density in rules:
        before = len(f.placed)
        asked = f.apply(rule, density)
        placed = len(f.placed) - before
        if placed < asked.minimum:
            shortfalls.append(Shortfall(f.room.id, f.room.type, rule.cls, asked.count,
                                        asked.minimum, placed, asked.reason))


def keep_doors_reachable(plan: FloorPlan, instances: list[Instance], min_clear: float
                         ) -> list[Instance]:
    """Remove furniture (latest placed first) until every door can be reached from every other
    with `min_clear` of clearance, so that a trajectory can visit every room. A removal takes
    whatever stands on the item with it. Each trial updates the reachability around the item
    only, so the cost grows with the rooms, not with their square."""
    from simgen.pipeline.freespace import DoorReachability

    state = DoorReachability(plan, instances, min_clear)
    floor_by_room: dict[int, list[tuple[int, Instance]]] = {}
    for k, inst in enumerate(instances):
        if inst.support is None:
            floor_by_room.setdefault(inst.room, []).append((k, inst))
    removed: set[int] = set()
    bad = state.disconnected()
    while bad:
        rooms = {state.probes[i][0] for i in bad}
        candidates = sorted((ki for r in rooms for ki in floor_by_room.get(r, [])
                             if ki[1].id not in removed), key=lambda ki: ki[0], reverse=True)
        for _, cand in candidates:
            state.remove(cand)
            still_bad = state.disconnected()
            if len(still_bad) < len(bad):
                removed.add(cand.id)
                bad = still_bad
                break
            state.undo()
        else:
            # No single removal helps: two items pinch the way in two places. Remove the latest
            # placed item standing on the floor (clutter before furniture) and try again.
            standing = [c for _, c in candidates if c.pose[2, 3] < 0.05]
            if not standing:
                break  # nothing removable helps: the plan itself is too tight
            state.remove(standing[0])
            removed.add(standing[0].id)
            bad = state.disconnected()
    return [i for i in instances if i.id not in removed and i.support not in removed]


def renumber(instances: list[Instance]) -> list[Instance]:
    """Ids 1..N in placement order, supports remapped."""
    new_id = {inst.id: k + 1 for k, inst in enumerate(instances)}
    for inst in instances:
        inst.id = new_id[inst.id]
        inst.support = None if inst.support is None else new_id[inst.support]
    return instances


def furnish_with_shortfalls(plan: FloorPlan, preset: Preset, rng: np.random.Generator,
                            look: SceneLook | None = None) -> tuple[list[Instance], list[Shortfall]]:
    """Every room furnished (instances numbered 1..N), and the rules that placed fewer instances
    than their count's minimum, room by room; `look` on all but the books of shelf rows."""
    from simgen.pipeline.freespace import CELL

    programs = {rp.type: rp for rp in preset.room_programs}
    instances: list[Instance] = []
    shortfalls: list[Shortfall] = []
    for room in plan.rooms:
        instances += furnish_room(room, programs[room.type], plan, preset, rng,
                                  next_id=len(instances) + 1, shortfalls=shortfalls, look=look)
    instances = keep_doors_reachable(plan, instances, preset.trajectory.safety_margin + 2 * CELL)
    return renumber(instances), shortfalls


def furnish(plan: FloorPlan, preset: Preset, rng: np.random.Generator) -> list[Instance]:
    """Every room furnished (furnish_with_shortfalls without the shortfalls)."""
    return furnish_with_shortfalls(plan, preset, rng)[0]
