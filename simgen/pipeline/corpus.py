"""Corpora: `simgen build --scenes N` builds the scenes of seeds --seed .. --seed+N-1 into one
folder (docs/formats.md, "Corpus"):

    OUT/corpus.json        what was asked: the preset, the build options, the first seed, N,
                           and the optional per-frame streams (--streams) when any
    OUT/scene_0000/ ...    one built scene per seed (scene_K has seed --seed + K), each written
                           by `simgen build` itself: staged in OUT/.scene_K.partial, locked,
                           renamed into place when complete
    OUT/manifest.jsonl     one line per finished scene, in scene order

A reader (`scene_folders`) takes a corpus only whole: each of corpus.json's N scenes must be
there, listed in the manifest with the sha256 of its scene.json and built with corpus.json's
config, its seed and its streams (every sequence holding exactly their folders); anything less
(a build interrupted, or an --overwrite with other options or streams killed midway, leaving
scenes of the old corpus beside the new) is refused in one line, so a corpus of mixed scenes is
never read as one. A folder without corpus.json (built before it)
gives its non-hidden subfolders holding a scene.json. The build is resumable per scene: `--resume`
keeps the finished scenes, rebuilds those an interrupted --overwrite left of the older corpus,
finishes the interrupted ones from their staging folders and builds the rest; a finished scene is never
built twice. The scenes do not depend on the executor (simgen.pipeline.executors) nor on --workers: a scene
built on Ray is byte-identical to the same seed built here, and to `simgen build --seed S` of the
same flags and --streams.
"""

from __future__ import annotations

import json
import re
import shutil
import time
from contextlib import contextmanager
from dataclasses import dataclass, replace
from pathlib import Path

from simgen.config import scene_config
from simgen.errors import UserError
from simgen.io.atomic import write_text_atomic
from simgen.io.dataset_paths import JSON_FILE_LIMIT, TABLE_FILE_LIMIT, file_sha256
from simgen.io.staging import recorded_scene
from simgen.limits import SEED_MAX

MANIFEST = "manifest.jsonl"
CORPUS_FILE = "corpus.json"
CORPUS_FORMAT = "simgen-corpus/1"
MAX_SCENES = 10_000  # scene_0000 .. scene_9999 (and the 4-digit scene field of ReID crop names)
SCENE_NAME = re.compile(r"^scene_(\d{4})$")


def scene_name(index: int) -> str:
    return f"scene_{index:04d}"


# ---------------------------------------------------------------------------------------------
# Reading a corpus (light: no build imports, for `simgen reid` and `simgen stats`)


def is_corpus(folder: Path) -> bool:
    """A folder `simgen build --scenes` made: it holds corpus.json or manifest.jsonl."""
    folder = Path(folder)
    return folder.is_dir() and ((folder / CORPUS_FILE).is_file() or (folder / MANIFEST).is_file())


def _subfolders_with_scene(folder: Path) -> list[Path]:
    """The non-hidden subfolders of `folder` holding a scene.json, sorted by name."""
    return sorted(p for p in Path(folder).iterdir()
                  if p.is_dir() and not p.name.startswith(".") and (p / "scene.json").is_file())


def _bounded(path: Path, limit: int) -> bytes:
    """A corpus file's bytes, read only as a bounded regular file (a FIFO there never blocks)."""
    from simgen.io.dataset_paths import read_regular_bytes

    return read_regular_bytes(path, limit, path.name)


def _read_request(path: Path) -> dict:
    """corpus.json, checked enough to read the corpus by; UserError for a corrupt one."""
    try:
        request = json.loads(_bounded(path, JSON_FILE_LIMIT).decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError):
        raise UserError(f"{path}: corrupt: rebuild the corpus with --overwrite") from None
    if not (isinstance(request, dict) and isinstance(request.get("scenes"), int)
            and isinstance(request.get("first_seed"), int)
            and isinstance(request.get("config"), dict)):
        raise UserError(f"{path}: no 'scenes', 'first_seed' and 'config': not a simgen corpus")
    return request


def request_streams(request: dict) -> list:
    """The optional streams corpus.json (or a manifest line) records; none when it has no key."""
    return request.get("streams", [])


def _first_record(path: Path) -> dict:
    """The first line of a frames.jsonl ({} when there is none to read)."""
    try:
        with open(path, "rb") as f:
            record = json.loads(f.readline() or b"{}")
    except (OSError, ValueError):
        return {}
    return record if isinstance(record, dict) else {}


def holds_streams(folder: Path, streams, records: bool = False) -> bool:
    """Every sequence folder of the scene (or staging) folder `folder` that exists holds the
    folders of exactly the optional streams `streams` that have files (a sequence's writer makes
    them all before its first frame). With `records`, also those with a frames.jsonl record
    alone: present when their name is a key of its first line (boxes), where it has one."""
    from simgen.render.streams import get_stream, optional_streams

    scene = recorded_scene(folder) or {}
    sequences = [folder / str(seq.get("name")) for seq in scene.get("sequences", [])]
    for seq in (s for s in sequences if s.is_dir()):
        first = _first_record(seq / "frames.jsonl") if records else {}
        for name in optional_streams():
            stream = get_stream(name)
            if stream.has_files:
                present = (seq / stream.folder).is_dir()
            elif first:
                present = name in first
            else:
                continue
            if present != (name in streams):
                return False
    return True


def _scene_of_request(folder: Path, request: dict, index: int, listed: dict) -> bool:
    """Scene `index` of the corpus is in place: listed in the manifest with its scene.json's
    sha256 and corpus.json's streams, built with corpus.json's config and seed, and holding the
    folders of those streams."""
    entry = listed.get(scene_name(index))
    path = folder / scene_name(index) / "scene.json"
    if entry is None or not path.is_file() or entry.get("scene_sha256") != file_sha256(path):
        return False
    streams = request_streams(request)
    if request_streams(entry) != streams or not holds_streams(path.parent, streams):
        return False
    config = json.loads(json.dumps(request["config"]))
    config.setdefault("options", {})["seed"] = request["first_seed"] + index
    return recorded_config(folder / scene_name(index)) == config


def scene_folders(folder: Path) -> list[Path]:
    """The scenes of a corpus, in order: all N of corpus.json's, each as the module docstring
    says; UserError naming how many are in place when any is not. A folder without corpus.json:
    its non-hidden subfolders holding a scene.json, sorted by name."""
    folder = Path(folder)
    if not (folder / CORPUS_FILE).is_file():
        return _subfolders_with_scene(folder)
    request = _read_request(folder / CORPUS_FILE)
    listed = {}
    if (folder / MANIFEST).is_file():
        listed = {e["scene"]: e for e in read_manifest(folder / MANIFEST)}
    present = [k for k in range(request["scenes"]) if _scene_of_request(folder, request, k, listed)]
    if len(present) < request["scenes"]:
        raise UserError(f"corpus {folder} is incomplete: {len(present)} of {request['scenes']} "
                        "scenes; --resume it (simgen build --scenes N --resume)")
    return [folder / scene_name(k) for k in present]


def expand_corpora(paths: list[Path]) -> list[Path]:
    """Scene folders for `paths`, where a corpus folder (one with no scene.json of its own)
    stands for its scenes in order; UserError for a corpus that has none yet."""
    out: list[Path] = []
    for path in map(Path, paths):
        if (path / "scene.json").is_file() or not is_corpus(path):
            out.append(path)
            continue
        scenes = scene_folders(path)
        if not scenes:
            raise UserError(f"corpus {path} has no finished scene yet (finish it with "
                            "simgen build --scenes N --resume)")
        out.extend(scenes)
    return out


def read_manifest(path: Path) -> list[dict]:
    """manifest.jsonl's entries; UserError naming the line of a malformed one."""
    entries = []
    try:
        text = _bounded(Path(path), TABLE_FILE_LIMIT).decode("utf-8")
    except UnicodeDecodeError:
        raise UserError(f"{path}: not UTF-8 text") from None
    for number, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        try:
            entry = json.loads(line)
        except json.JSONDecodeError:
            raise UserError(f"{path} line {number}: not a JSON object") from None
        if not isinstance(entry, dict) or not isinstance(entry.get("scene"), str):
            raise UserError(f"{path} line {number}: no 'scene' name")
        entries.append(entry)
    return entries


# ---------------------------------------------------------------------------------------------
# One scene: the task an executor runs (on this machine or a Ray worker)


@dataclass(frozen=True)
class SceneJob:
    index: int
    out: Path  # absolute: OUT/scene_K (on a shared folder when on a cluster)
    preset: object  # simgen.config.Preset
    options: object  # simgen.config.BuildOptions, seed already first seed + index
    overwrite: bool = False
    streams: tuple[str, ...] = ()  # the optional per-frame streams (simgen.render.streams)


def _json_form(value) -> object:
    return json.loads(json.dumps(value))


def recorded_config(folder: Path) -> object:
    """scene.json's "config" in a scene or staging folder (None when there is none to read)."""
    scene = recorded_scene(folder)
    return None if scene is None else scene.get("config")


def manifest_entry(folder: Path, index: int, seconds: float | None,
                   streams: tuple[str, ...] = ()) -> dict:
    """The manifest line of a finished scene folder, read from what is on disk; `streams`: the
    optional streams it was built with (recorded only when there are any)."""
    from simgen.io.dataset import read_image_list

    scene = json.loads(_bounded(folder / "scene.json", JSON_FILE_LIMIT).decode("utf-8"))
    sequences = [s["name"] for s in scene.get("sequences", [])]
    frames = sum(len(read_image_list(folder / name / "rgb.txt")) for name in sequences)
    entry = {"scene": folder.name, "index": index, "seed": scene["seed"],
             "preset": scene["config"]["preset"]["name"], "rooms": len(scene["rooms"]),
             "instances": len(scene["instances"]), "sequences": len(sequences), "frames": frames,
             "status": "complete", "seconds": seconds,
             "scene_sha256": file_sha256(folder / "scene.json")}
    return entry | ({"streams": list(streams)} if streams else {})


def run_scene(job: SceneJob) -> dict:
    """Build one scene of a corpus unless it is finished; returns its manifest line. Safe to run
    again after a kill (a retried Ray task): a finished scene is kept, an interrupted one
    resumes from its staging folder (a build of the same seed and options writes the same
    bytes, so resuming it equals starting over); one staged with other streams (an older
    corpus's) starts over."""
    from simgen.io.staging import LOCK_NAME, staging_dir
    from simgen.pipeline.build import build

    want = _json_form(scene_config(job.preset, job.options))
    if job.out.is_dir() and not job.overwrite:
        if recorded_config(job.out) != want:
            raise UserError(f"{job.out} was built with other options or another preset: rerun "
                            "with the same flags, or pass --overwrite")
        return manifest_entry(job.out, job.index, None, job.streams)
    stage = staging_dir(job.out)
    staged = stage.is_dir() and any(p.name != LOCK_NAME for p in stage.iterdir())
    # An interrupted build of this scene is finished, unless --overwrite meets one made with
    # other options (then it starts over); build() refuses one of other options otherwise.
    # One of other streams would leave their files beside this corpus's: it starts over.
    restart = staged and not holds_streams(stage, job.streams, records=True)
    resume = staged and not restart and (not job.overwrite or recorded_config(stage) in (None, want))
    started = time.perf_counter()
    build(job.preset, job.options, job.out, resume=resume, overwrite=job.overwrite or restart,
          progress=False, log=lambda _text: None, second_process=False, streams=job.streams)
    return manifest_entry(job.out, job.index, round(time.perf_counter() - started, 2), job.streams)


# ---------------------------------------------------------------------------------------------
# The corpus


def corpus_request(preset, options, scenes: int, streams: tuple[str, ...] = ()) -> dict:
    """corpus.json: what the corpus is made of (a --resume must ask for the same); "streams"
    only when there are any, so a corpus without them reads as before they existed."""
    from simgen import __version__

    config = scene_config(preset, options)
    config["options"].pop("seed", None)
    request = {"format": CORPUS_FORMAT, "version": __version__, "scenes": scenes,
               "first_seed": options.seed, "config": config}
    return request | ({"streams": list(streams)} if streams else {})


def _streams_flag(streams: list) -> str:
    return f"--streams {' '.join(streams)}" if streams else "no --streams"


def write_manifest(out: Path, entries: dict[int, dict]) -> None:
    """Rewrite manifest.jsonl (atomically) with the finished scenes, in scene order."""
    write_text_atomic(out / MANIFEST, "".join(json.dumps(entries[k]) + "\n"
                                              for k in sorted(entries)))


@contextmanager
def _disk_errors(path: Path, out: Path):
    """An OSError while writing `path` of the corpus at `out` as one line naming the path (a
    write's ENOSPC names no file of its own)."""
    from simgen.io.staging import disk_error

    try:
        yield
    except OSError as exc:
        raise disk_error(exc, out, path) from None


def check_corpus_output(out: Path, request: dict, resume: bool, overwrite: bool) -> None:
    """Refuse, before anything is written, what the flags do not allow; same rules as one
    scene's build (nothing existing is touched without --resume or --overwrite)."""
    from simgen.io.staging import LOCK_NAME, check_out_location

    check_out_location(out)
    if out.exists() and not out.is_dir():
        raise UserError(f"output path exists and is not a folder: {out}")
    if not out.exists() or not any(p.name != LOCK_NAME for p in out.iterdir()):
        if resume and not overwrite:
            raise UserError(f"nothing to resume: no corpus at {out}")
        return
    if not (out / CORPUS_FILE).is_file():
        raise UserError(f"{out} is not a corpus simgen built (no {CORPUS_FILE}): refusing to "
                        "build into it; give another --out")
    if not (resume or overwrite):
        raise UserError(f"corpus exists: {out} (pass --resume to finish it or --overwrite to "
                        "rebuild it)")
    if overwrite:
        return
    try:
        old = json.loads(_bounded(out / CORPUS_FILE, JSON_FILE_LIMIT).decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError):
        raise UserError(f"{out / CORPUS_FILE}: corrupt: pass --overwrite to start over") from None
    if isinstance(old, dict) and request_streams(old) != request_streams(request):
        raise UserError(f"the corpus at {out} was built with {_streams_flag(request_streams(old))}"
                        f"; this build asks for {_streams_flag(request_streams(request))}: rerun "
                        "with the same --streams, or pass --overwrite")
    mine = _json_form({k: v for k, v in request.items() if k != "version"})
    if not isinstance(old, dict) or {k: v for k, v in old.items() if k != "version"} != mine:
        raise UserError(f"the corpus at {out} was asked with other --scenes, --seed, options or "
                        "preset: rerun with the same flags, or pass --overwrite")


def _left_by_older_corpus(job: SceneJob, listed: dict | None) -> bool:
    """The scene folder is a simgen build of other options or streams that the manifest does
    not list as this corpus's: a scene of the corpus an interrupted --overwrite was replacing,
    which a --resume rebuilds (a listed scene of other options is still refused by run_scene).
    A scene listed with other streams is one too: the manifest predates corpus.json."""
    from simgen.io.staging import is_simgen_build

    if not (job.out / "scene.json").is_file() or not is_simgen_build(job.out):
        return False
    if listed is not None and listed.get("scene_sha256") == file_sha256(job.out / "scene.json"):
        return request_streams(listed) != list(job.streams)
    return (recorded_config(job.out) != _json_form(scene_config(job.preset, job.options))
            or not holds_streams(job.out, job.streams, records=True))


def plan_corpus(out: Path, preset, options, scenes: int, overwrite: bool,
                streams: tuple[str, ...] = ()) -> tuple[list[SceneJob], dict[int, dict]]:
    """The scenes still to build, and the manifest lines of those already finished."""
    old = {}
    if (out / MANIFEST).is_file():
        old = {e["scene"]: e for e in read_manifest(out / MANIFEST)}
    jobs, finished = [], {}
    for k in range(scenes):
        job = SceneJob(k, (out / scene_name(k)).resolve(), preset,
                       replace(options, seed=options.seed + k), overwrite, streams)
        if not overwrite and _left_by_older_corpus(job, old.get(job.out.name)):
            jobs.append(replace(job, overwrite=True))
        elif not overwrite and job.out.is_dir():
            entry = run_scene(job)  # a finished scene: checked and described, not rebuilt
            previous = old.get(entry["scene"], {})
            if previous.get("scene_sha256") == entry["scene_sha256"]:
                entry["seconds"] = previous.get("seconds")
            finished[k] = entry
        else:
            jobs.append(job)
    return jobs, finished


def build_corpus(preset, options, out: Path, scenes: int, *, executor: str = "local",
                 ray_address: str | None = None, resume: bool = False, overwrite: bool = False,
                 progress: bool = True, log=print, streams: tuple[str, ...] = ()) -> dict:
    """Build (or finish) the corpus of `scenes` seeds from options.seed; returns its summary.
    `streams`: optional per-frame streams every scene writes, as build()'s."""
    from simgen.io.progress import progress_bar
    from simgen.io.staging import LOCK_NAME, StageLock, is_simgen_build
    from simgen.pipeline.child_processes import sigint_deferred
    from simgen.pipeline.executors import get_executor, run_jobs
    from simgen.pipeline.generate import validate_options
    from simgen.render.streams import check_streams

    out = Path(out)
    streams = check_streams(streams)
    validate_options(options)
    get_executor(executor)
    if ray_address is not None and executor != "ray":
        raise UserError("--ray-address: only the ray executor joins a cluster (add --executor ray)")
    if not 1 <= scenes <= MAX_SCENES:
        raise UserError(f"--scenes: {scenes} is outside 1..{MAX_SCENES}")
    if options.seed + scenes - 1 > SEED_MAX:
        raise UserError(f"--scenes {scenes} from --seed {options.seed}: the last seed would be "
                        f"past {SEED_MAX}")
    started = time.perf_counter()
    request = corpus_request(preset, options, scenes, streams)
    check_corpus_output(out, request, resume, overwrite)
    jobs, finished = plan_corpus(out, preset, options, scenes, overwrite, streams)
    kept = len(finished)
    bars: list = []
    locks: list[StageLock] = []

    def start() -> None:  # the executor is ready (Ray joined): only now is anything written
        # a Ctrl-C meanwhile comes once the lock is held and the bar made (one cut short in
        # its constructor fails again when it is collected, with a traceback)
        with sigint_deferred():
            with _disk_errors(out, out):
                out.mkdir(parents=True, exist_ok=True)
                locks.append(StageLock.acquire(out))  # OUT/.lock: one corpus build at a time
            with _disk_errors(out / CORPUS_FILE, out):
                write_text_atomic(out / CORPUS_FILE, json.dumps(request, indent=1) + "\n")
            with _disk_errors(out / MANIFEST, out):
                write_manifest(out, finished)
            bars.append(progress_bar(total=scenes, initial=kept, unit="scene",
                             desc=f"corpus {out.name}", disable=not progress))

    def done(job: SceneJob, entry: dict) -> None:
        finished[job.index] = entry
        with _disk_errors(out / MANIFEST, out):
            write_manifest(out, finished)
        bars[0].update(1)
        if progress:
            bars[0].write(f"{entry['scene']} (seed {entry['seed']}): {entry['rooms']} rooms, "
                          f"{entry['instances']} instances, {entry['frames']} frames, "
                          f"{entry['seconds']} s")

    try:
        if jobs:
            run_jobs(executor, run_scene, jobs, cpus_per_task=options.workers, on_start=start,
                     on_done=done, address=ray_address, label=lambda job: scene_name(job.index))
        else:
            start()
        (out / LOCK_NAME).unlink(missing_ok=True)
    finally:
        for bar in bars:
            bar.close()
        for lock in locks:
            lock.release()
    if overwrite:  # scenes of an older, larger corpus are not part of this one
        for extra in _subfolders_with_scene(out):
            m = SCENE_NAME.match(extra.name)
            if m and int(m[1]) >= scenes and is_simgen_build(extra):
                shutil.rmtree(extra)
    summary = {"out": str(out), "scenes": len(finished), "built": len(finished) - kept,
               "kept": kept, "first_seed": options.seed, "executor": executor,
               "instances": sum(e["instances"] for e in finished.values()),
               "frames": sum(e["frames"] for e in finished.values()),
               "seconds": round(time.perf_counter() - started, 2)}
    log(format_summary(summary))
    return summary


def format_summary(s: dict) -> str:
    last = s["first_seed"] + s["scenes"] - 1
    kept = f", {s['kept']} already finished" if s["kept"] else ""
    scenes = (f"1 scene (seed {last}" if s["scenes"] == 1 else
              f"{s['scenes']} scenes (seeds {s['first_seed']}..{last}")
    return (f"built corpus {s['out']}: {scenes}; "
            f"{s['built']} built on {s['executor']}{kept}), {s['instances']} instances, "
            f"{s['frames']} frames; {Path(s['out']) / MANIFEST}; {s['seconds']:.1f} s")
