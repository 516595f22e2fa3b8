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

Every problem with a manifest or a mesh is one UserError naming the file and the field; it is
raised while the build request is checked, before anything is written.
"""

from __future__ import annotations

import dataclasses
import hashlib
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from simgen.errors import UserError
from simgen.options import OptionError, load_options, option
from simgen.pipeline.rooms import room_type_names

MANIFEST_NAME = "assets.toml"
MESH_SUFFIXES = (".glb", ".gltf", ".obj")
AXES = ("+x", "-x", "+y", "-y", "+z", "-z")
# The axes a format means when the manifest does not say: glTF is +Y up with its front along +Z;
# OBJ has no convention, so simgen's own (z up, front +y, as URDF models use) is assumed.
DEFAULT_AXES = {".glb": ("+y", "+z"), ".gltf": ("+y", "+z"), ".obj": ("+z", "+y")}
DEFAULT_RGB = (0.6, 0.6, 0.6)  # a part whose file gives no colour
SOURCE_MATERIAL = "source"  # the material that keeps the file's own colours
MIN_EXTENT = 0.005  # metres: a model thinner than this on any axis is refused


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


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def read_manifest(folder: Path) -> tuple[AssetManifest, str]:
    """The checked manifest of an assets folder and the sha256 of its bytes."""
    folder = Path(folder)
    if not folder.is_dir():
        raise UserError(f"assets folder {folder} does not exist or is not a folder")
    path = folder / MANIFEST_NAME
    if not path.is_file():
        raise UserError(f"assets folder {folder} has no {MANIFEST_NAME}")
    try:
        raw = path.read_bytes()
        data = tomllib.loads(raw.decode("utf-8"))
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


def _axis(text: str) -> np.ndarray:
    v = np.zeros(3)
    v["xyz".index(text[1])] = 1.0 if text[0] == "+" else -1.0
    return v


def frame_rotation(up: str, front: str) -> np.ndarray:
    """The rotation R (p_model = R p_file) that turns file axis `up` to +z and `front` to +y."""
    z, y = _axis(up), _axis(front)
    if abs(float(z @ y)) > 0.5:
        raise ValueError(f"up {up} and front {front} must be perpendicular")
    return np.stack([np.cross(y, z), y, z])


def _face_rgb(mesh) -> tuple[float, float, float]:
    """One colour for a mesh of the file: the area-weighted mean of its face colours (a texture
    is sampled at the vertices); DEFAULT_RGB when the file gives none."""
    visual = mesh.visual
    if visual is None or visual.kind is None:
        return DEFAULT_RGB
    try:
        if visual.kind == "texture":  # sampled at the vertices, averaged over each face
            vertex = np.asarray(visual.to_color().vertex_colors, dtype=np.float64)
            colours = vertex[np.asarray(mesh.faces)].mean(axis=1)
        else:
            colours = visual.face_colors
    except Exception:  # a texture trimesh cannot sample: fall back to the material's colour
        colours = None
    if colours is None or len(colours) != len(mesh.faces):
        main = getattr(getattr(visual, "material", None), "main_color", None)
        if main is None:
            return DEFAULT_RGB
        return tuple(round(float(c) / 255.0, 4) for c in np.asarray(main)[:3])  # type: ignore
    weights = np.asarray(mesh.area_faces, dtype=np.float64)
    if not weights.sum() > 0:
        weights = np.ones(len(colours))
    rgb = (np.asarray(colours, dtype=np.float64)[:, :3] * weights[:, None]).sum(0) / weights.sum()
    return tuple(round(float(c) / 255.0, 4) for c in rgb)  # type: ignore[return-value]


def _recording_resolver(folder: Path):
    """A trimesh resolver that notes the sha256 of every file a mesh reads beside it (an OBJ's
    .mtl and textures, a .gltf's buffers and images)."""
    import trimesh

    class Recording(trimesh.resolvers.FilePathResolver):
        def __init__(self, source: str):
            super().__init__(source)
            self.read: dict[str, str] = {}

        def get(self, name: str):
            data = super().get(name)
            self.read[name.strip()] = hashlib.sha256(data).hexdigest()
            return data

    return Recording(str(folder))


def read_mesh(path: Path, companions: dict[str, str] | None = None
              ) -> list[tuple[np.ndarray, np.ndarray, tuple[float, float, float]]]:
    """(vertices, faces, rgb) of every triangle mesh in the file, node transforms applied (file
    frame). ValueError, with the reason, when the file holds no readable triangles. `companions`,
    when given, receives name -> sha256 of the other files the mesh read."""
    import trimesh

    resolver = _recording_resolver(path.parent)
    try:
        scene = trimesh.load(str(path), force="scene", process=False, resolver=resolver)
    except Exception as exc:  # trimesh raises many kinds for a broken file
        raise ValueError(f"{type(exc).__name__}: {exc}".splitlines()[0]) from None
    if companions is not None:
        companions.update(sorted(resolver.read.items()))
    parts = []
    for node in sorted(scene.graph.nodes_geometry):  # by name: the same part order every run
        transform, geometry = scene.graph[node]
        mesh = scene.geometry[geometry]
        if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
            continue
        vertices = np.asarray(mesh.vertices, dtype=np.float64)
        vertices = vertices @ np.asarray(transform)[:3, :3].T + np.asarray(transform)[:3, 3]
        faces = np.asarray(mesh.faces, dtype=np.int64)
        if not np.isfinite(vertices).all():
            raise ValueError("it has non-finite vertex coordinates")
        if faces.min() < 0 or faces.max() >= len(vertices):
            raise ValueError("a face refers to a vertex that does not exist")
        parts.append((vertices, faces, _face_rgb(mesh)))
    if not parts:
        raise ValueError("it holds no triangles")
    return parts


def to_model_frame(parts, entry: AssetModel, suffix: str):
    """The parts rotated into the model frame (z up, front +y) and scaled: by `scale`, or per
    axis to exactly `size`. ValueError when the result is thinner than MIN_EXTENT on an axis."""
    up_default, front_default = DEFAULT_AXES[suffix]
    rotation = frame_rotation(entry.up or up_default, entry.front or front_default)
    turned = [(v @ rotation.T, f, rgb) for v, f, rgb in parts]
    stacked = np.concatenate([v for v, _, _ in turned])
    extent = stacked.max(0) - stacked.min(0)
    if entry.size is not None:
        if (extent <= 0).any():
            raise ValueError(f"it is flat (extent {extent.round(6).tolist()} after up/front)")
        gain = np.asarray(entry.size) / extent
    else:
        gain = np.full(3, entry.scale if entry.scale is not None else 1.0)
    out = [(v * gain, f, rgb) for v, f, rgb in turned]
    size = extent * gain
    if (size < MIN_EXTENT).any():
        raise ValueError(f"its size is {np.round(size, 4).tolist()} m: under {MIN_EXTENT} m on an "
                         "axis (give scale or size)")
    return tuple(out)


def load_library(folder: Path) -> AssetLibrary:
    """Read and check the manifest and every mesh of an assets folder (nothing is registered)."""
    folder = Path(folder).resolve()
    manifest, manifest_sha = read_manifest(folder)
    path = folder / MANIFEST_NAME
    loaded = []
    for i, entry in enumerate(manifest.models):
        where = f"{path}: models[{i}].file"
        mesh_path = folder / entry.file
        if not mesh_path.is_file():
            raise UserError(f"{where}: {entry.file!r} does not exist in {folder}")
        try:
            sha = _sha256(mesh_path)
        except OSError as exc:
            raise UserError(f"{where}: cannot read {entry.file!r}: {exc.strerror}") from None
        companions: dict[str, str] = {}
        try:
            parts = to_model_frame(read_mesh(mesh_path, companions), entry,
                                   mesh_path.suffix.lower())
        except ValueError as exc:
            raise UserError(f"{where}: cannot use {entry.file!r} as a mesh: {exc}") from None
        loaded.append(LoadedAsset(entry, sha, parts, tuple(sorted(companions.items()))))
    procedural = _procedural_classes()
    new = tuple(dict.fromkeys(m.cls for m in manifest.models if m.cls not in procedural))
    return AssetLibrary(folder, manifest_sha, tuple(loaded), new)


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
    try:
        return (library.folder == folder
                and _sha256(folder / MANIFEST_NAME) == library.manifest_sha256
                and all(_sha256(folder / a.entry.file) == a.sha256
                        and all(_sha256((folder / a.entry.file).parent / name) == sha
                                for name, sha in a.companions)
                        for a in library.assets))
    except OSError:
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
    return validate_preset(dataclasses.replace(preset, room_programs=tuple(programs)))


def scene_record(preset) -> dict:
    """The scene.json entries a build with `preset` adds: {"assets": ...} or nothing."""
    if preset.assets is None:
        return {}
    return {"assets": use_assets(preset.assets).record()}
