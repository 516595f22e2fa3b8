"""One loader for every options dataclass: a TOML / JSON mapping in, a frozen dataclass out.

Declare the options as a frozen dataclass and put each field's rules next to it:

    @dataclass(frozen=True)
    class TrajectoryConfig:
        look_period: float = option(4.0, range=(0.5, 100.0), help="metres of path per sweep")
        profiles: tuple[str, ...] = option(("bright",), choices=profile_names, length=(1, 16))
        frames: int = option(300, range=(2, 100_000), flag="--frames")

        def check(self) -> None:  # optional: rules across fields
            if ...:
                raise OptionError("frames", "must be even")

    cfg = load_options(TrajectoryConfig, tomllib.loads(text)["trajectory"], where="preset 'lab'")
    cfg = check_options(TrajectoryConfig(frames=10))     # validate one built in Python
    check_fields(self, where="localizer")                # in a __post_init__: ranges only
    data = options_to_dict(cfg)                          # JSON-able again (tuples -> lists)
    print(options_table(TrajectoryConfig))               # Markdown reference of every field

Supported field types: `str`, `int`, `float`, `bool`, `X | None`, `Literal[...]`, `tuple[X, ...]`,
fixed tuples `tuple[X, Y]`, `dict[str, X]` and nested dataclasses. The loader is strict: a bool is
not an int, an int is accepted for a float (and becomes one), a float is never an int, strings are
never numbers; every float must be finite. Lists become tuples, tables become nested dataclasses.

Field metadata (via `option(...)` or `dataclasses.field(metadata=...)`):
- `range=(lo, hi)`: inclusive bounds for a number, or for every number inside a tuple / dict;
- `choices`: allowed strings (a tuple, or a zero-argument callable returning names, so a registry
  that imports this module can be read lazily); applies to each element of a tuple; `kind` names
  what they are in messages (`unknown room type 'dungeon' (known: ...)`);
- `length=(lo, hi)`: how many elements a variable-length tuple or a dict may have;
- `flag`: the command-line flag that sets the field, used in messages when `flags=True`;
- `help`: one line for `--help` and for docs;
- `speed_only=True`: the field changes how fast results come, never the results (thread counts),
  so what identifies results (a bench suite's digest) leaves it out.

Errors raise `simgen.errors.UserError` with one line naming where the value came from, the dotted
TOML path (`trajectory.look_period`) or the flag (`--frames`), and what is allowed:

    preset 'lab': trajectory.look_period: 0.0 is outside [0.5, 100.0]
    preset 'lab': lighting: unknown key 'ambiant', did you mean 'ambient'? (known: profiles, ...)
    --frames: 1 is outside [2, 100000]
"""

from __future__ import annotations

import dataclasses
import difflib
import json
import math
import types
import typing
from collections.abc import Callable, Mapping
from typing import Any, Literal, TypeVar

from simgen.errors import UserError

T = TypeVar("T")

_MISSING = dataclasses.MISSING


class OptionError(UserError):
    """A bad value at `path` (a field name, or dotted path below the class being checked)."""

    def __init__(self, path: str, message: str) -> None:
        super().__init__(f"{path}: {message}" if path else message)
        self.path = path
        self.message = message


def option(default: Any = _MISSING, *, range: tuple[float, float] | None = None,  # noqa: A002
           choices: tuple[str, ...] | Callable[[], Any] | None = None,
           kind: str | None = None, length: tuple[int, int] | None = None,
           flag: str | None = None, help: str | None = None,  # noqa: A002
           speed_only: bool = False) -> Any:
    """A dataclass field with its validation rules (see the module docstring)."""
    metadata = {k: v for k, v in (("range", range), ("choices", choices), ("kind", kind),
                                   ("length", length), ("flag", flag), ("help", help),
                                   ("speed_only", speed_only or None))
                if v is not None}
    if isinstance(default, list | dict | set):
        raise TypeError("use a tuple (or default_factory) for a mutable default")
    if dataclasses.is_dataclass(default):
        return dataclasses.field(default_factory=lambda: default, metadata=metadata)
    return dataclasses.field(default=default, metadata=metadata)


@dataclasses.dataclass(frozen=True)
class _Style:
    """How messages name a field (by its flag or its path) and spell a range."""

    flags: bool
    dotted: bool

    def interval(self, lo: float, hi: float) -> str:
        return f"{_num(lo)}..{_num(hi)}" if self.dotted else f"[{_num(lo)}, {_num(hi)}]"


def load_options(cls: type[T], data: Any, *, where: str = "", flags: bool = False,
                 dotted: bool = False) -> T:
    """Validate `data` (a mapping from TOML / JSON) against the options dataclass `cls`.

    `where` prefixes every message (`"preset 'lab'"`); with `flags=True` a field that declares a
    `flag` is named by it (`--frames`) instead of its path, for options that came from the CLI;
    `dotted=True` spells a range as the CLI's flag parsers do (`outside 2..100000`) rather than
    as an interval (`outside [2, 100000]`).
    """
    try:
        return _load_dataclass(cls, data, "", _Style(flags, dotted))
    except OptionError as exc:
        raise UserError(f"{where}: {exc}" if where else str(exc)) from None


def check_options(obj: T, *, where: str = "", flags: bool = False, dotted: bool = False) -> T:
    """Validate an options dataclass built in Python; returns an equal, checked instance."""
    return load_options(type(obj), options_to_dict(obj), where=where, flags=flags, dotted=dotted)


def check_fields(obj: Any, *, where: str = "", dotted: bool = False) -> None:
    """Check the fields of a constructed options dataclass against their `range`, `choices` and
    `length` in place (no copy, no type coercion, no `check()`): for a `__post_init__`, where
    `check_options` (which builds a new instance) would recurse."""
    style = _Style(False, dotted)
    try:
        for f in dataclasses.fields(obj):
            _check_field(getattr(obj, f.name), f.metadata, f.name, style)
    except OptionError as exc:
        raise UserError(f"{where}: {exc}" if where else str(exc)) from None


def options_to_dict(obj: Any) -> Any:
    """JSON-able form of an options dataclass: nested dataclasses as dicts, tuples as lists."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: options_to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, tuple | list):
        return [options_to_dict(v) for v in obj]
    if isinstance(obj, dict):
        return {k: options_to_dict(v) for k, v in obj.items()}
    return obj


def field_help(cls: type) -> dict[str, str]:
    """Each field's `help` text (fields without one are left out)."""
    return {f.name: f.metadata["help"] for f in dataclasses.fields(cls) if "help" in f.metadata}


def options_table(cls: type) -> str:
    """A Markdown table of every field (nested ones as `lighting.ambient`, `room_programs[].type`)
    with its type, default, allowed values and help text: the reference for docs and --help."""
    rows = ["| field | type | default | allowed | meaning |", "|---|---|---|---|---|"]
    rows += [f"| `{path}` | {kind} | {default} | {allowed} | {meaning} |"
             for path, kind, default, allowed, meaning in _describe(cls, "")]
    return "\n".join(rows) + "\n"


def _describe(cls: type, prefix: str) -> list[tuple[str, str, str, str, str]]:
    hints = typing.get_type_hints(cls)
    out = []
    for f in dataclasses.fields(cls):
        tp, path = hints[f.name], _join(prefix, f.name)
        inner = _nested_dataclass(tp)
        if inner is not None:
            out += _describe(inner, path + ("[]" if inner is not tp else ""))
            continue
        meta = f.metadata
        default = ("required" if f.default is _MISSING and f.default_factory is _MISSING
                   else json.dumps(options_to_dict(f.default)) if f.default is not _MISSING else "")
        allowed = []
        if "range" in meta:
            allowed.append(f"{_num(meta['range'][0])} to {_num(meta['range'][1])}")
        if "choices" in meta:
            choices = meta["choices"]
            allowed.append(", ".join(choices() if callable(choices) else choices))
        if typing.get_origin(tp) is Literal:
            allowed.append(", ".join(map(str, typing.get_args(tp))))
        if "length" in meta:
            allowed.append(f"{meta['length'][0]} to {meta['length'][1]} entries")
        out.append((path, _type_name(tp), default.replace("|", "\\|"), "; ".join(allowed),
                    meta.get("help", "")))
    return out


def _nested_dataclass(tp: Any) -> type | None:
    if dataclasses.is_dataclass(tp):
        return tp
    args = typing.get_args(tp)
    if typing.get_origin(tp) is tuple and len(args) == 2 and args[1] is Ellipsis:
        return args[0] if dataclasses.is_dataclass(args[0]) else None
    return None


def _type_name(tp: Any) -> str:
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        return " or ".join(_type_name(a) for a in args)
    if origin is Literal:
        return "str"
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            return f"list of {_type_name(args[0])}"
        return "[" + ", ".join(_type_name(a) for a in args) + "]"
    if origin is dict:
        return f"table of {_type_name(args[1])}"
    return {type(None): "none", bool: "bool", int: "int", float: "float", str: "str"}.get(
        tp, getattr(tp, "__name__", str(tp)))


def allowed_range(cls: type, name: str) -> tuple[float, float]:
    """The declared `range` of field `name` of `cls` (KeyError if it has none)."""
    return {f.name: f.metadata for f in dataclasses.fields(cls)}[name]["range"]


# --- the recursive loader -----------------------------------------------------------------------


def _join(path: str, name: str) -> str:
    return f"{path}.{name}" if path else name


def _show(value: Any) -> str:
    """A value for a message: strings quoted ('abc'), the rest in TOML / JSON spelling (true,
    [1, 2], nan)."""
    if isinstance(value, str):
        return repr(value)
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    try:
        return json.dumps(value, allow_nan=True)
    except (TypeError, ValueError):
        return repr(value)


def _num(x: float) -> str:
    return str(x) if isinstance(x, int) else repr(float(x))


def _load_dataclass(cls: type, data: Any, path: str, style: _Style) -> Any:
    if not isinstance(data, Mapping):
        raise OptionError(path, f"expected a table, got {_show(data)}")
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    for key in data:
        if key not in fields:
            raise OptionError(path, f"unknown key {_show(key)}{_suggest(str(key), fields)} "
                                    f"(known: {', '.join(fields)})")
    hints = typing.get_type_hints(cls)
    kwargs = {}
    for name, f in fields.items():
        where = f.metadata["flag"] if style.flags and "flag" in f.metadata else _join(path, name)
        if name in data:
            value = _coerce(data[name], hints[name], where, style)
        elif f.default is not _MISSING or f.default_factory is not _MISSING:
            default = f.default if f.default is not _MISSING else f.default_factory()
            value = _coerce(options_to_dict(default), hints[name], where, style)
        else:
            raise OptionError(path, f"missing required key {_show(name)}")
        _check_field(value, f.metadata, where, style)
        kwargs[name] = value
    obj = cls(**kwargs)
    check = getattr(obj, "check", None)
    if callable(check):
        try:
            check()
        except OptionError as exc:
            field = fields.get(exc.path)
            if style.flags and field is not None and "flag" in field.metadata:
                raise OptionError(field.metadata["flag"], exc.message) from None
            raise OptionError(_join(path, exc.path), exc.message) from None
    return obj


def _suggest(key: str, fields: Mapping[str, Any]) -> str:
    close = difflib.get_close_matches(key, list(fields), n=1)
    return f", did you mean {_show(close[0])}?" if close else ""


def _coerce(value: Any, tp: Any, where: str, style: _Style) -> Any:
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        rest = [a for a in args if a is not type(None)]
        if len(rest) != 1:
            raise TypeError(f"unsupported union {tp}")
        return _coerce(value, rest[0], where, style)
    if origin is Literal:
        if value not in args or type(value) is not type(next(a for a in args if a == value)):
            raise OptionError(where, f"{_show(value)} is not one of {', '.join(map(str, args))}")
        return value
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise OptionError(where, f"expected a list, got {_show(value)}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(v, args[0], f"{where}[{i}]", style) for i, v in enumerate(value))
        if len(value) != len(args):
            raise OptionError(where, f"expected a list of {len(args)} values, got {_show(value)}")
        return tuple(_coerce(v, a, f"{where}[{i}]", style)
                     for i, (v, a) in enumerate(zip(value, args, strict=True)))
    if origin is dict:
        if not isinstance(value, Mapping):
            raise OptionError(where, f"expected a table, got {_show(value)}")
        return {str(k): _coerce(v, args[1], _join(where, str(k)), style) for k, v in value.items()}
    if dataclasses.is_dataclass(tp):
        return _load_dataclass(tp, value, where, style)
    return _scalar(value, tp, where)


def _scalar(value: Any, tp: Any, where: str) -> Any:
    if tp is bool:
        if not isinstance(value, bool):
            raise OptionError(where, f"expected true or false, got {_show(value)}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise OptionError(where, f"expected an integer, got {_show(value)}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise OptionError(where, f"expected a number, got {_show(value)}")
        if not math.isfinite(value):
            raise OptionError(where, f"{_show(value)} is not a finite number")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise OptionError(where, f"expected a string, got {_show(value)}")
        return value
    raise TypeError(f"unsupported option type {tp!r} at {where}")


def _check_field(value: Any, meta: Mapping[str, Any], where: str, style: _Style) -> None:
    if "length" in meta and value is not None:
        lo, hi = meta["length"]
        if not lo <= len(value) <= hi:
            raise OptionError(where, f"has {len(value)} entries, allowed {lo} to {hi}")
    if "range" in meta:
        lo, hi = meta["range"]
        for sub, x in _numbers(value, where):
            if not lo <= x <= hi:
                raise OptionError(sub, f"{_num(x)} is outside {style.interval(lo, hi)}")
    if "choices" in meta:
        choices = meta["choices"]
        allowed = tuple(choices() if callable(choices) else choices)
        for sub, x in _strings(value, where):
            if x not in allowed:
                raise OptionError(sub, f"unknown {meta.get('kind', 'value')} {_show(x)} "
                                       f"(known: {', '.join(allowed)})")


def _numbers(value: Any, where: str) -> list[tuple[str, float]]:
    if isinstance(value, bool) or value is None:
        return []
    if isinstance(value, int | float):
        return [(where, value)]
    if isinstance(value, tuple):
        return [n for i, v in enumerate(value) for n in _numbers(v, f"{where}[{i}]")]
    if isinstance(value, dict):
        return [n for k, v in value.items() for n in _numbers(v, _join(where, k))]
    return []


def _strings(value: Any, where: str) -> list[tuple[str, str]]:
    if isinstance(value, str):
        return [(where, value)]
    if isinstance(value, tuple):
        return [s for i, v in enumerate(value) for s in _strings(v, f"{where}[{i}]")]
    return []
