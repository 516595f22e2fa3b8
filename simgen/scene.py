"""The scene model shared by the generation stages and the renderer (serialised as scene.json)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Rect:
    x0: float
    y0: float
    x1: float
    y1: float

    @property
    def width(self) -> float:
        return self.x1 - self.x0

    @property
    def depth(self) -> float:
        return self.y1 - self.y0

    @property
    def area(self) -> float:
        return self.width * self.depth

    @property
    def centre(self) -> tuple[float, float]:
        return ((self.x0 + self.x1) / 2, (self.y0 + self.y1) / 2)

    def inset(self, d: float) -> Rect:
        return Rect(self.x0 + d, self.y0 + d, self.x1 - d, self.y1 - d)

    def overlap_area(self, other: Rect) -> float:
        w = min(self.x1, other.x1) - max(self.x0, other.x0)
        h = min(self.y1, other.y1) - max(self.y0, other.y0)
        return max(w, 0.0) * max(h, 0.0)

    def contains(self, x: float, y: float) -> bool:
        return self.x0 <= x <= self.x1 and self.y0 <= y <= self.y1

    def polygon(self) -> list[list[float]]:
        return [[self.x0, self.y0], [self.x1, self.y0], [self.x1, self.y1], [self.x0, self.y1]]


@dataclass(frozen=True)
class Room:
    id: int
    type: str
    rect: Rect
    height: float

    def to_dict(self) -> dict:
        return {"id": self.id, "type": self.type, "polygon": self.rect.polygon(),
                "height": self.height}

    @classmethod
    def from_dict(cls, d: dict) -> Room:
        xs = [p[0] for p in d["polygon"]]
        ys = [p[1] for p in d["polygon"]]
        return cls(d["id"], d["type"], Rect(min(xs), min(ys), max(xs), max(ys)), d["height"])


@dataclass(frozen=True)
class Door:
    """An opening in the wall shared by two rooms. `axis` is the direction one walks through it:
    'x' for a door in a wall of constant x, 'y' for a wall of constant y."""

    id: int
    rooms: tuple[int, int]
    centre: tuple[float, float]
    axis: str
    width: float
    height: float

    def segment(self) -> tuple[tuple[float, float], tuple[float, float]]:
        x, y = self.centre
        h = self.width / 2
        if self.axis == "x":
            return (x, y - h), (x, y + h)
        return (x - h, y), (x + h, y)

    def to_dict(self) -> dict:
        return {"id": self.id, "rooms": list(self.rooms), "centre": list(self.centre),
                "axis": self.axis, "width": self.width, "height": self.height}

    @classmethod
    def from_dict(cls, d: dict) -> Door:
        return cls(d["id"], tuple(d["rooms"]), tuple(d["centre"]), d["axis"], d["width"],
                   d["height"])


@dataclass(frozen=True)
class WallBox:
    """One axis-aligned solid piece of wall (pieces leave the door openings free)."""

    room: int
    lo: tuple[float, float, float]
    hi: tuple[float, float, float]

    def to_dict(self) -> dict:
        return {"room": self.room, "min": list(self.lo), "max": list(self.hi)}

    @classmethod
    def from_dict(cls, d: dict) -> WallBox:
        return cls(d["room"], tuple(d["min"]), tuple(d["max"]))


@dataclass(frozen=True)
class FloorPlan:
    rooms: tuple[Room, ...]
    doors: tuple[Door, ...]
    walls: tuple[WallBox, ...]
    wall_thickness: float

    def room_of_point(self, x: float, y: float) -> int | None:
        """The room whose floor (inside its walls) contains the point; doors count for both
        rooms, the first one is returned."""
        for room in self.rooms:
            if room.rect.contains(x, y):
                return room.id
        return None

    def doors_of(self, room_id: int) -> list[Door]:
        return [d for d in self.doors if room_id in d.rooms]


@dataclass
class Instance:
    id: int
    cls: str
    model: str
    material: str
    variation: dict
    room: int
    pose: np.ndarray  # 4x4 object-to-world
    aabb: tuple[tuple[float, float, float], tuple[float, float, float]] = ((0, 0, 0), (0, 0, 0))
    support: int | None = None  # instance id this object stands on
    colour: tuple[float, float, float] = (0.5, 0.5, 0.5)  # class display colour for previews
    surface: str | None = None  # which surface of the support: "top", "shelf_<k>", "seat"

    def to_dict(self) -> dict:
        return {
            "id": self.id, "class": self.cls, "model": self.model, "material": self.material,
            "variation": self.variation, "room": self.room,
            "pose": self.pose.tolist(),
            "aabb": [list(map(float, self.aabb[0])), list(map(float, self.aabb[1]))],
            "support": self.support, "surface": self.surface, "colour": list(self.colour),
        }

    @classmethod
    def from_dict(cls, d: dict) -> Instance:
        return cls(d["id"], d["class"], d["model"], d["material"], d["variation"], d["room"],
                   np.array(d["pose"], dtype=float),
                   (tuple(d["aabb"][0]), tuple(d["aabb"][1])), d.get("support"),
                   tuple(d.get("colour", (0.5, 0.5, 0.5))),
                   d.get("surface", None if d.get("support") is None else "top"))


def plan_from_dict(scene: dict) -> FloorPlan:
    """The floor plan of a scene.json (as a dict)."""
    return FloorPlan(tuple(Room.from_dict(r) for r in scene["rooms"]),
                     tuple(Door.from_dict(d) for d in scene["doors"]),
                     tuple(WallBox.from_dict(w) for w in scene["walls"]),
                     scene["wall_thickness"])


def instances_from_dict(scene: dict) -> list[Instance]:
    """The instances of a scene.json (as a dict), in its order."""
    return [Instance.from_dict(d) for d in scene["instances"]]


# The semantic classes: the structure's kinds first, then the object classes by name.
STRUCTURE_CLASSES = ("wall", "floor", "ceiling", "door")


def class_table(object_classes) -> list[dict]:
    """scene.json's "classes": [{"id": 1, "name": "wall"}, ...]: STRUCTURE_CLASSES as ids
    1..4, then every object class once, sorted by name (0 is no surface: nothing drawn)."""
    names = list(STRUCTURE_CLASSES) + sorted(set(object_classes) - set(STRUCTURE_CLASSES))
    return [{"id": k, "name": name} for k, name in enumerate(names, start=1)]


def class_ids(scene: dict) -> dict[str, int]:
    """Class name -> id of a scene.json record: its "classes" table, or (a scene built before
    the table) the table of its instances' classes."""
    table = scene.get("classes") or class_table(i["class"] for i in scene["instances"])
    return {c["name"]: c["id"] for c in table}
