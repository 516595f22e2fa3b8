"""The Python API: generate a scene, render any camera pose, write a dataset.

Thin functions over the pipeline `simgen build` runs (simgen.pipeline.build's generate_scene,
make_renderer and build), so what they return is what the command writes:

    import numpy as np
    import simgen

    scene = simgen.generate_scene("default", seed=0, rooms=2, frames=60, size=(320, 240))
    pose = scene.poses("seq_00")[10]              # 4x4 camera-to-world, OpenCV camera frame
    with scene.renderer() as renderer:
        frame = renderer.render(pose, scene.lighting("seq_00", 10))
    frame.rgb, frame.depth, frame.instance        # (H, W, 3) uint8, (H, W) metres, (H, W) ids
    simgen.build_dataset("default", "out", seed=0, rooms=2, frames=60, size=(320, 240))

    built = simgen.load_scene("out")              # a built folder renders the same way
    with built.renderer() as renderer:
        frame = renderer.render(built.poses("seq_00")[10], built.lighting("seq_00", 10))

Conventions (docs/formats.md): world z-up in metres, camera frame OpenCV, poses camera-to-world,
depth in metres with 0 = nothing hit. Rendering needs EGL (PYOPENGL_PLATFORM=egl is set when unset).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np

from simgen.config import BuildOptions
from simgen.errors import UserError

# The build defaults are BuildOptions' (simgen.config); `simgen build`'s flags take them from here.
_BUILD_DEFAULTS = {f.name: f.default for f in fields(BuildOptions)}
DEFAULT_SEED: int = _BUILD_DEFAULTS["seed"]
DEFAULT_FPS: int = _BUILD_DEFAULTS["fps"]
DEFAULT_SIZE: tuple[int, int] = (_BUILD_DEFAULTS["width"], _BUILD_DEFAULTS["height"])


@dataclass
class Scene:
    """One scene: its scene.json content, its camera, and where poses and lighting come from
    (the generator, or a built folder's sequences)."""

    data: dict  # scene.json
    camera: object  # simgen.io.dataset.CameraModel
    preset: object | None = None  # simgen.config.Preset (generated scenes)
    options: object | None = None  # simgen.config.BuildOptions (generated scenes)
    generated: object | None = None  # simgen.pipeline.build.GeneratedScene (generated scenes)
    folder: Path | None = None  # the built folder (loaded scenes)
    _sequences: dict = field(default_factory=dict, repr=False)  # loaded simgen.io.dataset.Sequence

    @property
    def sequence_names(self) -> list[str]:
        return [s["name"] for s in self.data.get("sequences", [])] if self.folder is None \
            else sorted(p.name for p in self.folder.glob("seq_*") if p.is_dir())

    def _index(self, sequence: str | int) -> int:
        names = self.sequence_names
        if isinstance(sequence, int) and not isinstance(sequence, bool):
            if 0 <= sequence < len(names):
                return sequence
        elif sequence in names:
            return names.index(sequence)
        raise UserError(f"sequence: no sequence {sequence!r} (have: {', '.join(names)})")

    def _loaded(self, sequence: str | int):
        from simgen.io.dataset import open_sequence

        name = self.sequence_names[self._index(sequence)]
        if name not in self._sequences:
            self._sequences[name] = open_sequence(self.folder / name)
        return self._sequences[name]

    def poses(self, sequence: str | int) -> np.ndarray:
        """(N, 4, 4) camera-to-world poses of a sequence, as the build renders them."""
        if self.generated is not None:
            return self.generated.poses[self._index(sequence)].copy()
        return self._loaded(sequence).poses.copy()

    def lighting(self, sequence: str | int, frame: int) -> dict:
        """The lighting state of one frame of a sequence (frames.jsonl's "lighting")."""
        if self.generated is not None:
            from simgen.pipeline.light import frame_lighting

            k = self._index(sequence)
            n = len(self.generated.poses[k])
            _check_frame(frame, n)
            return frame_lighting(self.generated.sequences[k]["_profile"],
                                  self.generated.lights, frame, n)
        seq = self._loaded(sequence)
        _check_frame(frame, len(seq))
        lighting = seq.frames[frame].get("lighting") if frame < len(seq.frames) else None
        if not isinstance(lighting, dict):
            raise UserError(f"frames.jsonl of {seq.folder} has no lighting for frame {frame}")
        return lighting

    def uniform_lighting(self, level: float = 1.0, ambient: float = 0.3,
                         colour: tuple[float, float, float] = (1.0, 1.0, 1.0)) -> dict:
        """A lighting state with every ceiling light at `level`."""
        _check_number("level", level, 0.0, 100.0)
        _check_number("ambient", ambient, 0.0, 100.0)
        if not isinstance(colour, list | tuple) or len(colour) != 3:
            raise UserError(f"colour: expected 3 numbers (r, g, b in 0..1), got {colour!r}")
        for c in colour:
            _check_number("colour", c, 0.0, 1.0)
        return {"profile": "uniform", "ambient": float(ambient),
                "colour": [float(c) for c in colour],
                "lights": {int(lt["id"]): float(level) for lt in self.data["lights"]}}

    def renderer(self, camera=None, antialias: bool | None = None) -> Renderer:
        """A renderer of this scene (a GL context: close it, or use it in a `with` block)."""
        return Renderer(self, camera or self.camera, antialias)

    def render(self, pose: np.ndarray, lighting: dict, camera=None):
        """One frame (opens and closes a renderer: for many poses use `renderer()`)."""
        with self.renderer(camera) as r:
            return r.render(pose, lighting)

    def write(self, out: str | Path, *, overwrite: bool = False, resume: bool = False,
              progress: bool = False, workers: int = 1) -> dict:
        """Write this generated scene as a dataset, exactly as `simgen build` does."""
        if self.preset is None:
            raise UserError(f"write: this scene was loaded from {self.folder}, it is written "
                            "already")
        from simgen.pipeline.build import build

        options = _replace(self.options, workers=workers)
        return build(self.preset, options, Path(out), resume=resume, overwrite=overwrite,
                             progress=progress, log=_silent if not progress else print)


class Renderer:
    """Renders any camera pose of a scene: colour, metric depth and instance ids."""

    def __init__(self, scene: Scene, camera, antialias: bool | None = None):
        os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
        from simgen.pipeline.build import make_renderer

        self.scene = scene
        self.camera = camera
        self._renderer = make_renderer(scene.data, camera, antialias)

    def render(self, pose: np.ndarray, lighting: dict):
        """A simgen.render.renderer.RenderedFrame: rgb (H, W, 3) uint8, depth (H, W) float32 metres
        (0 = nothing hit), instance (H, W) uint16 (0 = structure), visible {id: pixels}."""
        if self._renderer is None:
            raise UserError("render: the renderer is closed")
        return self._renderer.render(check_pose(pose), check_lighting(lighting))

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __enter__(self) -> Renderer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _silent(*_args, **_kwargs) -> None:
    return None


def _check_number(name: str, value, lo: float, hi: float) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.floating | np.integer):
        raise UserError(f"{name}: expected a number in [{lo:g}, {hi:g}], got {value!r}")
    if not math.isfinite(value) or not lo <= value <= hi:
        raise UserError(f"{name}: {value!r} is outside [{lo:g}, {hi:g}]")
    return float(value)


def _check_frame(frame: int, n: int) -> None:
    if isinstance(frame, bool) or not isinstance(frame, int | np.integer) or not 0 <= frame < n:
        raise UserError(f"frame: {frame!r} is outside 0..{n - 1}")


def check_pose(pose) -> np.ndarray:
    """A finite 4x4 rigid camera-to-world matrix (rotation orthonormal, det +1, last row 0 0 0 1)."""
    try:
        m = np.asarray(pose, dtype=np.float64)
    except (TypeError, ValueError):
        raise UserError("pose: expected a 4x4 camera-to-world matrix of numbers") from None
    if m.shape != (4, 4):
        raise UserError(f"pose: expected a 4x4 camera-to-world matrix, got shape {m.shape}")
    if not np.all(np.isfinite(m)):
        raise UserError("pose: has non-finite values")
    r = m[:3, :3]
    if (not np.allclose(r.T @ r, np.eye(3), atol=1e-6) or np.linalg.det(r) < 0
            or not np.allclose(m[3], [0, 0, 0, 1])):
        raise UserError("pose: not a rigid transform (rotation must be orthonormal with det +1, "
                        "last row 0 0 0 1)")
    return m


def check_lighting(lighting) -> dict:
    """A lighting state: {"ambient": number, "colour": [r, g, b], "lights": {id: level}}."""
    if not isinstance(lighting, dict):
        raise UserError("lighting: expected a dict with ambient, colour and lights "
                        "(e.g. scene.lighting('seq_00', 0))")
    for key in ("ambient", "colour", "lights"):
        if key not in lighting:
            raise UserError(f"lighting: missing {key!r}")
    _check_number("lighting.ambient", lighting["ambient"], 0.0, 100.0)
    colour = lighting["colour"]
    if not isinstance(colour, list | tuple) or len(colour) != 3:
        raise UserError("lighting.colour: expected 3 numbers (r, g, b in 0..1)")
    for c in colour:
        _check_number("lighting.colour", c, 0.0, 1.0)
    if not isinstance(lighting["lights"], dict):
        raise UserError("lighting.lights: expected a dict {light id: level}")
    for key, level in lighting["lights"].items():
        _check_number(f"lighting.lights[{key!r}]", level, 0.0, 100.0)
    return lighting


def _replace(options, **changes):
    from dataclasses import replace

    return replace(options, **changes)


def build_options(preset, *, seed: int = DEFAULT_SEED, rooms: int | None = None,
                  sequences: int | None = None, frames: int | None = None,
                  fps: int = DEFAULT_FPS, stride: int | None = None,
                  size: tuple[int, int] = DEFAULT_SIZE, workers: int = 1,
                  antialias: bool = False):
    """simgen.config.BuildOptions from keyword arguments, with the CLI flags' defaults and bounds:
    rooms / sequences None = the preset's, frames None = the whole tour, stride None = the
    preset's trajectory.stride. The one constructor of build options: `simgen build`
    (simgen.cli.build.build_request) calls it too."""
    from simgen.pipeline.generate import validate_options

    if not (isinstance(size, list | tuple) and len(size) == 2):
        raise UserError(f"--size: expected (width, height), got {size!r}")
    options = BuildOptions(rooms=preset.rooms if rooms is None else rooms, seed=seed,
                           sequences=preset.sequences if sequences is None else sequences,
                           frames=frames, fps=fps, stride=stride,
                           width=size[0], height=size[1], workers=workers,
                           antialias=bool(antialias))
    validate_options(options)
    return options


def load_preset(preset):
    """A Preset from a name in scenes/, a path to a .toml file, or a Preset."""
    from simgen.config import Preset
    from simgen.config import load_preset as load

    if isinstance(preset, Preset):
        return preset
    if not isinstance(preset, str | Path):
        raise UserError(f"preset: expected a preset name or a .toml path, got {preset!r}")
    return load(str(preset))


def with_sensor(preset, sensor: str | None):
    """`preset` with the sensor model `sensor` (as `--sensor`: naming the preset's own model keeps
    its parameter overrides, another takes that model's defaults; None: unchanged)."""
    from simgen.config import SensorConfig
    from simgen.sensors import get_sensor

    if sensor is None or sensor == preset.sensor.name:
        return preset
    get_sensor(sensor, "sensor")  # a one-line error naming the valid ones
    return _replace(preset, sensor=SensorConfig(name=sensor))


def generate_scene(preset="default", *, seed: int = DEFAULT_SEED, rooms: int | None = None,
                   sequences: int | None = None, frames: int | None = None,
                   fps: int = DEFAULT_FPS, stride: int | None = None,
                   size: tuple[int, int] = DEFAULT_SIZE,
                   antialias: bool = False) -> Scene:
    """Generate a scene (layout, furniture, physics, lights, trajectories) without rendering or
    writing anything: `simgen build`'s first stages, with the same seed giving the same scene.
    The keywords are `simgen build`'s flags (frames: at most this many saved frames, None = the
    whole tour; fps: the sensor clock; stride: keep every K-th sensor frame)."""
    from simgen.pipeline.generate import camera_for, scene_to_dict
    from simgen.pipeline.generate import generate_scene as generate

    p = load_preset(preset)
    options = build_options(p, seed=seed, rooms=rooms, sequences=sequences, frames=frames,
                            fps=fps, stride=stride, size=size, antialias=antialias)
    gen = generate(p, options)
    data = scene_to_dict(gen, p, options)
    return Scene(data=data, camera=camera_for(options, p.trajectory.hfov_deg), preset=p,
                 options=options, generated=gen)


def load_scene(folder: str | Path) -> Scene:
    """A built scene folder, to render any pose of it (its first sequence's camera)."""
    from simgen.io.dataset import open_scene, open_sequence

    dataset = open_scene(Path(folder))
    first = open_sequence(dataset.folder / dataset.sequence_names[0])
    scene = Scene(data=dataset.scene, camera=first.camera, folder=dataset.folder)
    scene._sequences[first.name] = first
    return scene


def build_dataset(preset="default", out: str | Path = "out", *, seed: int = DEFAULT_SEED,
                  rooms: int | None = None, sequences: int | None = None, frames: int | None = None,
                  fps: int = DEFAULT_FPS, stride: int | None = None,
                  size: tuple[int, int] = DEFAULT_SIZE, workers: int = 1, antialias: bool = False,
                  resume: bool = False, overwrite: bool = False, progress: bool = False,
                  sensor: str | None = None, streams: tuple[str, ...] = ()) -> dict:
    """Build a dataset folder, exactly like `simgen build` (returns its summary). Named
    build_dataset, not build: `simgen.pipeline.build` is the module of the pipeline. `sensor`: as
    `--sensor` (a simgen.sensors name; None: the preset's [sensor], ideal by default); `streams`:
    as `--streams`, optional per-frame outputs (simgen.render.streams, e.g. ("normals",))."""
    from simgen.pipeline.build import build

    p = with_sensor(load_preset(preset), sensor)
    options = build_options(p, seed=seed, rooms=rooms, sequences=sequences, frames=frames,
                            fps=fps, stride=stride, size=size, workers=workers,
                            antialias=antialias)
    return build(p, options, Path(out), resume=resume, overwrite=overwrite, progress=progress,
                 log=print if progress else _silent, streams=tuple(streams))


def open_dataset(folder: str | Path):
    """The reader of a built folder (simgen.io.dataset.SceneDataset: scene.json, sequences)."""
    from simgen.io.dataset import open_scene

    return open_scene(Path(folder))
