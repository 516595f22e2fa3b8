"""simgen: synthetic indoor RGB-D scenes with repeated furniture, for object ReID and localization.

Importing the package is cheap: GL, pybullet and torch are imported only inside the modules that
need them. The Python API (simgen.api, described in docs/formats.md and README.md):

    simgen.generate_scene(preset, seed=..., ...)  -> Scene: poses(), lighting(), renderer(), write()
    simgen.load_scene(folder)                     -> Scene of a built folder
    simgen.build_dataset(preset, out, ...)        -> writes a dataset, as `simgen build`
    simgen.open_dataset(folder)                   -> the readers of a built folder
"""

__version__ = "0.1.0"

_API = ("generate_scene", "load_scene", "build_dataset", "open_dataset", "Scene", "Renderer")
__all__ = ["__version__", *_API]


def __getattr__(name: str):
    if name in _API:
        from simgen import api

        return getattr(api, name)
    raise AttributeError(f"module 'simgen' has no attribute {name!r}")
