"""The probes of bench.robustness that race, kill and publish: a user's folders beside an
output, two writers of one output at once, SIGINT and SIGKILL at moments found by polling the
output folder followed by --resume, Ray's processes, full disks (RLIMIT_FSIZE: a write past the
limit fails with EFBIG, as one on a full disk fails with ENOSPC) and linked datasets."""

from __future__ import annotations

import json
import os
import shutil
import signal
import time
from pathlib import Path

from bench.robustness_core import Ctx, Probe, digest
from bench.robustness_probes import (
    BUILD,
    REID,
    TRAIN,
    asset_folder,
    check_wrote,
    limit_file_size,
    out_name,
    reader_argv,
    source_of,
    writer_argv,
    wrote,
)

NEEDS: dict[str, tuple[str, ...]] = {}


def staged_frames(stage: Path) -> int:
    return sum(1 for _ in stage.glob("seq_*/rgb/*.png")) if stage.is_dir() else 0


def names_in(folder: Path) -> set[str]:
    return {p.name for p in folder.iterdir()} if folder.is_dir() else set()


def hidden_leftovers(folder: Path, keep: set[str]) -> list[str]:
    """Hidden names in `folder` beyond `keep`: staging folders, temporaries a run left."""
    return sorted(n for n in names_in(folder) - keep if n.startswith(".") and
                  not n.startswith(".probe-"))


# --- user folders beside an output (defects 1-4, 10) ---------------------------------------------

def build_beside_probe(planted: str) -> Probe:
    """Defects 1 and 3: `build --overwrite` of a build must keep the user's hidden folders."""
    def body(ctx: Ctx) -> None:
        ctx.copy("ds", "b5")
        ctx.plant(f"{planted}/keep.txt")
        ctx.simgen("build", *BUILD, "--seed", "1", "--out", "b5", "--overwrite")

    return Probe(f"beside-build-{planted}", "1", "data-loss", body, 4.0, planted == ".b5.old")


def reid_beside_probe(planted: str, overwrite: bool) -> Probe:
    """Defect 3: stale-folder cleaning must delete only what simgen marked as its own."""
    def body(ctx: Ctx) -> None:
        if overwrite:
            ctx.simgen("reid", ctx.shared["ds"], "--out", "R9", *REID)
        ctx.plant(f"{planted}/mine.txt")
        ctx.simgen("reid", ctx.shared["ds"], "--out", "R9", *REID, "--seed", "4",
                   *(["--overwrite"] if overwrite else []))

    return Probe(f"beside-reid-{planted}{'-overwrite' if overwrite else ''}", "3", "data-loss", body,
                 2.0, planted == ".R9.partial-999998-mine")


FOREIGN = {"reid": ('meta.json:{"name": "app"}', "meta.json:{}", ".simgen-reid:x", "crops.csv:a,b"),
           "localize": ('results.json:{"rows": []}',), "coco": ("seq_00.json:{}",),
           "train": ("notes.txt:mine",), "build": ("scene.json:{}",),
           "evaluate": ('results.json:{"rows": []}',), "bop": ("camera.json:{}",)}
KEEPS_NAMED = ("reid", "train")  # the file planted must survive too (elsewhere: the src/ tree)


def foreign_overwrite_probe(command: str, index: int) -> Probe:
    """Defect 2: --overwrite of a folder the command did not write keeps the user's files."""
    name, text = FOREIGN[command][index].split(":", 1)

    def body(ctx: Ctx) -> None:
        ctx.plant("app/src/main.py", b"print('the user's program')\n")
        planted = ctx.plant(f"app/{name}", text.encode())
        if command not in KEEPS_NAMED:
            del ctx.kept[planted]
        ctx.simgen(*writer_argv(ctx, command, "app"), "--overwrite")

    return Probe(f"foreign-overwrite-{command}-{index}-{name}", "2", "data-loss", body, 3.0,
                 (command, index) == ("reid", 0))


TINY_SUITE = """description = "robustness probe: a tiny suite"
[scenes]
rooms = 1
seeds = [0]
sequences = 2
frames = 24
size = "160x120"
[reid]
frame_step = 1
min_pixels = 50
query_sequences = ["seq_01"]
seed = 0
evaluate = ["colorhist"]
[localize]
embedders = ["oracle"]
protocols = ["same"]
map_seq = "seq_00"
map_every = 2
query_every = 3
query_offset = 1
max_queries = 0
seed = 0
[tolerance]
success_rate = 10.0
median_te = 0.05
median_re = 0.03
mAP = 3.0
"""


def bench_argv(ctx: Ctx, out: str, *flags: str) -> list:
    suite = ctx.path("tiny.toml")
    if not suite.exists():
        suite.write_text(TINY_SUITE)
    return ["bench", "--suite", suite, "--out", out, "--update-baseline", "--quiet", *flags]


def bench_fresh_probe() -> Probe:
    """Defect 4: `bench --fresh` empties only the stage folders it made in cache/."""
    def body(ctx: Ctx) -> None:
        ctx.plant("benchout/cache/important.txt")
        ctx.plant("benchout/cache/scene-s0-notmine/keep.txt")
        ctx.simgen(*bench_argv(ctx, "benchout", "--fresh"), timeout=180)

    return Probe("beside-bench-fresh", "4", "data-loss", body, 15.0, True)


def linked_out_probe(command: str) -> Probe:
    """Defect 10: an --out that is a symbolic link to an earlier output, with --overwrite: refused
    in one line (or written through), the earlier output intact, and a second run alike."""
    def body(ctx: Ctx) -> None:
        target, link = out_name(command, "b3"), out_name(command, "linkb3")
        first = ctx.simgen(*writer_argv(ctx, command, target))
        if first.code != 0:
            return ctx.fail(f"could not write the first output {target}")
        ctx.keep(ctx.path(target))
        ctx.path(link).symlink_to(target)
        runs = [ctx.simgen(*writer_argv(ctx, command, link), "--overwrite") for _ in range(2)]
        if runs[0].code != runs[1].code:
            ctx.fail(f"a second --overwrite through the link exits {runs[1].code}, the first "
                     f"{runs[0].code}")
        if runs[0].code == 0:  # written through the link: what it wrote replaced nothing of b3
            del ctx.kept[ctx.path(target)]
            check_wrote(ctx, runs[0], command, link)
        left = hidden_leftovers(ctx.root, set())
        if left:
            ctx.fail(f"left {left}")

    return Probe(f"linked-out-{command}", "10", "links", body, 6.0, command == "build")


# --- two writers at once (defects 6, 14) ---------------------------------------------------------

def two_writers_probe(command: str, round_: int = 0) -> Probe:
    def body(ctx: Ctx) -> None:
        out = out_name(command, "TT")
        argv = bench_argv(ctx, "TT") if command == "bench" else writer_argv(ctx, command, out)
        runs = [ctx.start(*argv) for _ in range(2)]
        procs = [ctx.finish(r, 240) for r in runs]
        codes = sorted(p.code for p in procs if p.code is not None)
        if codes != [0, 2]:
            return ctx.fail(f"two writers at once exit {[p.code for p in procs]}, not one 0 and "
                            f"one 2")
        loser = next(p for p in procs if p.code == 2)
        loser.expect = "exist|another"
        if "pid unknown" in loser.stderr:
            ctx.fail(f"the loser names no pid: {loser.stderr.strip()}")
        if command == "train":
            epochs = [json.loads(line).get("epoch") for line in
                      ctx.path("TT/log.jsonl").read_text().splitlines() if line.strip()]
            if epochs != sorted(set(epochs)):
                ctx.fail(f"log.jsonl epochs {epochs}")
        if command != "bench" and not wrote(ctx, command, out):
            ctx.fail("no output after the winner's exit 0")

    defect = "14" if command == "build" else "6"
    return Probe(f"two-writers-{command}{'-' + str(round_) if round_ else ''}", defect,
                 "concurrency", body, 40.0 if command == "bench" else 6.0,
                 command in ("build", "reid", "train") and not round_)



# --- kills at moments found by polling, then --resume (defects 5, 8, 9, 13, 17, 18) --------------

IGNORED_AFTER_S = 5.0  # a process that exits 0 this long after a Ctrl-C has ignored it
BUILD_MOMENTS = {"staging": 0, "frame1": 1, "half": 12, "last": 22}
LONG_BUILD = [str(int(a) * 50) if BUILD[i - 1] == "--frames" else a for i, a in enumerate(BUILD)]


def build_kill_probe(sig: int, moment: str) -> Probe:
    """A single-scene build killed at `moment`, then --resume: the same bytes as the shared
    uninterrupted build (its folder has the same name), no traceback after Ctrl-C."""
    def body(ctx: Ctx) -> None:
        stage, frames = ctx.path(".ds.partial"), BUILD_MOMENTS[moment]
        run = ctx.start("build", *BUILD, "--out", "ds")
        ctx.wait_until(lambda: stage.is_dir() and staged_frames(stage) >= frames, run)
        kill(ctx, run, sig)
        resumed = ctx.simgen("build", *BUILD, "--out", "ds", "--resume")
        if resumed.code == 2 and "nothing to resume" in resumed.stderr.lower() and wrote(
                ctx, "build", "ds"):
            resumed.expect = None
        elif resumed.code != 0:
            return ctx.fail(f"--resume after {signal.Signals(sig).name} at {moment} exits "
                            f"{resumed.code}")
        if digest(ctx.path("ds")) != digest(ctx.shared["ds"]):
            ctx.fail(f"the resumed build differs from an uninterrupted one ({moment})")
        if hidden_leftovers(ctx.root, set()):
            ctx.fail(f"left {hidden_leftovers(ctx.root, set())}")

    name = signal.Signals(sig).name
    defect = "17" if sig == signal.SIGINT else "-"
    return Probe(f"kill-build-{name}-{moment}", defect, "kills", body, 5.0,
                 moment == "frame1" and sig == signal.SIGINT)


def kill(ctx: Ctx, run, sig: int):
    """`sig` to the process group of `run`; SIGINT must end it in a documented way (130, or 0 if
    it had finished), other signals are no crash of its own."""
    run.signal(sig)
    proc = ctx.finish(run, 60)
    if sig == signal.SIGINT:
        proc.sent_signal = False
        if proc.code not in (0, 130, None):
            ctx.fail(f"Ctrl-C ends it with exit {proc.code}, not 130")
        elif proc.code == 0 and run.signalled_at is not None \
                and proc.seconds - run.signalled_at > IGNORED_AFTER_S:  # (None: it had ended)
            ctx.fail(f"Ctrl-C at {run.signalled_at:.1f} s was lost: it ran on to exit 0 at "
                     f"{proc.seconds:.1f} s")
    return proc


def corpus_kill_probe(sig: int, moment: str) -> Probe:
    """Defect 18: Ctrl-C (or SIGKILL) of a corpus build, early (by time: nothing is on disk yet)
    or once its first scene is listed; a SIGKILL-ed one resumes to the uninterrupted scenes."""
    def body(ctx: Ctx) -> None:
        out = ctx.path("corpus")
        run = ctx.start("build", *BUILD, "--scenes", "2", "--out", "corpus")
        if moment == "scene1":
            ctx.wait_until(lambda: (out / "manifest.jsonl").is_file(), run, 120)
        elif moment == "stage":
            ctx.wait_until(lambda: out.is_dir(), run)
        else:
            time.sleep(float(moment.rstrip("s")))
        kill(ctx, run, sig)
        if sig == signal.SIGKILL or moment == "scene1":
            resumed = ctx.simgen("build", *BUILD, "--scenes", "2", "--out", "corpus", "--resume")
            if resumed.code != 0:
                return ctx.fail(f"--resume exits {resumed.code}")
            for scene in ("scene_0000", "scene_0001"):
                if digest(out / scene) != digest(ctx.shared["corpus"] / scene):
                    ctx.fail(f"resumed {scene} differs from an uninterrupted corpus's")

    name = f"kill-corpus-{signal.Signals(sig).name}-{moment}"
    NEEDS[name] = ("corpus",)
    return Probe(name, "18", "kills", body, 12.0, moment in ("0.8s",) and sig == signal.SIGINT)


def train_overwrite_kill_probe(sig: int, moment: str) -> Probe:
    """Defect 5: `train --overwrite` killed before its first checkpoint (or during its save):
    the next run puts the old checkpoints back, and no torn temporary stays."""
    def body(ctx: Ctx) -> None:
        t = ctx.copy("T")
        before = names_in(t)
        run = ctx.start("train", ctx.shared["R"], "--out", t, "--overwrite", "--max-steps", "4",
                        "--seed", "9", *TRAIN)
        if moment == "aside":
            ctx.wait_until(lambda: names_in(t) != before, run)
        else:
            ctx.wait_until(lambda: any(".tmp" in n for n in names_in(t)), run, 90, 0.005)
        finished = not run.alive()
        kill(ctx, run, sig)
        # no checkpoint set aside any more: the new run wrote its first one (Ctrl-C lets a save
        # end) and replaced the old ones, as asked
        finished = finished or not any("overwritten" in n for n in names_in(t))
        follow_up = ["train", ctx.shared["R"], "--resume", "--max-steps", "2", *TRAIN]
        ctx.simgen(*follow_up, "--out", t)
        torn = [n for n in names_in(t) if ".tmp" in n or "overwritten" in n]
        if torn:
            ctx.fail(f"left {torn}")
        control = ctx.copy("T", "control")  # the same follow-up on the old run never touched
        ctx.simgen(*follow_up, "--out", control)
        for name in ("last.pt", "best.pt"):
            if not finished and digest(t / name) != digest(control / name):
                ctx.lost(f"{name}: not the old run's (resumed) after the killed --overwrite")

    return Probe(f"kill-train-overwrite-{signal.Signals(sig).name}-{moment}", "5", "kills", body,
                 16.0, moment == "aside" and sig == signal.SIGKILL)


def train_save_kill_probe(save: int) -> Probe:
    """Defect 13: SIGKILL during the SAVE-th checkpoint save, then --resume: each epoch logged
    once, no temporary left, the losses those of an uninterrupted run."""
    def body(ctx: Ctx) -> None:
        t = ctx.path("T")
        run = ctx.start("train", ctx.shared["R"], "--out", t, "--epochs", "3", *TRAIN)
        seen = []

        def saving() -> bool:
            if any(n.startswith(".last.pt.tmp") for n in names_in(t)):
                if not seen or time.monotonic() - seen[-1] > 0.3:
                    seen.append(time.monotonic())
            return len(seen) >= save
        ctx.wait_until(saving, run, 90, 0.005)
        kill(ctx, run, signal.SIGKILL)
        resumed = ctx.simgen("train", ctx.shared["R"], "--out", t, "--resume", *TRAIN)
        if resumed.code == 2 and "nothing to resume" in resumed.stderr and save == 1:
            resumed = ctx.simgen("train", ctx.shared["R"], "--out", t, "--epochs", "3", *TRAIN)
        if resumed.code != 0:
            return ctx.fail(f"--resume exits {resumed.code}")
        compare_logs(ctx, t / "log.jsonl", ctx.shared["T3"] / "log.jsonl")
        torn = [n for n in names_in(t) if ".tmp" in n]
        if torn:
            ctx.fail(f"left {torn}")

    name = f"kill-train-save{save}"
    NEEDS[name] = ("T3",)
    return Probe(name, "13", "kills", body, 12.0, save == 2)


def compare_logs(ctx: Ctx, log: Path, reference: Path) -> None:
    rows = [json.loads(line) for line in log.read_text().splitlines() if line.strip()]
    ref = [json.loads(line) for line in reference.read_text().splitlines() if line.strip()]
    epochs = [r.get("epoch") for r in rows]
    if epochs != [r.get("epoch") for r in ref]:
        return ctx.fail(f"log.jsonl epochs {epochs}, an uninterrupted run's "
                        f"{[r.get('epoch') for r in ref]}")
    if [r.get("loss") for r in rows] != [r.get("loss") for r in ref]:
        ctx.fail("the resumed run's losses differ from an uninterrupted run's")


def reader_kill_probe(command: str) -> Probe:
    """A reader SIGKILL-ed once its staging (or output) appears, then run again: it succeeds,
    nothing hidden stays beside the output, a ReID set is the uninterrupted one's bytes."""
    def body(ctx: Ctx) -> None:
        out = out_name(command, "R")
        argv = reader_argv(command, ctx.shared[source_of(command)], out)
        run = ctx.start(*argv)
        ctx.wait_until(lambda: len(names_in(ctx.root) - {".probe-0.err", ".probe-0.out"}) > 0,
                       run, 60, 0.002)
        kill(ctx, run, signal.SIGKILL)
        again = ctx.simgen(*argv, "--overwrite")
        if again.code != 0:
            return ctx.fail(f"the run after a SIGKILL exits {again.code}")
        if hidden_leftovers(ctx.root, set()):
            ctx.fail(f"left {hidden_leftovers(ctx.root, set())}")
        if command == "reid" and crops_digest(ctx.path(out)) != crops_digest(ctx.shared["R"]):
            ctx.fail("the set differs from an uninterrupted export's")

    return Probe(f"kill-{command}-rerun", "-", "kills", body, 4.0, command == "reid")


def crops_digest(folder: Path) -> str:
    """A ReID set's crops and lists (meta.json aside: it names the source folder's path)."""
    return "".join(str(digest(folder / name)) for name in
                   ("bounding_box_train", "query", "bounding_box_test", "crops.csv", "triplets.csv"))


def reid_during_overwrite_probe(frames: int) -> Probe:
    """Defect 7: `reid big` while `build --out big --overwrite` runs: refused, or the set of the
    old build or of the new one, never a mix."""
    def body(ctx: Ctx) -> None:
        big = ctx.copy("ds", "big")
        build = ctx.start("build", *BUILD, "--seed", "3", "--out", "big", "--overwrite")
        ctx.wait_until(lambda: staged_frames(ctx.path(".big.partial")) >= frames, build)
        reid = ctx.simgen("reid", big, "--out", "R", *REID)
        ctx.finish(build)
        if reid.code == 0:
            after = ctx.simgen("reid", big, "--out", "R_new", *REID)
            if after.code == 0 and crops_digest(ctx.path("R")) not in (
                    crops_digest(ctx.shared["R"]), crops_digest(ctx.path("R_new"))):
                ctx.fail("the set matches neither build")

    return Probe(f"race-reid-during-overwrite-{frames}", "7", "concurrency", body, 8.0, frames == 12)


def edited_asset_resume_probe(sig: int, edit: str) -> Probe:
    """Defect 8: an interrupted build whose asset changed is refused on --resume. The build is
    fifty times BUILD's length (1,200 frames, half a minute), so that a Ctrl-C at its second
    frame comes long before its end on any machine (five times, 120 frames, were all written
    before the poll saw two on a quiet one)."""
    def body(ctx: Ctx) -> None:
        folder = asset_folder(ctx)
        stage = ctx.path(".b.partial")
        run = ctx.start("build", *LONG_BUILD, "--assets", folder, "--out", "b")
        ctx.wait_until(lambda: staged_frames(stage) >= 2, run)
        kill(ctx, run, sig)
        if not stage.is_dir():
            return ctx.fail("the build finished before it could be interrupted")
        if edit == "mesh":
            mesh = folder / "crate.obj"
            mesh.write_text("\n".join(_scaled(line) for line in mesh.read_text().splitlines()))
        else:
            manifest = folder / "assets.toml"
            manifest.write_text(manifest.read_text().replace("mass = 4.0", "mass = 5.0"))
        ctx.simgen("build", *LONG_BUILD, "--assets", folder, "--out", "b", "--resume", refuse=True,
                   expect="crate" if edit == "mesh" else "assets")

    return Probe(f"resume-edited-asset-{edit}-{signal.Signals(sig).name}", "8", "kills", body, 6.0,
                 edit == "mesh" and sig == signal.SIGINT)


def _scaled(line: str) -> str:
    if not line.startswith("v "):
        return line
    return "v " + " ".join(str(float(x) * 1.5) for x in line.split()[1:])


def corpus_overwrite_probe() -> Probe:
    """Defect 9: a `--rooms 1` corpus --overwrite killed after one scene over a `--rooms 2`
    corpus: no folder of mixed scenes that reid exports."""
    def body(ctx: Ctx) -> None:
        flags = [a for a in BUILD if a not in ("--rooms", "1")]
        ctx.simgen("build", *flags, "--rooms", "2", "--scenes", "2", "--out", "C")
        run = ctx.start("build", *flags, "--rooms", "1", "--scenes", "2", "--out", "C", "--overwrite")
        ctx.wait_until(lambda: any(p.name.startswith("scene_0000") for p in
                                   _scene_jsons_newer(ctx.root, run.start)), run, 120)
        kill(ctx, run, signal.SIGKILL)
        reid = ctx.simgen("reid", "C", "--out", "R", *REID)
        rooms = {len(json.loads(p.read_text()).get("rooms", [])) for p in ctx.path("C").glob(
            "scene_*/scene.json")}
        if reid.code == 0 and len(rooms) > 1:
            ctx.fail(f"reid exported a corpus of mixed scenes (rooms {sorted(rooms)})")

    return Probe("kill-corpus-overwrite-then-reid", "9", "kills", body, 25.0, False)


def _scene_jsons_newer(root: Path, since: float) -> list[Path]:
    """scene.json files under `root` written after the monotonic time `since`: a scene finished."""
    wall = time.time() - (time.monotonic() - since)
    return [p.parent for p in root.glob("**/scene.json") if p.stat().st_mtime >= wall]


def train_resume_other_set_probe(other: str) -> Probe:
    """Defect 11: --resume with another ReID set of the same identity count is refused (an
    identical copy of the set is not another set: it resumes)."""
    def body(ctx: Ctx) -> None:
        t = ctx.path("T")
        run = ctx.start("train", ctx.shared["R"], "--out", t, "--epochs", "3", *TRAIN)
        ctx.wait_until(lambda: (t / "last.pt").is_file(), run, 90)
        kill(ctx, run, signal.SIGKILL)
        if other == "copy":
            ctx.copy("R", "R2")
        else:
            ctx.simgen("reid", ctx.shared["ds"], "--out", "R2", *REID, *other.split())
        ctx.simgen("train", "R2", "--out", t, "--resume", *TRAIN, refuse=other != "copy",
                   expect="set")

    return Probe(f"train-resume-other-set-{other.replace(' ', '')}", "11", "kills", body, 10.0,
                 other == "--seed 5")


# --- Ray, a too large build, full disks, linked datasets, wording --------------------------------

def ray_probe(how: str) -> Probe:
    """Defect 20: an unreachable Ray address is an error soon; SIGTERM ends it; a killed parent
    leaves no Ray process behind."""
    def body(ctx: Ctx) -> None:
        flags = [*BUILD, "--scenes", "2", "--executor", "ray", "--out", "C"]
        if how == "bad-address":
            ctx.simgen("build", *flags, "--ray-address", "127.0.0.1:1", timeout=90, refuse=True,
                       expect="ray")
            return
        if how == "sigterm-bad-address":
            run = ctx.start("build", *flags, "--ray-address", "127.0.0.1:1")
            time.sleep(3)
            run.signal(signal.SIGTERM)
            ctx.finish(run, 15)
            return
        run = ctx.start("build", *flags)
        ctx.wait_until(lambda: ctx.path("C").is_dir(), run, 90)
        time.sleep(2)
        kill(ctx, run, signal.SIGKILL if how == "sigkill" else signal.SIGINT)
        time.sleep(15)  # Ray's own processes may take a while to notice; then outcome() looks

    return Probe(f"ray-{how}", "20", "processes", body, 30.0, how == "bad-address")


def too_big_probe(flags: tuple[str, ...]) -> Probe:
    """Defect 21: a build that cannot fit the free disk is refused before any work."""
    def body(ctx: Ctx) -> None:
        ctx.simgen("build", *flags, "--out", "huge", "--quiet", timeout=45, refuse=True,
                   expect="free|disk")

    return Probe(f"too-big-{'-'.join(f.lstrip('-') for f in flags[1::2])}", "21", "resources",
                 body, 10.0, flags[1] == "4096x4096")


FULL_DISK = {"build": 150_000, "corpus": 150_000, "reid": 4_000, "localize": 20_000,
             "view": 100_000, "coco": 20_000, "train": 1_000_000, "evaluate": 2_000,
             "bop": 20_000}


def full_disk_probe(command: str) -> Probe:
    """Defect 17 and the wording item: a write that fails for want of space is one line naming
    the path, leaves no torn temporary, and (a build) resumes."""
    def body(ctx: Ctx) -> None:
        if command == "corpus":
            argv = ["build", *BUILD, "--scenes", "2", "--out", "full"]
        else:
            argv = writer_argv(ctx, command, out_name(command, "full"))
        ctx.simgen(*argv, limits=limit_file_size(FULL_DISK[command]), timeout=90, refuse=True,
                   expect="full")
        torn = [str(p.relative_to(ctx.root)) for p in ctx.root.rglob("*.tmp*")]
        if torn:
            ctx.fail(f"left {torn}")

    return Probe(f"full-disk-{command}", "wording" if command == "corpus" else "17", "resources",
                 body, 5.0, command in ("train", "corpus"))


def linked_sequence_probe(command: str) -> Probe:
    """Defect 22: a seq_00 that is a symbolic link into another dataset is refused."""
    def body(ctx: Ctx) -> None:
        ds = ctx.copy("ds")
        shutil.rmtree(ds / "seq_00")
        (ds / "seq_00").symlink_to(ctx.shared["ds"] / "seq_00")
        ctx.simgen(*reader_argv(command, ds, out_name(command, "out")), refuse=command != "stats",
                   expect="seq_00")

    return Probe(f"linked-seq-{command}", "22", "links", body, 3.0, command == "coco")


def linked_dataset_probe(command: str) -> Probe:
    """A dataset given through a symbolic link to it is read as the dataset itself."""
    def body(ctx: Ctx) -> None:
        ctx.copy("ds")
        ctx.path("link").symlink_to("ds")
        proc = ctx.simgen(*reader_argv(command, "link", out_name(command, "out")))
        if proc.code != 0:
            ctx.fail(f"a dataset given through a link fails (exit {proc.code})")
        check_wrote(ctx, proc, command, out_name(command, "out"))

    return Probe(f"linked-dataset-{command}", "-", "links", body, 3.0, False)


def feature_threads_probe() -> Probe:
    def body(ctx: Ctx) -> None:
        threads = str(max(64, os.cpu_count() or 1)) if (os.cpu_count() or 1) < 64 else "65"
        ctx.simgen(*writer_argv(ctx, "localize", "L"), "--feature-threads", threads, refuse=True,
                   expect="--feature-threads")

    return Probe("wording-feature-threads-above-cpus", "wording", "numbers", body, 3.0, True)


def paper_no_eval_probe() -> Probe:
    """`train --config paper --eval-every 0` writes best.pt (dator:CKPT/best.pt must exist)."""
    def body(ctx: Ctx) -> None:
        proc = ctx.simgen("train", ctx.shared["R"], "--out", "P", "--config", "paper",
                          "--random-backbone", "--eval-every", "0", "--max-steps", "1", *TRAIN,
                          timeout=400)
        if proc.code == 0 and not ctx.path("P/best.pt").is_file():
            ctx.fail("exit 0 and no best.pt")

    return Probe("wording-paper-eval-every-0-best-pt", "wording", "train", body, 90.0, False)


def probes() -> list[Probe]:
    """Every probe of this module."""
    found = [build_beside_probe(n) for n in (".b5.old", ".b5.old-1", ".b5.old.123",
                                             ".b5.partial-999999")]
    found += [reid_beside_probe(n, o) for n in (".R9.old-999999", ".R9.partial-999998-mine",
                                                ".R9.partial", ".R9.old") for o in (False, True)]
    found += [foreign_overwrite_probe(c, i) for c, metas in FOREIGN.items() for i in range(len(metas))]
    found += [bench_fresh_probe()]
    found += [linked_out_probe(c) for c in ("build", "reid", "localize", "coco", "view", "train")]
    found += [two_writers_probe(c) for c in ("build", "reid", "localize", "coco", "view", "train",
                                             "bench")]
    found += [two_writers_probe(c, r) for c in ("build", "reid", "train") for r in (1,)]
    found += [build_kill_probe(s, m) for s in (signal.SIGINT, signal.SIGKILL) for m in BUILD_MOMENTS]
    found += [corpus_kill_probe(signal.SIGINT, m) for m in ("0.3s", "0.8s", "1.5s", "2.2s", "stage",
                                                            "scene1")]
    found += [corpus_kill_probe(signal.SIGKILL, "scene1")]
    found += [train_overwrite_kill_probe(s, m) for s in (signal.SIGKILL, signal.SIGINT)
              for m in ("aside", "first-save")]
    found += [train_save_kill_probe(n) for n in (1, 2, 3)]
    found += [reader_kill_probe(c) for c in ("reid", "localize", "coco", "view")]
    found += [reid_during_overwrite_probe(n) for n in (1, 12, 22)]
    found += [edited_asset_resume_probe(s, e) for s in (signal.SIGINT, signal.SIGKILL)
              for e in ("mesh", "manifest")]
    found += [corpus_overwrite_probe()]
    found += [train_resume_other_set_probe(o) for o in ("--seed 5", "--margin 0.2", "copy")]
    found += [ray_probe(h) for h in ("bad-address", "sigterm-bad-address", "sigkill", "sigint")]
    found += [too_big_probe(f) for f in (("--size", "4096x4096", "--frames", "100000", "--sequences",
                                          "64", "--rooms", "32"),
                                         ("--size", "1024x768", "--frames", "100000", "--scenes",
                                          "10000"))]  # each flag in range: the estimate refuses
    found += [full_disk_probe(c) for c in FULL_DISK]
    found += [linked_sequence_probe(c) for c in ("reid", "localize", "coco", "view", "stats")]
    found += [linked_dataset_probe(c) for c in ("reid", "localize", "view")]
    found += [feature_threads_probe(), paper_no_eval_probe()]
    return found
