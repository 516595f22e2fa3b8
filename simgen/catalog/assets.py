"""User assets: a folder of .glb / .gltf / .obj meshes with a TOML manifest (`assets.toml`) joins
the catalog beside the procedural models (`simgen build --assets DIR`, or `assets = "DIR"` in a
preset).

Each `[[models]]` entry names a class and a model, the mesh file, how to turn the file's axes into
simgen's frame (`up`, `front`), its size (a uniform `scale` from file units to metres, or the exact
`size` of its bounding box), its placement rule, mass, and for a class the catalog does not have
yet, the room types that get it (`rooms`, `count`, `on`). A loaded mesh is converted to the
catalog's model frame (z up, front +y, footprint centred, bottom at z = 0) and registered like a
procedural model, so twin variation (colour shift, scale) and every later stage treat it alike.

A scene built with assets records them in scene.json (`assets`: the folder, and per model its
file and the file's sha256), so the renderer's worker processes and later readers load the very
same meshes, and a changed file is refused instead of silently rendered.

Every file the folder names, directly or from inside a mesh, keeps one path policy (inside the
folder once resolved, a regular file, at most 256 MiB: simgen.catalog.asset_paths); meshes are
read by simgen.catalog.asset_meshes. A model that fits no room that places its class is refused
too (`check_fit`). Every problem with a manifest or a mesh is one UserError naming the file and
the field; it is raised while the build request is checked, before anything is written.
"""

from __future__ import annotations

import dataclasses
import hashlib
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from simgen.catalog.asset_meshes import MIN_EXTENT, read_mesh, to_model_frame
from simgen.catalog.asset_paths import PathRefused, checked_file, checked_sha256
from simgen.errors import UserError
from simgen.options import OptionError, load_options, option
from simgen.pipeline.rooms import room_type_names

MANIFEST_NAME = "assets.toml"
MESH_SUFFIXES = (".glb", ".gltf", ".obj")
AXES = ("+x", "-x", "+y", "-y", "+z", "-z")
SOURCE_MATERIAL = "source"  # the material that keeps the file's own colours


def _placements() -> tuple[str, ...]:
    from simgen.catalog import PLACEMENTS

    return PLACEMENTS


@dataclass(frozen=True)
class AssetModel:
    """One mesh of the manifest (a `[[models]]` table)."""

    cls: str = option(help="class: a new one, or a catalog class the model joins")
    model: str = option(help="model name, unique within its class")
    file: str = option(help="mesh file, relative to the assets folder (.glb, .gltf or .obj)")
    scale: float | None = option(None, range=(1e-6, 1e6),
                                 help="uniform factor from file units to metres (default 1)")
    size: tuple[float, float, float] | None = option(
        None, range=(MIN_EXTENT, 30.0),
        help="exact bounding box [width x, depth y, height z] in metres, after up/front")
    up: str | None = option(None, choices=AXES, kind="axis",
                            help="file axis that points up (default: +y for glTF, +z for OBJ)")
    front: str | None = option(None, choices=AXES, kind="axis",
                               help="file axis the front faces (default: +z for glTF, +y for OBJ)")
    placement: str = option("free", choices=_placements, kind="placement",
                            help="placement rule, as for catalog models")
    mass: float = option(1.0, range=(0.001, 1000.0), help="kg")
    support: bool = option(False, help="others may stand on its top")
    mount_height: float | None = option(None, range=(0.0, 5.0),
                                        help="metres from the floor to its bottom (wall_mounted)")
    rooms: tuple[str, ...] = option((), choices=room_type_names, kind="room type", length=(0, 8),
                                    help="room types that get the class (a new class only)")
    count: tuple[int, int] = option((1, 2), range=(0, 64),
                                    help="min and max instances of the class per room")
    on: str | None = option(None, help="class the instances stand on (placement surface)")
    colours: dict[str, tuple[float, float, float]] = dataclasses.field(
        default_factory=dict, metadata={"range": (0.0, 1.0), "length": (0, 16),
                                        "help": "extra materials: name -> one RGB for every part"})

    @property
    def name(self) -> str:
        return f"{self.cls}/{self.model}"

    def check(self) -> None:
        for key, text in (("cls", self.cls), ("model", self.model)):
            if not text or "/" in text or text != text.strip():
                raise OptionError(key, f"{text!r} must be a non-empty name without '/' or "
                                       "surrounding spaces")
        if Path(self.file).suffix.lower() not in MESH_SUFFIXES:
            raise OptionError("file", f"{self.file!r} is not one of {', '.join(MESH_SUFFIXES)}")
        if self.scale is not None and self.size is not None:
            raise OptionError("size", "give scale or size, not both")
        if self.count[0] > self.count[1]:
            raise OptionError("count", f"{list(self.count)} must satisfy min <= max")
        if self.placement == "surface" and self.on is None:
            raise OptionError("on", "placement 'surface' needs the class to stand on")
        if self.placement != "surface" and self.on is not None:
            raise OptionError("on", f"is only for placement 'surface' (placement is "
                                    f"{self.placement!r})")
        if (self.placement == "wall_mounted") != (self.mount_height is not None):
            raise OptionError("mount_height", "is given exactly for placement 'wall_mounted'")
        if SOURCE_MATERIAL in self.colours:
            raise OptionError(f"colours.{SOURCE_MATERIAL}", "is the name of the file's own "
                                                            "colours; pick another")


@dataclass(frozen=True)
class AssetManifest:
    models: tuple[AssetModel, ...] = option(length=(1, 256), help="the meshes ([[models]])")


# The fields that describe a whole class; every model of one class must agree on them.
CLASS_FIELDS = ("placement", "rooms", "count", "on")


@dataclass(frozen=True)
class LoadedAsset:
    entry: AssetModel
    sha256: str
    parts: tuple[tuple[np.ndarray, np.ndarray, tuple[float, float, float]], ...]  # model frame
    companions: tuple[tuple[str, str], ...] = ()  # (name, sha256) of the files the mesh read


@dataclass(frozen=True)
class AssetLibrary:
    folder: Path
    manifest_sha256: str
    assets: tuple[LoadedAsset, ...]
    new_classes: tuple[str, ...]  # classes the procedural catalog does not have

    def record(self) -> dict:
        """The scene.json `assets` section: enough to load the same meshes again and check them."""
        return {"folder": str(self.folder), "manifest_sha256": self.manifest_sha256,
                "models": {a.entry.name: {"file": a.entry.file, "sha256": a.sha256,
                                          "companions": dict(a.companions)}
                           for a in self.assets}}


# --- reading ------------------------------------------------------------------------------------


def read_manifest(folder: Path) -> tuple[AssetManifest, str]:
    """The checked manifest of an assets folder and the sha256 of its bytes."""
    folder = Path(folder)
    if not folder.is_dir():
        raise UserError(f"assets folder {folder} does not exist or is not a folder")
    path = folder / MANIFEST_NAME
    try:
        manifest_file = checked_file(folder, folder, MANIFEST_NAME, missing_ok=True)
        if manifest_file is None:
            raise UserError(f"assets folder {folder} has no {MANIFEST_NAME}")
        raw = manifest_file.read_bytes()
        data = tomllib.loads(raw.decode("utf-8"))
    except PathRefused as exc:
        raise UserError(f"{path}: {exc}") from None
    except OSError as exc:
        raise UserError(f"{path}: cannot read it: {exc.strerror}") from None
    except UnicodeDecodeError as exc:
        raise UserError(f"{path}: not UTF-8 text (byte {exc.start})") from None
    except tomllib.TOMLDecodeError as exc:
        raise UserError(f"{path}: malformed TOML: {exc}") from None
    manifest = load_options(AssetManifest, data, where=str(path))
    _check_classes(manifest, path)
    return manifest, hashlib.sha256(raw).hexdigest()


def _check_classes(manifest: AssetManifest, path: Path) -> None:
    from simgen import catalog

    first: dict[str, int] = {}
    names: set[str] = set()
    for i, m in enumerate(manifest.models):
        where = f"{path}: models[{i}]"
        if m.name in names:
            raise UserError(f"{where}.model: {m.name!r} is given twice")
        names.add(m.name)
        if m.name in catalog.list_models() and not _is_user_model(m.name):
            raise UserError(f"{where}.model: {m.name!r} is a procedural catalog model")
        j = first.setdefault(m.cls, i)
        for key in CLASS_FIELDS:
            if getattr(m, key) != getattr(manifest.models[j], key):
                raise UserError(f"{where}.{key}: differs from models[{j}] of the same class "
                                f"{m.cls!r} ({getattr(m, key)!r} vs "
                                f"{getattr(manifest.models[j], key)!r})")
    procedural = _procedural_classes()
    for i, m in enumerate(manifest.models):
        if m.cls in procedural and m.rooms:
            raise UserError(f"{path}: models[{i}].rooms: {m.cls!r} is a catalog class: its models "
                            "join it wherever the preset places it (leave rooms out)")
    known = set(catalog.classes()) | {m.cls for m in manifest.models}
    for i, m in enumerate(manifest.models):
        if m.on is not None and m.on not in known:
            raise UserError(f"{path}: models[{i}].on: unknown class {m.on!r} (known: "
                            f"{', '.join(sorted(known))})")


def _procedural_classes() -> set[str]:
    from simgen import catalog

    return {c for c in catalog.classes()
            if any(not _is_user_model(n) for n in catalog.list_models(c))}


def _load_asset(folder: Path, entry: AssetModel, where: str) -> LoadedAsset:
    """One model's mesh, read under the path policy and turned into the model frame."""
    try:
        mesh_path = checked_file(folder, folder, entry.file)
        assert mesh_path is not None
        data = mesh_path.read_bytes()
    except PathRefused as exc:
        raise UserError(f"{where}: {entry.file!r} {exc}") from None
    except OSError as exc:
        raise UserError(f"{where}: cannot read {entry.file!r}: {exc.strerror}") from None
    companions: dict[str, str] = {}
    try:
        parts = to_model_frame(read_mesh(mesh_path, companions, folder), entry,
                               mesh_path.suffix.lower())
    except PathRefused as exc:
        raise UserError(f"{where}: {entry.file!r}: {exc}") from None
    except ValueError as exc:
        raise UserError(f"{where}: cannot use {entry.file!r} as a mesh: {exc}") from None
    return LoadedAsset(entry, hashlib.sha256(data).hexdigest(), parts,
                       tuple(sorted(companions.items())))


def load_library(folder: Path) -> AssetLibrary:
    """Read and check the manifest and every mesh of an assets folder (nothing is registered).
    Every file it reads keeps the path policy of simgen.catalog.asset_paths."""
    folder = Path(folder).resolve()
    manifest, manifest_sha = read_manifest(folder)
    path = folder / MANIFEST_NAME
    loaded = tuple(_load_asset(folder, entry, f"{path}: models[{i}].file")
                   for i, entry in enumerate(manifest.models))
    procedural = _procedural_classes()
    new = tuple(dict.fromkeys(m.cls for m in manifest.models if m.cls not in procedural))
    return AssetLibrary(folder, manifest_sha, loaded, new)


# --- registering ----------------------------------------------------------------------------------

_ACTIVE: dict[str, object] = {"library": None}  # the library whose models are registered now


def _is_user_model(name: str) -> bool:
    active = _ACTIVE["library"]
    return active is not None and any(a.entry.name == name for a in active.assets)


def _assembly(asset: LoadedAsset):
    from simgen.catalog.shapes import Assembly, Shape

    shapes = []
    for k, (vertices, faces, _) in enumerate(asset.parts):
        v, f = vertices.copy(), faces.copy()
        v.setflags(write=False)
        f.setflags(write=False)
        shapes.append(Shape(f"part{k}", v, f))
    return Assembly(tuple(shapes), {})


def _materials(asset: LoadedAsset):
    from simgen.catalog import Material

    roles = [f"part{k}" for k in range(len(asset.parts))]
    source = Material(SOURCE_MATERIAL, {r: p[2] for r, p in zip(roles, asset.parts, strict=True)})
    extra = [Material(name, {r: tuple(rgb) for r in roles})
             for name, rgb in sorted(asset.entry.colours.items())]
    return (source, *extra)


def _same(a: AssetLibrary, b: AssetLibrary) -> bool:
    return a.folder == b.folder and a.record() == b.record()


def activate(library: AssetLibrary) -> AssetLibrary:
    """Register the library's models in the catalog, replacing those of the library active before
    (one asset folder at a time per process). Returns the active library."""
    from simgen.catalog import registry

    active = _ACTIVE["library"]
    if active is not None and _same(active, library):
        return active
    deactivate()
    for asset in library.assets:
        e = asset.entry
        registry.model(e.name, placement=e.placement, mass=e.mass, materials=_materials(asset),
                       stickers=(), accessories=(), support=e.support,
                       mount_height=e.mount_height, wear=False)(
            lambda asset=asset: _assembly(asset))
    _ACTIVE["library"] = library
    return library


def deactivate() -> None:
    """Remove the active library's models from the catalog."""
    from simgen.catalog import registry

    active = _ACTIVE["library"]
    if active is None:
        return
    for asset in active.assets:
        if registry.is_registered(asset.entry.name):
            registry.unregister(asset.entry.name)
    _ACTIVE["library"] = None


def _unchanged(library: AssetLibrary, folder: Path) -> bool:
    """True when `folder` is the library's and its manifest and mesh files hash as they did."""
    def unchanged(asset: LoadedAsset) -> bool:
        mesh = checked_file(folder, folder, asset.entry.file)
        assert mesh is not None
        return (checked_sha256(folder, folder, asset.entry.file) == asset.sha256
                and all(checked_sha256(folder, mesh.parent, name) == sha
                        for name, sha in asset.companions))

    try:
        return (library.folder == folder
                and checked_sha256(folder, folder, MANIFEST_NAME) == library.manifest_sha256
                and all(unchanged(a) for a in library.assets))
    except (OSError, PathRefused):
        return False


def use_assets(folder: str | Path) -> AssetLibrary:
    """Load the assets folder and register its models. The active library is kept as it is when
    its files are unchanged (hashed, not parsed again): a build asks several times."""
    folder = Path(folder).resolve()
    active = _ACTIVE["library"]
    if active is not None and _unchanged(active, folder):
        return active
    return activate(load_library(folder))


def activate_recorded(scene: dict) -> None:
    """Register the assets a built scene.json records (nothing when it records none), checking
    that every mesh file still has the sha256 the scene was built with."""
    record = scene.get("assets")
    if not record:
        return
    library = use_assets(record["folder"])
    now = library.record()["models"]
    for name, source in record["models"].items():
        if now.get(name) != source:
            raise UserError(f"scene.json: assets.models.{name}: {source['file']} (or a file it "
                            f"reads) in {record['folder']} changed since the scene was built "
                            "(sha256)")


# --- furnishing -----------------------------------------------------------------------------------


def asset_rules(library: AssetLibrary, room_type: str, furnished: set[str]):
    """The furniture rules that place the library's new classes in a room of `room_type`
    (`furnished`: the classes its program already places, which a surface class needs)."""
    from simgen.config import FurnitureRule

    furnished = set(furnished)
    heads = {cls: [a.entry for a in library.assets if a.entry.cls == cls]
             for cls in library.new_classes}
    # floor and wall classes first, so that a surface class may stand on a user class
    order = sorted(heads, key=lambda cls: heads[cls][0].on is not None)
    rules = []
    for cls in order:
        head = heads[cls][0]
        if room_type not in head.rooms or cls in furnished:
            continue
        if head.on is not None and head.on not in furnished:
            continue
        rules.append(FurnitureRule(cls=cls, count=head.count, on=head.on, models=len(heads[cls])))
        furnished.add(cls)
    return tuple(rules)


def furnishing_preset(preset):
    """`preset` with the rules that place its assets' new classes (unchanged without assets).
    Registers the assets folder the preset names."""
    from simgen.config import validate_preset

    if preset.assets is None:
        return preset
    library = use_assets(preset.assets)
    programs = []
    for rp in preset.room_programs:
        furnished = {r.cls for r in rp.furniture}
        extra = asset_rules(library, rp.type, furnished)
        programs.append(dataclasses.replace(rp, furniture=rp.furniture + extra))
    furnishing = validate_preset(dataclasses.replace(preset, room_programs=tuple(programs)))
    check_fit(library, furnishing)
    return furnishing


def _model_size(asset: LoadedAsset) -> np.ndarray:
    vertices = np.concatenate([v for v, _, _ in asset.parts])
    return vertices.max(0) - vertices.min(0)


def _largest_room(programs) -> tuple[float, float]:
    """The largest floor (sides, long first) the programs' size ranges allow."""
    sides = [tuple(sorted((rp.size[0][1], rp.size[1][1]), reverse=True)) for rp in programs]
    return max(sides, key=lambda s: s[0] * s[1])


def check_fit(library: AssetLibrary, preset) -> None:
    """UserError, before any work, for a model no room of `preset` that places its class could
    hold at its smallest twin scale (with [randomise]'s smallest shape scale): a footprint larger
    than the largest such room allows, or a height above the highest wall (a model that fits
    only some rooms is a furnishing warning)."""
    import math

    from simgen.catalog import MAX_SCALE_CHANGE
    from simgen.pipeline.furnish import footprint_fits

    shrink = (1.0 - MAX_SCALE_CHANGE * preset.twin_variation) * math.exp(-preset.randomise.shape)
    height = preset.wall_height[1]
    path = library.folder / MANIFEST_NAME
    for i, asset in enumerate(library.assets):
        e = asset.entry
        programs = [rp for rp in preset.room_programs
                    if any(r.cls == e.cls for r in (*rp.furniture, *rp.clutter))]
        if not programs:
            continue  # no room places the class: nothing is asked of it
        size = _model_size(asset)
        smallest = size * shrink
        if smallest[2] + (e.mount_height or 0.0) <= height and any(
                footprint_fits(tuple(smallest[:2]), _largest_room([rp])) for rp in programs):
            continue
        w, d = _largest_room(programs)
        field = "scale" if e.scale is not None else "size" if e.size is not None else "file"
        extent = " x ".join(f"{v:.3g}" for v in size)
        raise UserError(f"{path}: models[{i}].{field}: {e.name} is {extent} m: it fits in no room "
                        f"that places {e.cls!r} (the largest is {w:g} x {d:g} m, walls up to "
                        f"{height:g} m)")


def scene_record(preset) -> dict:
    """The scene.json entries a build with `preset` adds: {"assets": ...} or nothing."""
    if preset.assets is None:
        return {}
    return {"assets": use_assets(preset.assets).record()}
