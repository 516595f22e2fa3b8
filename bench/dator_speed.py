"""DATOR training speed (images/s) of the step before and after simgen_dator.step, in one run.

    python -m bench.dator_speed [R] [--config tiny] [--steps 16] [--rounds 3] [--out FILE]

R: a ReID set (default out/reid_bench/reid, bench.reid_set's). Its training split is decoded
once into memory (as training does; the time is reported), then each variant trains a fresh
model from the same seed on the same PK batches, `steps` timed steps after 2 untimed ones, and
the variants take turns for `rounds` rounds (a shared machine's load hits them alike):

  before, 1 thread     the batch built, then one step (forward and backward through the whole
                       model), one torch intra-op thread: what `--threads 1` did
  before, N threads    the same with torch's default intra-op threads (N = the cores): what a
                       run without --threads did
  now, 2 path threads  simgen_dator.step.PathThreads: the two encoders in two threads, one intra-op
                       thread each, the next batch built meanwhile (the default now)
  now, unfused AdamW   the same with torch's per-parameter AdamW loop, as before the fused
                       step (simgen_dator.train.make_optimizer)
  now, channels-last   the same with train.channels_last: the convolutions' weights and the
                       images in NHWC (simgen_dator.step.to_memory_format)
  now, bf16 autocast   the same under bf16 autocast, where the CPU has bf16 instructions

Every variant but "unfused AdamW" steps with the fused AdamW of simgen_dator.train.make_optimizer.

Writes a markdown table (median and every round's images/s, load average before and after) to
--out (default out/bench_results/dator_speed.md; bench/results/dator_speed.md for the tracked
figures).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from bench import common
from simgen.errors import UserError
from simgen_eval.entry import cpu_model, report_user_errors

BF16_FLAGS = ("avx512_bf16", "amx_bf16")


def cpu_flags() -> set[str]:
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return set()
    for line in text.splitlines():
        if line.startswith("flags"):
            return set(line.split(":", 1)[1].split())
    return set()


class Variant:
    """One way of stepping: a fresh model, optimiser and schedule from the same seed."""

    def __init__(self, name: str, config, train_set, labels, num_classes: int, *, threads: int,
                 paths: bool, seed: int = 0, fused: bool = True) -> None:
        import torch

        from simgen_dator.model import build_model
        from simgen_dator.step import to_memory_format
        from simgen_dator.train import make_optimizer

        self.name, self.config, self.threads, self.use_paths = name, config, threads, paths
        self.train_set, self.labels = train_set, labels
        self.model = to_memory_format(build_model(config, num_classes, seed=seed), config)
        self.model.train()
        self.optimizer = make_optimizer(self.model, config)
        if not fused:  # torch's default step, the one before simgen_dator.train's fused one
            for group in self.optimizer.param_groups:
                group["fused"] = None
        self.scheduler = torch.optim.lr_scheduler.LambdaLR(self.optimizer, lambda s: 1.0)
        self.rates: list[float] = []
        self.losses: list[float] = []
        self.step_index = 0

    def batch(self, batches, step: int):
        from simgen_dator.data import make_train_batch

        b = batches[step % len(batches)]
        return make_train_batch(self.train_set, b, np.arange(len(b)), self.labels,
                                data=self.config.data, train=self.config.train, seed=0,
                                epoch=step // len(batches), step=step % len(batches))

    def run(self, batches, count: int, paths) -> float:
        """`count` steps from where the last call stopped; returns their images/s."""
        import torch

        from simgen_dator.step import as_batch, serial_step

        torch.set_num_threads(self.threads)
        device = torch.device("cpu")
        start = time.perf_counter()
        upcoming = None
        for i in range(count):
            step = self.step_index
            if self.use_paths:
                batch = self.batch(batches, step) if upcoming is None else as_batch(upcoming)
                nxt = None if i + 1 == count else (lambda s=step + 1: self.batch(batches, s))
                losses, upcoming = paths.step(self.model, batch, self.optimizer, self.scheduler,
                                              self.config, device, nxt)
            else:
                batch = self.batch(batches, step)
                losses = serial_step(self.model, batch, self.optimizer, self.scheduler,
                                     self.config, device, cut=False)
            self.losses.append(losses[0])
            self.step_index += 1
        seconds = time.perf_counter() - start
        return count * len(batches[0]) / seconds


def markdown(rows: list[Variant], args, info: dict) -> str:
    lines = [f"## DATOR training speed ({args.config}, {info['crops']} training crops)", "",
             "| variant | images/s (median) | images/s per round | first losses |",
             "| --- | ---: | --- | --- |"]
    for v in rows:
        per_round = " / ".join(f"{r:.0f}" for r in v.rates)
        first = ", ".join(f"{x:.4f}" for x in v.losses[:3])
        lines.append(f"| {v.name} | {statistics.median(v.rates):.0f} | {per_round} | {first} |")
    lines += [
        "",
        f"{args.rounds} rounds x {args.steps} timed steps of {info['batch']} images per variant "
        f"(after 2 untimed), the variants in turn. Decoding the split into memory took "
        f"{info['load_s']:.1f} s (once per run). {info['cpu']}, {info['cores']} cores, torch "
        f"{info['torch']}; bf16 instructions: {info['bf16'] or 'none'}.",
        f"Load average before / after: {info['load_before']} / {info['load_after']}.",
        "",
        "Same seed, same batches: 'now' gives the same losses with one path thread or two "
        "(tests/test_dator_train.py); against 'before' they differ only in the last digits "
        "(the backward is cut at the encoders' outputs, see dator/step.py). Every row but "
        "'unfused AdamW' steps with the fused AdamW (simgen_dator.train.make_optimizer); the unfused "
        "row's losses drift from the fused ones in the last digits after the first step. "
        "'channels-last' is the same arithmetic in another memory layout (its losses may "
        "differ in the last digits).",
    ]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("reid", type=Path, nargs="?", default=Path("out/reid_bench/reid"))
    ap.add_argument("--config", default="tiny")
    ap.add_argument("--steps", type=int, default=16, help="timed steps per round (default 16)")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--out", type=Path, default=common.results_file("dator_speed.md"),
                    help="the Markdown table (default %(default)s)")
    args = ap.parse_args(argv)
    if args.steps < 1 or args.rounds < 1:
        raise UserError("--steps and --rounds must be >= 1")
    if not args.reid.is_dir():
        raise UserError(f"ReID set not found: {args.reid} (python -m bench.reid_set builds it)")
    import torch

    from simgen_dator.config import get_config
    from simgen_dator.data import load_split, pk_epoch_batches
    from simgen_dator.step import PathThreads

    torch.set_flush_denormal(True)
    config = get_config(args.config)
    load_before = common.load_averages()
    t0 = time.perf_counter()
    train_set = load_split(args.reid, "bounding_box_train", config.data)
    load_s = time.perf_counter() - t0
    classes = {int(p): i for i, p in enumerate(np.unique(train_set.pids))}
    labels = np.array([classes[int(p)] for p in train_set.pids], dtype=np.int64)
    t = config.train
    batches = pk_epoch_batches(train_set.pids, min(t.ids_per_batch, len(classes)),
                               t.views_per_id, 0, 0)
    flags = cpu_flags()
    bf16 = [f for f in BF16_FLAGS if f in flags]
    cores = os.cpu_count() or 1
    specs = [("before, 1 thread", config, 1, False, True),
             (f"before, {cores} threads (torch default)", config, cores, False, True),
             ("now, 2 path threads", config, 1, True, True),
             ("now, 2 path threads, unfused AdamW", config, 1, True, False),
             ("now, 2 path threads, channels-last", config.replace(train={"channels_last": True}),
              1, True, True)]
    if bf16:
        specs.append(("now, 2 path threads, bf16 autocast",
                      config.replace(train={"bf16": True}), 1, True, True))
    variants = [Variant(name, cfg, train_set, labels, len(classes), threads=threads, paths=paths,
                        fused=fused)
                for name, cfg, threads, paths, fused in specs]
    with PathThreads() as paths:
        for v in variants:
            v.run(batches, 2, paths)  # warm-up: first-call allocations, thread start
        for r in range(args.rounds):
            for v in variants:
                v.rates.append(v.run(batches, args.steps, paths))
                print(f"round {r + 1}: {v.name}: {v.rates[-1]:.0f} images/s", flush=True)
    info = {"crops": len(train_set), "batch": len(batches[0]), "load_s": load_s,
            "cpu": cpu_model() or "unknown CPU", "cores": cores, "torch": torch.__version__,
            "bf16": ", ".join(bf16), "load_before": load_before,
            "load_after": common.load_averages()}
    text = markdown(variants, args, info)
    common.write_text(args.out, text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(report_user_errors("dator_speed", main))
