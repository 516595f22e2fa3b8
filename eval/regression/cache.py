"""The stage cache: one folder per stage under OUT/cache/, keyed by the stage's configuration and
a fingerprint of the code it runs, so a rerun redoes only what changed."""

from __future__ import annotations

import hashlib
import importlib.util
import json
import os
import re
import shutil
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from simgen_eval.regression.figures import digest_of, write_json

BENCH_DIR = Path(__file__).resolve().parent
SUITE_DIR = BENCH_DIR.parent / "suites"
STAGE_MARKER = ".bench-stage.json"
STAGE_FOLDER = re.compile(r"(?P<name>[a-z0-9_-]+)-(?P<key>[0-9a-f]{12})")  # NAME-KEY, made by run()


def is_stage_folder(path: Path, name: str | None = None) -> bool:
    """A folder StageCache.run made (NAME-KEY, KEY twelve hex digits), of stage `name` if given:
    the only entries of a cache folder that simgen deletes."""
    match = STAGE_FOLDER.fullmatch(path.name)
    return bool(match) and path.is_dir() and not path.is_symlink() and \
        (name is None or match["name"] == name)


def clear_cache(root: Path) -> None:
    """`simgen bench --fresh`: remove the stage folders under `root`, and `root` if nothing else
    is left; files and folders of any other name are not simgen's and stay."""
    root = Path(root)
    if not root.is_dir() or root.is_symlink():
        return
    for entry in root.iterdir():
        if is_stage_folder(entry):
            shutil.rmtree(entry)
    if not any(root.iterdir()):
        root.rmdir()


def package_folder(name: str) -> Path:
    """The folder of an installed package, found by its import name (a checkout's or a wheel's)."""
    spec = importlib.util.find_spec(name)
    if spec is None or not spec.submodule_search_locations:
        raise ValueError(f"code_fingerprint: {name!r} is not an importable package")
    return Path(next(iter(spec.submodule_search_locations))).resolve()


def code_fingerprint(*packages: str) -> str:
    """Hash of the source files of the given packages (import names), so that a cached stage is
    redone when the code that produced it changes. simgen_eval.regression and the suite files are
    left out: what they pass to a stage is part of the stage's configuration already."""
    digest = hashlib.sha256()
    for package in packages:
        folder = package_folder(package)
        for path in sorted(folder.rglob("*")):
            if path.suffix not in (".py", ".toml") or BENCH_DIR in path.parents or \
                    SUITE_DIR in path.parents:
                continue
            digest.update(f"{package}/{path.relative_to(folder)}".encode())
            digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


@dataclass(frozen=True)
class Stage:
    name: str
    config: dict
    code: str
    make: Callable[[Path], None]  # make(folder): the stage's work, writing into folder


@dataclass(frozen=True)
class StageRecord:
    name: str
    folder: Path
    cached: bool
    seconds: float


class StageCache:
    """Stage folders under cache/, named NAME-KEY. A folder counts only with its marker, written
    after the stage finished; folders of the same NAME with another key are removed."""

    def __init__(self, root: Path, log: Callable[[str], None]):
        self.root = Path(root)
        self.log = log
        self.records: list[StageRecord] = []

    def run(self, name: str, config: dict, code: str, make: Callable[[Path], None]) -> Path:
        folder, key = self._prepare(name, config, code)
        if self._cached(name, folder, key):
            return folder
        started = time.perf_counter()
        self.log(f"{name}: running")
        make(folder)
        self._finish(Stage(name, config, code, make), folder, key, started)
        return folder

    def run_parallel(self, stages: Sequence[Stage], slots: int) -> list[Path]:
        """Stages that do not depend on each other: the uncached ones run `slots` at a time, each
        in a process of its own (so each `make` must pickle: a module-level function or a
        functools.partial of one), the cached ones are reused; their folders in stage order.
        With one uncached stage, or one slot, they run here one after another as run() does."""
        first_record = len(self.records)
        prepared = [(stage, *self._prepare(stage.name, stage.config, stage.code))
                    for stage in stages]
        todo = [(stage, folder, key) for stage, folder, key in prepared
                if not self._cached(stage.name, folder, key)]
        if len(todo) <= 1 or slots <= 1:
            for stage, folder, key in todo:
                started = time.perf_counter()
                self.log(f"{stage.name}: running")
                stage.make(folder)
                self._finish(stage, folder, key, started)
        else:
            self._run_in_processes(todo, slots)
        order = {stage.name: i for i, stage in enumerate(stages)}
        self.records[first_record:] = sorted(self.records[first_record:],
                                             key=lambda record: order[record.name])
        return [folder for _, folder, _ in prepared]

    def _run_in_processes(self, todo: list[tuple[Stage, Path, str]], slots: int) -> None:
        from concurrent.futures import ProcessPoolExecutor, wait

        from simgen.pipeline.child_processes import (
            SigintBlockedContext,
            die_with_parent,
            main_module_hidden,
            sigint_deferred,
            stop_pool,
        )

        started = time.perf_counter()
        self.log(f"{', '.join(stage.name for stage, _, _ in todo)}: running, "
                 f"{min(slots, len(todo))} at a time")
        # spawned with SIGINT blocked and dying with this process: a Ctrl-C is this process's
        # to handle, and a killed bench leaves no training writing into its cache
        pool = ProcessPoolExecutor(min(slots, len(todo)), mp_context=SigintBlockedContext(),
                                   initializer=die_with_parent, initargs=(os.getpid(),))
        try:
            with sigint_deferred(), main_module_hidden():  # submit starts the processes
                futures = [pool.submit(stage.make, folder) for stage, folder, _ in todo]
            wait(futures)
            for future in futures:
                future.result()  # the first failure, in stage order
        except BaseException:
            stop_pool(pool)
            raise
        pool.shutdown(wait=True)
        for stage, folder, key in todo:
            self._finish(stage, folder, key, started)

    def _prepare(self, name: str, config: dict, code: str) -> tuple[Path, str]:
        """The stage's folder and key; folders of the same stage with another key removed."""
        from simgen import __version__

        key = digest_of({"config": config, "code": code, "version": __version__})[:12]
        folder = self.root / f"{name}-{key}"
        for stale in self.root.glob(f"{name}-*"):
            if stale != folder and is_stage_folder(stale, name):
                shutil.rmtree(stale, ignore_errors=True)
        return folder, key

    def _cached(self, name: str, folder: Path, key: str) -> bool:
        """Whether the folder holds the finished stage (recorded so); else it is cleared."""
        marker = folder / STAGE_MARKER
        if marker.is_file() and json.loads(marker.read_text()).get("key") == key:
            self.log(f"{name}: cached ({folder})")
            self.records.append(StageRecord(name, folder, True, 0.0))
            return True
        if folder.exists():
            shutil.rmtree(folder)
        return False

    def _finish(self, stage: Stage, folder: Path, key: str, started: float) -> None:
        folder.mkdir(parents=True, exist_ok=True)
        write_json(folder / STAGE_MARKER, {"key": key, "config": stage.config, "code": stage.code})
        seconds = time.perf_counter() - started
        self.log(f"{stage.name}: done in {seconds:.1f} s")
        self.records.append(StageRecord(stage.name, folder, False, seconds))
