"""The path policy of an assets folder: every file the folder names, directly (the manifest, a
model's `file`) or from inside a mesh file (an OBJ's `mtllib`, the texture maps of a .mtl, the
`uri` of a glTF's buffers and images), must be

- given relative to the folder, never as an absolute path or a URL (a glTF `data:` URI is fine:
  it holds its bytes itself);
- inside the folder once resolved, symlinks followed;
- a regular file: not a directory, FIFO, socket or device;
- at most MAX_ASSET_FILE_BYTES long, checked with stat before a byte is read.

`mesh_references` lists what a mesh file names, read before the mesh loader (trimesh) opens
anything, so that a bad reference is refused with its name and line; `PolicyResolver` is the
loader's only way to the other files and applies the same policy to whatever it asks for, so that
a reference the listing missed is refused all the same. A refusal is a `PathRefused`, its text
the reason; simgen.catalog.assets turns it into a UserError naming the model.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import stat
import struct
from pathlib import Path
from urllib.parse import unquote

MAX_ASSET_FILE_BYTES = 256 * 2**20  # 256 MiB: the most any one file of an assets folder may hold
MTL_MAP_KEYS = ("bump", "disp", "decal", "refl", "norm")  # besides every map_* key
_URL_SCHEME = re.compile(r"^[A-Za-z][A-Za-z0-9+.-]*:")
_FILE_KINDS = ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO"),
               (stat.S_ISSOCK, "a socket"), (stat.S_ISCHR, "a character device"),
               (stat.S_ISBLK, "a block device"))


class PathRefused(ValueError):
    """A file an assets folder names breaks the path policy; the text says why."""


def file_kind(mode: int) -> str:
    """What a stat mode is, in words, for one that is not a regular file."""
    return next((name for test, name in _FILE_KINDS if test(mode)), "not a regular file")


def checked_file(folder: Path, base: Path, name: str, *, missing_ok: bool = False) -> Path | None:
    """The resolved path of the file `name` (relative to `base`, a folder inside `folder`) when it
    keeps the policy; PathRefused when it does not. A missing file is refused too, or None with
    `missing_ok` (a mesh loader skips a missing texture)."""
    if not name.strip():
        raise PathRefused("is an empty name")
    if os.path.isabs(name):
        raise PathRefused("is an absolute path: give it relative to the assets folder")
    if _URL_SCHEME.match(name):
        raise PathRefused("is a URL or a drive path: only files inside the assets folder (or data: "
                          "URIs) are read")
    root = Path(folder).resolve()
    resolved = (Path(base) / name).resolve()
    if not resolved.is_relative_to(root):
        raise PathRefused(f"resolves to {str(resolved)!r}, outside the assets folder {root}")
    try:
        info = resolved.stat()
    except FileNotFoundError:
        if missing_ok:
            return None
        raise PathRefused(f"does not exist in {root}") from None
    except OSError as exc:
        raise PathRefused(f"cannot be read: {exc.strerror}") from None
    if not stat.S_ISREG(info.st_mode):
        raise PathRefused(f"is {file_kind(info.st_mode)}, not a regular file")
    if info.st_size > MAX_ASSET_FILE_BYTES:
        raise PathRefused(f"is {info.st_size:,} bytes, over the {MAX_ASSET_FILE_BYTES:,}-byte "
                          f"({MAX_ASSET_FILE_BYTES // 2**20} MiB) bound for a file of an assets "
                          "folder")
    return resolved


def checked_bytes(folder: Path, base: Path, name: str) -> bytes:
    """The bytes of a file the policy allows (PathRefused, or OSError from the read, otherwise)."""
    path = checked_file(folder, base, name)
    assert path is not None
    return path.read_bytes()


def checked_sha256(folder: Path, base: Path, name: str) -> str:
    return hashlib.sha256(checked_bytes(folder, base, name)).hexdigest()


# --- what a mesh file names ---------------------------------------------------------------------


def _names_after(line: str, keyword_end: int) -> list[str]:
    """The file a reference line names: the rest of the line, as trimesh reads it, and its last
    word, as readers that take options before the name do."""
    rest = line[keyword_end:].strip()
    words = rest.split()
    return list(dict.fromkeys([rest, words[-1]])) if words else []


def _obj_references(text: str) -> list[tuple[str, str]]:
    """(label, name) of every `mtllib` in an OBJ: each occurrence, comments included, because
    trimesh takes the first occurrence of the word wherever it stands."""
    text = text.replace("\\\n", "")
    out = []
    for match in re.finditer("mtllib", text):
        end = text.find("\n", match.end())
        line = text[match.start():] if end < 0 else text[match.start():end]
        out += [("mtllib", name) for name in _names_after(line, len("mtllib"))]
    return out


def _mtl_references(text: str) -> list[tuple[str, str]]:
    """(label, name) of every texture map a .mtl names (map_Kd, map_Bump, bump, disp, ...)."""
    out = []
    for line in text.splitlines():
        words = line.strip().split()
        if len(words) < 2:
            continue
        key = words[0].lower()
        if key.startswith("map_") or key in MTL_MAP_KEYS:
            start = line.lower().index(key) + len(key)
            out += [(words[0], name) for name in _names_after(line, start)]
    return out


def _glb_json(data: bytes) -> dict:
    """The JSON chunk of a binary glTF ({} when the header is not one)."""
    if len(data) < 20 or data[:4] != b"glTF":
        return {}
    length, kind = struct.unpack_from("<II", data, 12)
    if kind != 0x4E4F534A:  # "JSON"
        return {}
    return json.loads(data[20:20 + length].decode("utf-8"))


def _gltf_references(tree: dict) -> list[tuple[str, str]]:
    """(label, uri) of every buffer and image a glTF names by uri, data: URIs left out. A uri is
    checked as written and percent-decoded (glTF uris are URI-encoded)."""
    out = []
    for section in ("buffers", "images"):
        items = tree.get(section, []) if isinstance(tree, dict) else []
        for i, item in enumerate(items if isinstance(items, list) else []):
            uri = item.get("uri") if isinstance(item, dict) else None
            if not isinstance(uri, str) or uri.startswith("data:"):
                continue
            out += [(f"{section}[{i}].uri", name) for name in dict.fromkeys([uri, unquote(uri)])]
    return out


def _decoded(data: bytes) -> str:
    return data.decode("utf-8", errors="replace")


def mesh_references(folder: Path, mesh: Path) -> list[tuple[str, str, Path | None]]:
    """(label, name, resolved path or None when missing) of every file the mesh file `mesh` names,
    and those its .mtl files name; PathRefused, its text naming the reference, for the first one
    that breaks the policy. A file that cannot be parsed lists nothing: the loader reports it."""
    suffix = mesh.suffix.lower()
    data = mesh.read_bytes()
    found: list[tuple[str, str, Path | None]] = []

    def check(label: str, name: str) -> Path | None:
        try:
            path = checked_file(folder, mesh.parent, name, missing_ok=True)
        except PathRefused as exc:
            raise PathRefused(f"its {label} {name!r} {exc}") from None
        found.append((label, name, path))
        return path

    try:
        if suffix == ".obj":
            for label, name in _obj_references(_decoded(data)):
                mtl = check(label, name)
                if mtl is not None:
                    for key, texture in _mtl_references(_decoded(mtl.read_bytes())):
                        check(f"{key} (in {name})", texture)
            return found
        tree = _glb_json(data) if suffix == ".glb" else json.loads(_decoded(data))
    except PathRefused:
        raise
    except (ValueError, struct.error):  # malformed JSON or header: trimesh's message says so
        return found
    for label, name in _gltf_references(tree):
        check(label, name)
    return found


# --- the mesh loader's access ---------------------------------------------------------------------


def policy_resolver(folder: Path, parent: Path):
    """A trimesh resolver for a mesh in `parent` that reads only files the policy allows, notes
    the sha256 of each one it reads (`read`), and keeps the first refusal (`refused`), because
    trimesh swallows a resolver's errors for materials and textures."""
    import trimesh

    class PolicyResolver(trimesh.resolvers.Resolver):
        def __init__(self):
            self.parent = str(parent)
            self.read: dict[str, str] = {}
            self.refused: str | None = None

        def get(self, name: str) -> bytes:
            # where trimesh's FilePathResolver looks: the name, else its last component
            asked = name.strip()
            if not (Path(parent) / asked).exists():
                asked = os.path.split(name)[-1]
            try:
                path = checked_file(folder, parent, asked, missing_ok=True)
            except PathRefused as exc:
                self.refused = self.refused or f"it asks the mesh loader for {name.strip()!r}, " \
                                               f"which {exc}"
                raise OSError(str(exc)) from None
            if path is None:  # as trimesh's own resolver: the loader decides what a gap means
                raise FileNotFoundError(f"{asked!r} does not exist")
            data = path.read_bytes()
            self.read[name.strip()] = hashlib.sha256(data).hexdigest()
            return data

        def write(self, name, data):
            raise OSError("an assets folder is read, never written")

        def namespaced(self, namespace):
            return policy_resolver(folder, Path(parent) / namespace)

    return PolicyResolver()
