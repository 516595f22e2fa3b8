"""The two steps the pipeline's name registries share (executors, lighting profiles): adding an
entry under a name not taken yet, and looking a name up, with an error listing the known names
when it is not there. A leaf: it imports nothing of simgen."""

from __future__ import annotations

from collections.abc import Mapping
from typing import TypeVar

Entry = TypeVar("Entry")


def add_entry(registry: dict[str, Entry], name: str, entry: Entry, what: str) -> Entry:
    """registry[name] = entry; a name registered twice (a programming error) is a ValueError
    '<what> <name> is registered twice'."""
    if name in registry:
        raise ValueError(f"{what} {name!r} is registered twice")
    registry[name] = entry
    return entry


def entry_named(registry: Mapping[str, Entry], name: str, what: str,
                error: type[Exception] = ValueError, where: str = "") -> Entry:
    """registry[name]; an unknown name raises `error` '<where>unknown <what> <name> (known: ...)',
    the known names in registration order."""
    try:
        return registry[name]
    except KeyError:
        raise error(f"{where}unknown {what} {name!r} (known: {', '.join(registry)})") from None
