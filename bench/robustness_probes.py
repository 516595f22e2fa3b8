"""The probe table of bench.robustness: issue 33's defects 1-22 and wording items as probes over
hostile names, bad files, links, concurrent writers, kills and non-finite flags.

Every probe shares the small datasets `prepare` builds once (SHARED): a one-room scene `ds`, its
ReID set `R`, a finished 2-step training run `T`, the scene again with its amodal masks `dsa`
(for `export bop`) and, where a selected probe needs them, a 3-epoch run `T3` (the uninterrupted
reference of the kill probes) and a 2-scene corpus `corpus`.
A probe copies one before it changes it (Ctx.copy). bench.robustness_cases holds the probes of
kills, races and the staging folders."""

from __future__ import annotations

import json
import os
import resource
import shutil
import subprocess
import sys
from pathlib import Path

from bench.robustness_core import Ctx, Probe, simgen_command

BUILD = ["--size", "160x120", "--frames", "12", "--rooms", "1", "--stride", "15", "--quiet"]
REID = ["--frame-step", "1", "--min-pixels", "50", "--quiet"]
TRAIN = ["--device", "cpu", "--quiet"]
LOCALIZE = ["--embedder", "oracle", "--map-every", "2", "--map-offset", "0", "--query-every", "3",
            "--query-offset", "1", "--quiet"]
SHARED = {
    "ds": ["build", *BUILD, "--out", "{root}/ds"],
    "R": ["reid", "{root}/ds", "--out", "{root}/R", *REID],
    "T": ["train", "{root}/R", "--out", "{root}/T", "--max-steps", "2", *TRAIN],
    "T3": ["train", "{root}/R", "--out", "{root}/T3", "--epochs", "3", *TRAIN],
    "corpus": ["build", *BUILD, "--scenes", "2", "--out", "{root}/corpus"],
    "dsa": ["build", *BUILD, "--streams", "amodal", "--out", "{root}/dsa"],
}
ALWAYS = ("ds", "R", "T", "dsa")
SETUP_SECONDS = 15.0


def prepare(root: Path, probes: list[Probe], needs: dict[str, tuple[str, ...]] | None = None
            ) -> dict[str, Path]:
    """The shared datasets the selected probes need (`needs`: probe name -> datasets beyond
    ALWAYS; this module's NEEDS by default), built once under `root`."""
    root.mkdir(parents=True)
    needs = NEEDS if needs is None else needs
    wanted = {*ALWAYS, *(key for p in probes for key in needs.get(p.name, ()))}
    shared = {}
    for key, template in SHARED.items():
        if key not in wanted:
            continue
        argv = [*simgen_command(), *(a.format(root=root) for a in template)]
        env = {**os.environ, "PYOPENGL_PLATFORM": "egl"}
        proc = subprocess.run(argv, capture_output=True, text=True, env=env, timeout=600)
        if proc.returncode != 0:
            raise RuntimeError(f"shared {key}: {' '.join(argv)} failed: {proc.stderr.strip()[-500:]}")
        shared[key] = root / key
    return shared


NEEDS: dict[str, tuple[str, ...]] = {}  # probe name -> shared datasets beyond ALWAYS


# --- what each command writes, and how a probe runs it -------------------------------------------

def reader_argv(command: str, dataset, out) -> list:
    """`simgen COMMAND` reading `dataset` and writing `out` (bytes or str paths)."""
    return {
        "reid": lambda: ["reid", dataset, "--out", out, *REID],
        "localize": lambda: ["localize", dataset, "--out", out, *LOCALIZE],
        "coco": lambda: ["export", "coco", dataset, "--out", out, "--quiet"],
        "view": lambda: ["view", dataset, "--out", out, "--quiet"],
        "stats": lambda: ["stats", dataset],
        "bop": lambda: ["export", "bop", dataset, "--out", out, "--quiet"],
        "evaluate": lambda: ["evaluate", dataset, "--out", out, "--embedder", "colorhist", "--quiet"],
    }[command]()


READERS = ("reid", "localize", "coco", "view")
OUTPUT_FILE = {"reid": "meta.json", "localize": "results.json", "coco": "seq_00.json", "view": "",
               "build": "scene.json", "train": "last.pt", "evaluate": "results.json",
               "bop": "camera.json"}
SOURCE = {"train": "R", "evaluate": "R", "bop": "dsa"}  # the shared input of each reader ("ds")


def source_of(command: str) -> str:
    return SOURCE.get(command, "ds")


def out_name(command: str, stem: str | bytes) -> str | bytes:
    """A --out for `command` named after `stem` (a recording's name ends in .rrd)."""
    if command != "view":
        return stem
    return stem + (b".rrd" if isinstance(stem, bytes) else ".rrd")


def wrote(ctx: Ctx, command: str, out) -> bool:
    """`command` left its output at exactly `out`."""
    path = ctx.path(out)
    return path.is_file() if command == "view" else (path / OUTPUT_FILE[command]).is_file()


def check_wrote(ctx: Ctx, proc, command: str, out) -> None:
    if proc.code == 0 and not wrote(ctx, command, out):
        ctx.fail(f"exit 0 but no {command} output at {os.fsdecode(out)!r}")


def writer_argv(ctx: Ctx, command: str, out) -> list:
    """`simgen COMMAND` on the shared inputs, writing `out`."""
    if command == "build":
        return ["build", *BUILD, "--out", out]
    if command == "train":
        return ["train", ctx.shared["R"], "--out", out, "--max-steps", "1", "--eval-every", "0",
                *TRAIN]
    return reader_argv(command, ctx.shared[source_of(command)], out)


# --- bad files ------------------------------------------------------------------------------------

GARBAGE = b"\x89PNG\r\n\x1a\n" + bytes(range(256)) * 8 + b"\xff\xfe\xfd not an image"


def replace_with(path: Path, kind: str, outside: Path | None = None) -> None:
    """Put a bad thing of `kind` where the file `path` was."""
    data = path.read_bytes() if path.is_file() else b""
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    elif path.exists() or path.is_symlink():
        path.unlink()
    if kind == "zero":
        path.write_bytes(b"")
    elif kind == "truncated":
        path.write_bytes(data[: len(data) // 2])
    elif kind == "garbage":
        path.write_bytes(GARBAGE)
    elif kind == "directory":
        path.mkdir()
        (path / "inside.txt").write_text("a folder where a file was\n")
    elif kind == "fifo":
        os.mkfifo(path)
    elif kind == "devzero":
        path.symlink_to("/dev/zero")
    elif kind == "outside-link":
        path.symlink_to(outside)
    elif kind == "dangling-link":
        path.symlink_to(path.with_name("no-such-file"))
    elif kind == "sparse":
        with open(path, "wb") as f:
            f.truncate(2 * 1024**3)
    else:
        raise ValueError(kind)


def first_frame(dataset: Path, stream: str) -> Path:
    return sorted((dataset / "seq_00" / stream).iterdir())[0]


FRAME_KINDS = ("zero", "truncated", "garbage", "directory", "fifo", "devzero", "outside-link",
               "dangling-link")
# the streams a command decodes: a bad file there must be refused, elsewhere it may pass
DECODES = {"reid": {"rgb", "depth", "instance"}, "localize": {"rgb", "depth", "instance"},
           "coco": {"instance"}, "view": {"rgb", "depth", "instance"}}


def kind_defect(kind: str) -> str:
    """The defect of issue 33 a bad file of `kind` is a case of."""
    return {"zero": "12", "truncated": "12", "fifo": "19", "devzero": "19", "sparse": "19",
            "outside-link": "22"}.get(kind, "-")


def bad_frame_probe(command: str, stream: str, kind: str) -> Probe:
    def body(ctx: Ctx) -> None:
        ds = ctx.copy("ds")
        frame = first_frame(ds, stream)
        replace_with(frame, kind, first_frame(ctx.shared["ds"], stream))
        strict = stream in DECODES[command]
        proc = ctx.simgen(*reader_argv(command, ds, out_name(command, "out")), timeout=60,
                          refuse=strict, expect=frame.name if strict else None)
        check_wrote(ctx, proc, command, out_name(command, "out"))

    quick = (command, stream, kind) in {("view", "rgb", "zero"), ("localize", "depth", "fifo"),
                                        ("view", "depth", "devzero"), ("reid", "rgb", "truncated")}
    return Probe(f"frame-{kind}-{stream}-{command}", kind_defect(kind), "bad-file", body, 2.0, quick)


META_FILES = ("seq_00/camera.json", "seq_00/rgb.txt", "seq_00/depth.txt", "seq_00/groundtruth.txt",
              "seq_00/frames.jsonl", "scene.json")
META_KINDS = ("zero", "garbage", "directory", "fifo")


def bad_meta_probe(command: str, rel: str, kind: str) -> Probe:
    def body(ctx: Ctx) -> None:
        ds = ctx.copy("ds")
        replace_with(ds / rel, kind)
        proc = ctx.simgen(*reader_argv(command, ds, out_name(command, "out")), timeout=60,
                          refuse=True, expect=Path(rel).name)
        check_wrote(ctx, proc, command, out_name(command, "out"))

    quick = (command, rel, kind) in {("reid", "scene.json", "fifo"),
                                     ("localize", "seq_00/groundtruth.txt", "garbage")}
    return Probe(f"meta-{kind}-{rel.replace('/', '-')}-{command}", "19" if kind == "fifo" else "-",
                 "bad-file", body, 2.0, quick)


CKPT_KINDS = ("zero", "truncated", "garbage", "directory", "fifo", "devzero")


def bad_checkpoint_probe(use: str, kind: str) -> Probe:
    def body(ctx: Ctx) -> None:
        t = ctx.copy("T")
        name = "last.pt" if use == "resume" else "best.pt"
        replace_with(t / name, kind)
        if use == "resume":
            ctx.simgen("train", ctx.shared["R"], "--out", t, "--resume", *TRAIN, timeout=60,
                       refuse=True, expect=name)
        else:
            ctx.simgen("localize", ctx.shared["ds"], "--out", "L", *LOCALIZE[2:], "--embedder",
                       f"dator:{t / name}", timeout=60, refuse=True, expect=name)

    return Probe(f"checkpoint-{kind}-{use}", "19" if kind in ("fifo", "devzero") else "-",
                 "bad-file", body, 4.0, (use, kind) == ("localize", "fifo"))


TORCH_EDIT = """
import math, sys, torch
path, what = sys.argv[1], sys.argv[2]
state = torch.load(path, map_location="cpu", weights_only=False)
if what == "nan":
    for key in ("model", "state_dict", "model_state"):
        if key in state:
            for tensor in state[key].values():
                if torch.is_tensor(tensor) and tensor.is_floating_point():
                    tensor.fill_(math.nan)
else:
    field, value = what.split("=")
    def put(d):
        for k, v in d.items():
            if k == field:
                d[k] = int(value)
            elif isinstance(v, dict):
                put(v)
    put(state)
torch.save(state, path)
"""


def edited_checkpoint_probe(what: str, use: str) -> Probe:
    """Defect 17: a checkpoint with NaN weights, a negative epoch or seed."""
    def body(ctx: Ctx) -> None:
        t = ctx.copy("T")
        name = "best.pt" if use == "localize" else "last.pt"
        subprocess.run([sys.executable, "-c", TORCH_EDIT, str(t / name), what], check=True,
                       capture_output=True)
        if use == "resume":
            ctx.simgen("train", ctx.shared["R"], "--out", t, "--resume", *TRAIN, timeout=90,
                       refuse=True, expect=what.split("=")[0])
        else:
            ctx.simgen("localize", ctx.shared["ds"], "--out", "L", *LOCALIZE[2:], "--embedder",
                       f"dator:{t / name}", timeout=90, refuse=True, expect="dator")

    return Probe(f"checkpoint-edited-{what}-{use}", "17", "bad-file", body, 8.0, what == "nan")


# --- assets ---------------------------------------------------------------------------------------

EXAMPLE_ASSETS = Path(__file__).resolve().parents[1] / "examples" / "assets"
CRATE = '[[models]]\ncls = "crate"\nmodel = "cube"\nfile = "{file}"\n{size}\nplacement = "free"\n' \
        'mass = 4.0\nrooms = ["office", "living_room"]\ncount = [1, 1]\n'


def asset_folder(ctx: Ctx, file: str = "crate.obj", size: str = "size = [0.4, 0.4, 0.4]") -> Path:
    folder = ctx.path("assets")
    folder.mkdir()
    shutil.copy(EXAMPLE_ASSETS / "crate.obj", folder / "crate.obj")
    (folder / "assets.toml").write_text(CRATE.format(file=file, size=size))
    return folder


def bad_asset_probe(target: str, kind: str) -> Probe:
    def body(ctx: Ctx) -> None:
        folder = asset_folder(ctx)
        replace_with(folder / target, kind)
        proc = ctx.simgen("build", *BUILD, "--assets", folder, "--out", "b", timeout=60,
                          refuse=True, expect=target)
        if kind in ("directory", "fifo", "devzero") and "does not exist" in proc.stderr:
            ctx.fail(f"a {kind} given as {target} is called 'does not exist'")

    defect = "19" if kind in ("sparse", "fifo", "devzero") else "wording"
    return Probe(f"asset-{kind}-{target}", defect, "bad-file", body, 3.0,
                 (target, kind) in {("crate.obj", "directory"), ("crate.obj", "sparse")})


def escaping_asset_probe(how: str) -> Probe:
    """Defect 22: a manifest or mesh that names a file outside its folder."""
    def body(ctx: Ctx) -> None:
        secret = ctx.path("secret.obj")
        shutil.copy(EXAMPLE_ASSETS / "crate.obj", secret)
        folder = asset_folder(ctx)
        if how == "dotdot":
            (folder / "assets.toml").write_text(CRATE.format(file="../secret.obj", size=""))
        elif how == "absolute":
            (folder / "assets.toml").write_text(CRATE.format(file=str(secret), size=""))
        elif how == "link":
            (folder / "crate.obj").unlink()
            (folder / "crate.obj").symlink_to(secret)
        elif how == "mtllib":
            obj = (folder / "crate.obj").read_text()
            (folder / "crate.obj").write_text("mtllib ../../../../../../etc/passwd\n" + obj)
        elif how == "gltf-uri":
            import trimesh  # noqa: PLC0415 (heavy: only this probe needs it)

            trimesh.load(folder / "crate.obj", force="mesh").export(folder / "crate.gltf")
            doc = json.loads((folder / "crate.gltf").read_text())
            doc.setdefault("buffers", [{}])[0]["uri"] = "../../etc/passwd"
            (folder / "crate.gltf").write_text(json.dumps(doc))
            (folder / "assets.toml").write_text(CRATE.format(file="crate.gltf", size=""))
        ctx.simgen("build", *BUILD, "--assets", folder, "--out", "b", timeout=60, refuse=True)

    return Probe(f"asset-escape-{how}", "22", "security", body, 3.0, how == "mtllib")


def huge_scale_probe(line: str) -> Probe:
    """Defect 15: an asset so big that none is placed must be said, not silently dropped."""
    def body(ctx: Ctx) -> None:
        folder = asset_folder(ctx, size=line)
        proc = ctx.simgen("build", *BUILD, "--assets", folder, "--out", "b", timeout=60)
        said = "crate" in (proc.stdout + proc.stderr).replace("crate/cube", "")
        if proc.code == 0 and not said:
            ctx.fail(f"{line}: exit 0 and no word about the crates it could not place")

    return Probe(f"asset-huge-{line.split()[0]}-{line.split()[-1].strip('[]')}", "15", "assets",
                 body, 4.0, line == "scale = 1e6")


# --- hostile names --------------------------------------------------------------------------------

NAMES = {"nonutf8": b"caf\xe9", "newline": "new\nline", "dash": "-lead", "spaces": "my data set",
         "long": "n" * 250, "toolong": "n" * 300, "unicode": "donn\u00e9es-\u2603"}


def hostile_out_probe(command: str, label: str) -> Probe:
    def body(ctx: Ctx) -> None:
        out = out_name(command, NAMES[label])
        refuse = label == "toolong"
        proc = ctx.simgen(*writer_argv(ctx, command, out), timeout=90, refuse=refuse)
        check_wrote(ctx, proc, command, out)

    return Probe(f"name-out-{label}-{command}", "16" if label == "nonutf8" else "-", "names", body,
                 4.0, (command, label) in {("build", "nonutf8"), ("reid", "newline")})


def hostile_input_probe(command: str, label: str) -> Probe:
    def body(ctx: Ctx) -> None:
        name = NAMES[label]
        dataset = ctx.copy(source_of(command), name)
        if command == "train":
            argv = ["train", os.fsencode(dataset), "--out", "T", "--max-steps", "1",
                    "--eval-every", "0", *TRAIN]
            out = "T"
        else:
            out = out_name(command, "out")
            argv = reader_argv(command, os.fsencode(dataset), out)
        proc = ctx.simgen(*argv, timeout=90)
        if command != "stats":
            check_wrote(ctx, proc, command, out)
        elif proc.code == 0 and "Traceback" not in proc.stderr and not proc.stdout.strip():
            ctx.fail("stats printed nothing")

    return Probe(f"name-input-{label}-{command}", "16" if label == "nonutf8" else "-", "names",
                 body, 4.0, (command, label) in {("view", "nonutf8"), ("localize", "nonutf8"),
                                                 ("coco", "spaces")})


# --- non-finite numbers in every numeric flag -----------------------------------------------------

FLOAT_FLAGS = {"reid": ("--margin", "--max-border-cut", "--test-fraction"),
               "localize": ("--te-threshold", "--re-threshold")}
INT_FLAGS = {"build": ("--rooms", "--seed", "--sequences", "--frames", "--fps", "--stride",
                       "--workers", "--scenes"),
             "reid": ("--min-pixels", "--frame-step", "--triplets-per-anchor", "--seed"),
             "view": ("--map-every", "--every"),
             "localize": ("--map-every", "--map-offset", "--query-every", "--query-offset",
                          "--max-queries", "--min-pixels", "--k-best", "--top-m",
                          "--feature-threads", "--seed"),
             "train": ("--epochs", "--max-steps", "--eval-every", "--seed", "--threads"),
             "stats": ("--min-pixels", "--min-objects")}
NON_FINITE = ("nan", "inf", "-inf", "1e309")


def flag_argv(ctx: Ctx, command: str, flag: str, value: str) -> list:
    if command == "stats":
        return ["stats", ctx.shared["ds"], flag, value]
    return [*writer_argv(ctx, command, out_name(command, "out")), flag, value]


def non_finite_probe(command: str, flag: str, value: str) -> Probe:
    def body(ctx: Ctx) -> None:
        ctx.simgen(*flag_argv(ctx, command, flag, value), timeout=60, refuse=True,
                   expect=flag.lstrip("-") if flag.startswith("--") else flag)

    quick = (command, flag, value) in {("reid", "--margin", "nan"), ("build", "--size", "infx120"),
                                       ("localize", "--noise", "drop=nan")}
    safe = value.replace("=", "-").replace(",", "-")
    return Probe(f"nonfinite-{command}{flag}={safe}", "-", "numbers", body,
                 2.5 if command == "train" else 0.6, quick)


def non_finite_probes() -> list[Probe]:
    probes = []
    for command, flags in FLOAT_FLAGS.items():
        probes += [non_finite_probe(command, f, v) for f in flags for v in NON_FINITE]
    for command, flags in INT_FLAGS.items():
        values = ("nan",) if command == "localize" else ("nan", "1e309")
        probes += [non_finite_probe(command, f, v) for f in flags for v in values]
    probes += [non_finite_probe("build", "--size", v) for v in ("nanx120", "infx120", "160x1e309")]
    probes += [non_finite_probe("localize", "--noise", v)
               for v in ("drop=nan", "erode=inf", "merge=-inf", "dilate=1e309")]
    return probes


def all_probes() -> list[Probe]:
    """This module's probes (bench.robustness adds bench.robustness_cases')."""
    streams = ("rgb", "depth", "instance")
    probes = [bad_frame_probe(c, s, k) for c in ("reid", "view") for s in streams for k in FRAME_KINDS]
    probes += [bad_frame_probe("localize", s, k) for s in streams
               for k in ("zero", "fifo", "devzero", "outside-link")]
    probes += [bad_frame_probe("coco", "instance", k) for k in ("zero", "fifo", "devzero", "outside-link")]
    probes += [bad_meta_probe("reid", rel, k) for rel in META_FILES for k in META_KINDS]
    probes += [bad_meta_probe("localize", rel, k) for rel in META_FILES for k in ("zero", "fifo")]
    probes += [bad_meta_probe("view", rel, k) for rel in ("scene.json", "seq_00/frames.jsonl",
                                                          "seq_00/camera.json") for k in META_KINDS]
    probes += [bad_meta_probe("coco", rel, k) for rel in ("scene.json", "seq_00/frames.jsonl",
                                                          "seq_00/camera.json") for k in ("zero", "fifo")]
    probes += [bad_meta_probe(c, "seq_00/frames.jsonl", "devzero") for c in ("reid", "view")]
    probes += [bad_checkpoint_probe(u, k) for u in ("resume", "localize") for k in CKPT_KINDS]
    probes += [edited_checkpoint_probe(w, u) for w, u in (("nan", "localize"), ("epoch=-3", "resume"),
                                                           ("seed=-1", "resume"))]
    probes += [bad_asset_probe("crate.obj", k)
               for k in ("zero", "truncated", "garbage", "directory", "fifo", "devzero", "sparse")]
    probes += [bad_asset_probe("assets.toml", k) for k in ("zero", "garbage", "directory", "fifo")]
    probes += [escaping_asset_probe(h) for h in ("dotdot", "absolute", "link", "mtllib", "gltf-uri")]
    probes += [huge_scale_probe(line) for line in ("scale = 1e6", "scale = 1e3",
                                                   "size = [40.0, 40.0, 40.0]")]
    probes += [hostile_out_probe(c, n) for c in ("build", "reid", "localize", "coco", "view", "train")
               for n in NAMES]
    probes += [hostile_input_probe(c, n) for c in (*READERS, "train") for n in NAMES
               if n not in ("toolong", "long")]
    probes += [hostile_input_probe("stats", n) for n in ("nonutf8", "newline", "dash")]
    probes += non_finite_probes()
    return probes


def limit_file_size(size: int):
    """A preexec function: files past `size` bytes fail to write (EFBIG), as on a full disk."""
    def limit() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (size, size))
    return limit


PROBES = all_probes()
