"""The probes that widen bench.robustness to every command and every numeric value: `evaluate`
and `export bop` beside the others (names, links, two writers, full disks, foreign folders),
every writer killed by SIGINT, SIGTERM or SIGKILL while it overwrites an earlier output, each
numeric flag given a negative, zero, huge, fractional, empty or hexadecimal value, bad files in
a ReID set, in the optional streams and in what `stats` reads."""

from __future__ import annotations

import signal

from bench.robustness_cases import (
    hidden_leftovers,
    kill,
    linked_out_probe,
    names_in,
    reader_kill_probe,
    two_writers_probe,
)
from bench.robustness_core import Ctx, Probe, digest
from bench.robustness_probes import (
    FLOAT_FLAGS,
    FRAME_KINDS,
    INT_FLAGS,
    META_FILES,
    META_KINDS,
    NAMES,
    check_wrote,
    first_frame,
    flag_argv,
    hostile_input_probe,
    hostile_out_probe,
    kind_defect,
    out_name,
    reader_argv,
    replace_with,
    writer_argv,
    wrote,
)

NEEDS: dict[str, tuple[str, ...]] = {}
WRITERS = ("build", "reid", "localize", "coco", "view", "train", "evaluate", "bop")


# --- every writer killed while it overwrites an earlier output -----------------------------------

OTHER_RUN = {"build": ("--seed", "1"), "reid": ("--seed", "4"), "localize": ("--seed", "3"),
             "evaluate": ("--seed", "1")}
SHARED_OUTPUT = {"build": "ds", "reid": "R", "bop": None}


def overwrite_kill_probe(command: str, sig: int, moment: str) -> Probe:
    """A writer killed at `moment` while it replaces an earlier output (--overwrite): the earlier
    output stays as it was, or the new one is there complete; the next run succeeds and leaves
    nothing hidden. (`train --overwrite` puts its old checkpoints back on its next start:
    robustness_cases.train_overwrite_kill_probe.)"""
    def body(ctx: Ctx) -> None:
        out = out_name(command, "O")
        argv = [*writer_argv(ctx, command, out), *OTHER_RUN.get(command, ()), "--overwrite"]
        if SHARED_OUTPUT.get(command):
            ctx.copy(SHARED_OUTPUT[command], out)
        elif ctx.simgen(*writer_argv(ctx, command, out)).code != 0:
            return ctx.fail(f"could not write the earlier output {out}")
        earlier = digest(ctx.path(out))
        before = names_in(ctx.root)
        run = ctx.start(*argv)
        if moment == "staged":
            ctx.wait_until(lambda: any(n.startswith(".") and not n.startswith(".probe-")
                                       for n in names_in(ctx.root) - before), run, 60, 0.002)
        else:
            ctx.wait_until(lambda: False, run, float(moment.rstrip("s")), 0.01)
        kill(ctx, run, sig)
        if digest(ctx.path(out)) != earlier and not wrote(ctx, command, out):
            ctx.lost(f"{out}: neither the earlier output nor a finished new one after "
                     f"{signal.Signals(sig).name} at {moment}")
        again = ctx.simgen(*argv)
        if again.code != 0:
            return ctx.fail(f"the run after {signal.Signals(sig).name} at {moment} exits {again.code}")
        check_wrote(ctx, again, command, out)
        if hidden_leftovers(ctx.root, set()):
            ctx.fail(f"left {hidden_leftovers(ctx.root, set())}")

    name = signal.Signals(sig).name
    return Probe(f"kill-overwrite-{command}-{name}-{moment}", "-", "kills", body, 8.0,
                 (command, sig, moment) == ("localize", signal.SIGTERM, "staged"))


# --- every numeric flag out of its range ---------------------------------------------------------

INT_VALUES = ("-1", "0", "99999999999999999999", "1.5", "", "0x10")
FLOAT_VALUES = ("-1", "0", "1e30", "", "abc")
SIZE_VALUES = ("0x0", "-160x120", "160x", "x120", "160x120x3", "99999x99999")
NOISE_VALUES = ("drop=-1", "drop=2", "erode=-1", "bogus=1", "drop")


def range_probe(command: str, flag: str, value: str) -> Probe:
    """A value outside what `flag` takes: one line naming the flag and exit 2, or a run that
    works; never a traceback, a crash or a run without end."""
    def body(ctx: Ctx) -> None:
        out = out_name(command, "out")
        proc = ctx.simgen(*flag_argv(ctx, command, flag, value), timeout=90,
                          expect=flag.lstrip("-"))
        if command != "stats":
            check_wrote(ctx, proc, command, out)

    safe = (value or "empty").replace("=", "-")
    return Probe(f"range-{command}{flag}={safe}", "-", "numbers", body,
                 4.0 if command in ("train", "build") else 1.0,
                 (command, flag, value) in {("view", "--every", "0"), ("train", "--threads", "0")})


def range_probes() -> list[Probe]:
    int_flags = {**INT_FLAGS, "evaluate": ("--seed", "--tie-seed")}
    probes = [range_probe(c, f, v) for c, flags in int_flags.items() for f in flags
              for v in INT_VALUES]
    probes += [range_probe(c, f, v) for c, flags in FLOAT_FLAGS.items() for f in flags
               for v in FLOAT_VALUES]
    probes += [range_probe("build", "--size", v) for v in SIZE_VALUES]
    probes += [range_probe("localize", "--noise", v) for v in NOISE_VALUES]
    return probes


# --- bad files in a ReID set ---------------------------------------------------------------------

SET_FILES = ("meta.json", "crops.csv", "bounding_box_train/rgb", "bounding_box_train/depth",
             "query/rgb", "bounding_box_test/depth")
READS = {"train": {"meta.json", "bounding_box_train"},  # crops.csv: evaluate's labels only
         "evaluate": {"meta.json", "crops.csv", "query", "bounding_box_test"}}
SET_KINDS = (*FRAME_KINDS, "sparse")


def set_file(root, rel: str):
    """The file of a ReID set that `rel` names: a top-level file, or a split's first colour or
    depth crop ("bounding_box_train/rgb")."""
    if "/" not in rel:
        return root / rel
    split, stream = rel.split("/")
    return sorted((root / split).glob(f"*_{stream}.png"))[0]


def bad_set_file_probe(command: str, rel: str, kind: str) -> Probe:
    def body(ctx: Ctx) -> None:
        reid_set = ctx.copy("R", "RS")
        path = set_file(reid_set, rel)
        replace_with(path, kind, set_file(ctx.shared["R"], rel))
        # a link to a regular file elsewhere is followed: a set may be a view of another's
        strict = rel.split("/")[0] in READS[command] and kind != "outside-link"
        if command == "train":
            argv = ["train", reid_set, "--out", "T", "--max-steps", "1", "--eval-every", "0",
                    "--device", "cpu", "--quiet"]
            out = "T"
        else:
            out = "E"
            argv = ["evaluate", reid_set, "--out", out, "--embedder", "colorhist", "--quiet"]
        proc = ctx.simgen(*argv, timeout=90, refuse=strict, expect=path.name if strict else None)
        check_wrote(ctx, proc, command, out)

    return Probe(f"set-{kind}-{rel.replace('/', '-')}-{command}", kind_defect(kind), "bad-file",
                 body, 3.0, (command, rel, kind) == ("evaluate", "query/rgb", "fifo"))


# --- bad frames in the optional streams and in what stats reads ----------------------------------

BOP_DECODES = {"rgb", "depth", "instance", "amodal"}


def bad_stream_probe(command: str, stream: str, kind: str) -> Probe:
    """A bad frame where `export bop` (which reads the amodal masks of a --streams build) or
    `stats` (which reads only scene.json and frames.jsonl) looks."""
    def body(ctx: Ctx) -> None:
        source = "dsa" if command == "bop" else "ds"
        ds = ctx.copy(source)
        frame = first_frame(ds, stream)
        replace_with(frame, kind, first_frame(ctx.shared[source], stream))
        strict = command == "bop" and stream in BOP_DECODES
        proc = ctx.simgen(*reader_argv(command, ds, "out"), timeout=60, refuse=strict,
                          expect=frame.name if strict else None)
        if command == "bop":
            check_wrote(ctx, proc, command, "out")
        elif proc.code == 0 and not proc.stdout.strip():
            ctx.fail("stats printed nothing")

    return Probe(f"frame-{kind}-{stream}-{command}", kind_defect(kind), "bad-file", body, 2.0,
                 (command, stream, kind) == ("bop", "amodal", "truncated"))


STATS_READS = {"scene.json", "seq_00/frames.jsonl"}


def bad_meta_wide_probe(command: str, rel: str, kind: str) -> Probe:
    """A bad meta file where `stats`, `export bop`, `localize` or `export coco` looks: refused in
    one line naming it where the command reads it."""
    def body(ctx: Ctx) -> None:
        source = "dsa" if command == "bop" else "ds"
        ds = ctx.copy(source)
        replace_with(ds / rel, kind)
        strict = command != "stats" or rel in STATS_READS
        proc = ctx.simgen(*reader_argv(command, ds, out_name(command, "out")), timeout=60,
                          refuse=strict, expect=rel.split("/")[-1] if strict else None)
        if command != "stats":
            check_wrote(ctx, proc, command, out_name(command, "out"))

    return Probe(f"meta-{kind}-{rel.replace('/', '-')}-{command}", kind_defect(kind), "bad-file",
                 body, 2.0,
                 (command, rel, kind) == ("stats", "scene.json", "fifo"))


def probes() -> list[Probe]:
    """Every probe of this module."""
    found = [overwrite_kill_probe(c, s, m) for c in WRITERS if c != "train"
             for s in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL) for m in ("0.5s", "staged")]
    found += range_probes()
    found += [bad_set_file_probe(c, rel, k) for c in READS for rel in SET_FILES for k in SET_KINDS
              if not (k == "sparse" and "/" in rel)]
    found += [bad_stream_probe("bop", s, k) for s in sorted(BOP_DECODES) for k in FRAME_KINDS]
    found += [bad_stream_probe("stats", "instance", k) for k in FRAME_KINDS]
    found += [bad_meta_wide_probe("stats", rel, k) for rel in META_FILES for k in META_KINDS]
    found += [bad_meta_wide_probe("bop", rel, k) for rel in META_FILES for k in ("zero", "fifo")]
    found += [bad_meta_wide_probe(c, rel, k) for c in ("localize", "coco")
              for rel in META_FILES for k in ("garbage", "directory")]
    found += [hostile_out_probe(c, n) for c in ("evaluate", "bop") for n in NAMES]
    found += [hostile_input_probe(c, n) for c in ("evaluate", "bop") for n in NAMES
              if n not in ("toolong", "long")]
    found += [linked_out_probe(c) for c in ("evaluate", "bop")]
    found += [two_writers_probe(c) for c in ("evaluate", "bop")]
    found += [two_writers_probe(c, r) for c in WRITERS for r in (2, 3)]
    found += [two_writers_probe(c, 1) for c in ("localize", "coco", "view", "evaluate", "bop")]
    found += [reader_kill_probe(c) for c in ("evaluate", "bop")]
    return found
