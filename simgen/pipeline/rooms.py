"""The room types: one registry that preset validation (simgen.config), the floor textures
(simgen.catalog.palette), the floor plan (simgen.pipeline.layout) and preview.png
(simgen.io.preview) all read. Adding a room type is one `register_room_type` call here and a
preset whose room programs use it. A leaf module (no imports), so reading the names at preset
load stays light.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class RoomType:
    """What the code knows about rooms of one type beyond their preset's room program.

    `floor_kind`: the texture kind of the floor (one of simgen.catalog.palette.TEXTURE_KINDS);
    `preview_fill`: the room's colour in preview.png's floor plan; `hub_weight`: how much more
    likely a room of this type is than a weight-1 room to be the one the next room is attached to
    (corridors make plausible hubs); `lengthwise`: laid out with its longer side along x (a
    corridor) instead of turned a quarter at random half the time.
    """

    name: str
    floor_kind: str
    preview_fill: str
    hub_weight: float = 1.0
    lengthwise: bool = False


_ROOM_TYPES: dict[str, RoomType] = {}


def register_room_type(room_type: RoomType) -> RoomType:
    """Add `room_type` to the registry (a name registered twice is a programming error)."""
    if room_type.name in _ROOM_TYPES:
        raise ValueError(f"room type {room_type.name!r} is registered twice")
    if not room_type.hub_weight > 0.0:
        raise ValueError(f"room type {room_type.name!r}: hub_weight must be positive, got "
                         f"{room_type.hub_weight!r}")
    _ROOM_TYPES[room_type.name] = room_type
    return room_type


def unregister_room_type(name: str) -> None:
    """Remove room type `name` (a test's own type, once the test is done)."""
    get_room_type(name)
    del _ROOM_TYPES[name]


def room_type_names() -> tuple[str, ...]:
    """Every registered room type, in registration order."""
    return tuple(_ROOM_TYPES)


def find_room_type(name: str) -> RoomType | None:
    """Room type `name`, or None for a name no longer registered (a scene read from a file)."""
    return _ROOM_TYPES.get(name)


def get_room_type(name: str) -> RoomType:
    """Room type `name` (an unknown name is a ValueError listing the known ones)."""
    found = find_room_type(name)
    if found is None:
        raise ValueError(f"unknown room type {name!r}; known: {', '.join(_ROOM_TYPES)}")
    return found


for _room_type in (
    RoomType("office", floor_kind="carpet", preview_fill="#e8eef7"),
    RoomType("lab", floor_kind="tiles", preview_fill="#e6f2ef"),
    RoomType("meeting_room", floor_kind="carpet", preview_fill="#f3ece2"),
    RoomType("kitchen", floor_kind="tiles", preview_fill="#f5f5e6"),
    RoomType("living_room", floor_kind="wood", preview_fill="#f7ebe6"),
    RoomType("bedroom", floor_kind="wood", preview_fill="#efe8f5"),
    RoomType("corridor", floor_kind="tiles", preview_fill="#eeeeee", hub_weight=3.0,
             lengthwise=True),
    RoomType("storage", floor_kind="plaster", preview_fill="#e9e9e3"),
):
    register_room_type(_room_type)
